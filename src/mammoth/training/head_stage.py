"""A heads-only last stage on the frozen encoders and fusion (issue 12; off in the paper's recipe).

Why: a short CPU schedule leaves the heads far from what the final context allows. On a 300-step LiDAR +
velocity run the goal-masked context carried the turn (a ridge readout fitted on training contexts scored
r 0.44 on held-out worlds, ``mammoth-probe``) while the diffusion head's samples scored r 0.04: the heads
chase a context that moves under them, with a few hundred steps at a decaying learning rate. Here the
final (EMA) encoders and fusion are frozen, their contexts computed once, and the diffusion and distance
heads trained on them for many cheap steps (no encoder runs at all).

What it does, in order:

1. **cache** goal-masked and goal contexts of the training set: each batch's frames are encoded once (eval
   mode, as at inference) and fused under ``mask_draws`` fresh modality / goal masks of the training
   distribution (fusing is cheap: a frame's token does not depend on the other frames);
2. **standardise** (``standardise=true``): the context's dimensions have very different scales (per-dimension
   std 0.05-0.8 around offsets of ~0.6 in the run above), which slows a head trained with Adam on its
   signal directions. Each dimension is shifted and scaled to zero mean and unit std over the cache, folded
   exactly into the fusion's last per-dimension affine (the final LayerNorm of the MoE / dense transformer,
   the last Linear of concat fusion), so inference, export and the runtime need nothing new; the distance
   head's first layer is compensated, so its output is unchanged. Fusions without such a last affine
   (NoMaD's) are left as they are, with a log line;
3. **train** the diffusion and distance heads with the main loss's weights (``(1 - alpha) * beta`` on the
   denoising loss, ``alpha`` on the distance loss; the MoE term has nothing to act on) for ``steps`` AdamW
   steps with a cosine decay;
4. **report** the held-out goal-masked turn (the correlation of the chosen sample's and of the samples'
   mean lateral end with the label's) before and after, and the denoising loss on held-out contexts.

Only the evaluation policy (the EMA copy where EMA is on) changes: it is what validation, the closed loop
and export use. Run it as the :class:`HeadStage` callback at the end of ``train.py`` (``scale=cpu`` does) or
on a finished run with ``mammoth-head-stage RUN_DIR``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import lightning as L
import torch
from torch import nn
from tqdm import tqdm

from mammoth.models.fusion.transformer import ConcatFusion, FusionOutput, FusionTransformer
from mammoth.models.policy import MammothPolicy
from mammoth.training.callbacks import atomic_write_text
from mammoth.training.metrics import side_agreement
from mammoth.training.module import MammothModule, goal_distance_loss, loss_weights, warmup_cosine
from mammoth.training.resume import save_checkpoint_atomically
from mammoth.training.run_dir import run_config_path

log = logging.getLogger(__name__)

#: Key under which a checkpoint records that its evaluation policy went through the stage (and what it did).
CHECKPOINT_KEY = "head_stage"


@dataclass
class HeadStageSettings:
    """What the stage does; the defaults are the CPU recipe's (``callbacks.head_stage`` in ``conf/scale/cpu.yaml``),
    which a run's own config overrides."""

    steps: int = 4000
    batch_size: int = 64
    lr: float = 3.0e-3
    weight_decay: float = 0.01
    warmup_fraction: float = 0.05
    mask_draws: int = 4
    train_batches: int | None = None  # None: one pass over the training loader
    standardise: bool = True
    num_samples: int = 8
    turn_threshold_m: float = 0.3
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "mask_draws", "num_samples"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"head_stage.{name}={getattr(self, name)} must be >= 1")
        if self.train_batches is not None and int(self.train_batches) < 1:
            raise ValueError(f"head_stage.train_batches={self.train_batches} must be >= 1 or null (one epoch)")
        if float(self.lr) <= 0:
            raise ValueError(f"head_stage.lr={self.lr} must be > 0")


@dataclass
class ContextCache:
    """Frozen contexts and what the heads learn from them, one row per (sample, mask draw)."""

    context: torch.Tensor  # [N, D]
    x0: torch.Tensor  # [N, T, C] normalised action
    weight: torch.Tensor  # [N, T, C] which entries count in the denoising loss
    goal_keep: torch.Tensor  # [N] the goal token took part (the distance loss counts these)
    distance: torch.Tensor  # [N] temporal distance label
    lateral: torch.Tensor  # [N] the label's last lateral offset in metres
    scale: torch.Tensor | None  # [N] per-sample platform step scale, None = the codec's own

    def __len__(self) -> int:
        return int(self.context.shape[0])


def _cat(parts: list[torch.Tensor]) -> torch.Tensor:
    return torch.cat(parts) if parts else torch.empty(0)


@torch.no_grad()
def cache_contexts(module: Any, policy: MammothPolicy, loader: Iterable[Mapping[str, torch.Tensor]],
                   max_batches: int | None, mask_draws: int, goal_masked_only: bool = False,
                   desc: str = "head stage: contexts") -> ContextCache:
    """Contexts of ``policy`` (in eval mode) for the samples with a valid action.

    ``goal_masked_only``: one draw per sample with every available sensor and the goal masked (the
    exploration setting of the held-out report); otherwise ``mask_draws`` draws of the module's training
    masks (:class:`~mammoth.models.masking.ModalityDropout`) per sample."""
    rows: dict[str, list[torch.Tensor]] = {k: [] for k in ("context", "x0", "weight", "goal_keep", "distance",
                                                           "lateral", "scale")}
    total = len(loader) if max_batches is None else min(len(loader), max_batches)  # type: ignore[arg-type]
    dev = policy._ref().device
    for i, batch in enumerate(tqdm(loader, total=total, desc=desc, leave=False)):
        if i >= total:
            break
        batch = {k: v.to(dev) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        valid = batch["action_valid"]
        if not bool(valid.any()):
            continue
        avail = policy.availability(batch)
        frame_tokens = policy.encode_all_frames(batch, avail)
        scale = module._action_scale(batch)
        x0, _ = policy.codec.encode_with_clip(batch["waypoints"], batch["cost"], scale)
        weight = loss_weights(batch, policy.codec.dim)
        b = valid.shape[0]
        for _ in range(1 if goal_masked_only else mask_draws):
            if goal_masked_only:
                keep, goal_keep = avail, torch.zeros_like(batch["goal_available"])
            else:
                drop, goal_drop = module.dropout.sample(b, device=valid.device)
                keep = avail & ~drop.unsqueeze(-1)
                goal_keep = policy.effective_goal_keep(batch, ~goal_drop)
            fused = policy.fuse(batch, frame_tokens, keep, goal_keep)
            rows["context"].append(fused.context[valid].float())
            rows["x0"].append(x0[valid].float())
            rows["weight"].append(weight[valid])
            rows["goal_keep"].append(goal_keep[valid])
            rows["distance"].append(batch["distance"][valid].float())
            rows["lateral"].append(batch["waypoints"][valid][:, -1, 1].float())
            if scale is not None:
                rows["scale"].append(scale[valid].float())
    if not rows["context"]:
        raise ValueError(f"{desc}: no sample with a valid action in {total} batches")
    return ContextCache(**{k: _cat(v) for k, v in rows.items() if k != "scale"},
                        scale=_cat(rows["scale"]) if rows["scale"] else None)


def _last_affine(fusion: nn.Module) -> tuple[torch.Tensor, torch.Tensor] | None:
    """``(weight, bias)`` of the fusion's last per-output-dimension affine (rows of a Linear's weight), or None."""
    if isinstance(fusion, FusionTransformer) and fusion.norm.elementwise_affine:
        return fusion.norm.weight, fusion.norm.bias  # masked mean of LayerNorm outputs: affine commutes with it
    if isinstance(fusion, ConcatFusion) and isinstance(fusion.mlp[-1], nn.Linear):
        return fusion.mlp[-1].weight, fusion.mlp[-1].bias
    return None


@torch.no_grad()
def fold_standardisation(policy: MammothPolicy, mean: torch.Tensor, std: torch.Tensor) -> bool:
    """Make the policy's context ``(c - mean) / std`` by editing the fusion's last affine, and compensate the
    distance head's first layer so that its output is unchanged. False (nothing changed) for a fusion
    without a last per-dimension affine."""
    affine = _last_affine(policy.fusion)
    first = policy.distance_head[0]
    if affine is None or not isinstance(first, nn.Linear):
        return False
    weight, bias = affine
    mean, std = mean.to(weight), std.to(weight)
    scale = (1.0 / std).view(-1, *([1] * (weight.dim() - 1)))
    weight.mul_(scale)
    bias.sub_(mean).div_(std)
    # distance head: W c + b = (W * std) c' + (W mean + b)
    first.bias.add_(first.weight @ mean)
    first.weight.mul_(std.view(1, -1))
    return True


def _rows(cache: ContextCache, idx: torch.Tensor) -> ContextCache:
    """The rows ``idx`` of a cache (a copy)."""
    return ContextCache(*(getattr(cache, f)[idx] if getattr(cache, f) is not None else None
                          for f in ContextCache.__dataclass_fields__))


def _standardise(cache: ContextCache, mean: torch.Tensor, std: torch.Tensor) -> None:
    cache.context = (cache.context - mean) / std


def train_heads(policy: MammothPolicy, cache: ContextCache, settings: HeadStageSettings, alpha: float, beta: float,
                desc: str = "head stage: train") -> list[float]:
    """Train the diffusion and distance heads on cached contexts; returns the mean loss of each tenth of the
    steps. The denoising loss weighs ``(1 - alpha) * beta`` and the distance loss ``alpha``, as in the main loss."""
    params = [*policy.head.parameters(), *policy.distance_head.parameters()]
    frozen = [p for p in params if not p.requires_grad]  # the EMA copy's parameters take no gradient
    for p in frozen:
        p.requires_grad_(True)
    opt = torch.optim.AdamW(params, lr=settings.lr, weight_decay=settings.weight_decay)
    warmup = int(settings.warmup_fraction * settings.steps)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: warmup_cosine(s, settings.steps, warmup))
    gen = torch.Generator().manual_seed(settings.seed)
    n, dev = len(cache), policy._ref().device
    chunk = max(1, settings.steps // 10)
    losses, running = [], []
    policy.head.train()
    policy.distance_head.train()
    with torch.enable_grad():
        for step in tqdm(range(settings.steps), desc=desc, leave=False):
            idx = torch.randint(0, n, (settings.batch_size,), generator=gen)
            cond = cache.context[idx].to(dev)
            l_diff = policy.head.loss(cond, cache.x0[idx].to(dev), cache.weight[idx].to(dev))
            l_dist = goal_distance_loss(policy.distance_head(cond).squeeze(-1), cache.distance[idx].to(dev),
                                        cache.goal_keep[idx].to(dev))
            loss = (1 - alpha) * beta * l_diff + alpha * l_dist
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            running.append(float(loss.detach()))
            if len(running) == chunk or step == settings.steps - 1:
                losses.append(sum(running) / len(running))
                running = []
    for p in frozen:
        p.requires_grad_(False)
        p.grad = None
    policy.eval()
    return losses


@torch.no_grad()
def evaluate_heads(policy: MammothPolicy, cache: ContextCache, settings: HeadStageSettings, alpha: float,
                   beta: float) -> dict[str, float | None]:
    """Held-out figures of the heads on cached goal-masked contexts: the correlation with the label's of the
    lateral end of the chosen sample (the policy's ranking), of the samples' mean and of the sample nearest
    it (``ranking=consensus``), the chosen sample's turn agreement, and the weighted denoising loss (fixed
    noise, so before and after compare)."""
    from mammoth.evaluation.context_probe import pearson
    from mammoth.models.ranking import pick

    policy.eval()
    dev = policy._ref().device
    chosen, mean, consensus = [], [], []
    gen = torch.Generator().manual_seed(settings.seed)
    for start in range(0, len(cache), 256):
        sl = slice(start, start + 256)
        scale = cache.scale[sl].to(dev) if cache.scale is not None else None
        fused = FusionOutput(cache.context[sl].to(dev), torch.zeros((), device=dev), None)
        pred = policy.predict_from_context(fused, settings.num_samples, generator=gen, action_scale=scale)
        chosen.append(pred.chosen[:, -1, 1].float().cpu())
        mean.append(pred.trajectories[:, :, -1, 1].float().mean(1).cpu())
        consensus.append(pick("consensus", pred.trajectories, None)[:, -1, 1].float().cpu())
    chosen_t, mean_t = torch.cat(chosen), torch.cat(mean)
    side = side_agreement(chosen_t, cache.lateral, settings.turn_threshold_m)
    torch.manual_seed(settings.seed)  # the denoising loss draws its steps and noise from the global RNG
    l_diff = float(policy.head.loss(cache.context.to(dev), cache.x0.to(dev), cache.weight.to(dev)))
    return {"chosen_lateral_r": pearson(chosen_t, cache.lateral), "mean_lateral_r": pearson(mean_t, cache.lateral),
            "consensus_lateral_r": pearson(torch.cat(consensus), cache.lateral),
            "chosen_turn_agreement": float(side.mean()) if side.numel() else None,
            "diffusion_loss": (1 - alpha) * beta * l_diff, "samples": len(cache)}


def run_head_stage(module: Any, train_loader: Iterable, val_loader: Iterable | None,
                   settings: HeadStageSettings) -> dict[str, Any]:
    """The whole stage on ``module.eval_policy`` (see the module docstring); returns its report."""
    t0 = time.perf_counter()
    torch.manual_seed(settings.seed)
    policy: MammothPolicy = module.eval_policy
    policy.eval()
    loss = module.hparams.loss
    alpha, beta = float(loss["alpha"]), float(loss["beta"])
    train = cache_contexts(module, policy, train_loader, settings.train_batches, settings.mask_draws)
    val = cache_contexts(module, policy, val_loader, None, 1, goal_masked_only=True,
                         desc="head stage: held-out contexts") if val_loader is not None else None
    t_cache = time.perf_counter() - t0
    report: dict[str, Any] = {"settings": vars(settings).copy(), "train_contexts": len(train),
                              "cache_s": round(t_cache, 1)}
    # a fixed sample of the training contexts (under the training masks): a turn learnt there but not on the
    # held-out worlds is memorised, one learnt on neither is not read from the context at all
    held_in = _rows(train, torch.randperm(len(train), generator=torch.Generator().manual_seed(settings.seed))[:512])
    report["train_before"] = evaluate_heads(policy, held_in, settings, alpha, beta)
    if val is not None:
        report["before"] = evaluate_heads(policy, val, settings, alpha, beta)
    standardised = False
    if settings.standardise:
        mean, std = train.context.mean(0), train.context.std(0).clamp_min(1e-4)
        report["context_std"] = {"min": float(std.min()), "median": float(std.median()), "max": float(std.max()),
                                 "mean_abs_offset": float(mean.abs().mean())}
        standardised = fold_standardisation(policy, mean, std)
        if standardised:
            for cache in (train, held_in, val):
                if cache is not None:
                    _standardise(cache, mean, std)
        else:
            log.info("head stage: %s has no last per-dimension affine to fold a standardisation into; "
                     "training the heads on the raw context", type(policy.fusion).__name__)
    report["standardised"] = standardised
    t1 = time.perf_counter()
    report["loss_by_tenth"] = train_heads(policy, train, settings, alpha, beta)
    report["train_s"] = round(time.perf_counter() - t1, 1)
    report["train_after"] = evaluate_heads(policy, held_in, settings, alpha, beta)
    if val is not None:
        report["after"] = evaluate_heads(policy, val, settings, alpha, beta)
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    return report


def summary_line(report: Mapping[str, Any]) -> str:
    """One line for the log: the held-out goal-masked turn before and after."""
    if "before" not in report:
        return f"head stage done in {report['wall_s']} s (no held-out data)"
    b, a = report["before"], report["after"]
    tb, ta = report["train_before"], report["train_after"]
    return (f"head stage ({report['train_contexts']} training contexts, {report['settings']['steps']} steps, "
            f"{report['wall_s']} s): held-out goal-masked lateral r, chosen {b['chosen_lateral_r']:.3f} -> "
            f"{a['chosen_lateral_r']:.3f}, mean of samples {b['mean_lateral_r']:.3f} -> {a['mean_lateral_r']:.3f}, "
            f"sample nearest the mean {b['consensus_lateral_r']:.3f} -> {a['consensus_lateral_r']:.3f}; "
            f"denoising loss {b['diffusion_loss']:.4f} -> {a['diffusion_loss']:.4f}; on training contexts, mean of "
            f"samples r {tb['mean_lateral_r']:.3f} -> {ta['mean_lateral_r']:.3f}")


class HeadStage(L.Callback):
    """Runs :func:`run_head_stage` when training ends, then rewrites ``checkpoint_path`` (atomically) and
    writes ``report_path``. A checkpoint records the stage (key ``head_stage``), so a resumed run that had
    already finished does not run it twice. Arguments: ``enabled`` (false: the callback does nothing, so a
    scale can carry the settings with the stage off), the two paths and :class:`HeadStageSettings`."""

    def __init__(self, checkpoint_path: str, report_path: str, enabled: bool = True, **settings: Any) -> None:
        self.enabled = bool(enabled)
        self.settings = HeadStageSettings(**settings)
        self.checkpoint_path, self.report_path = Path(checkpoint_path), Path(report_path)
        self.report: dict[str, Any] | None = None

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not self.enabled or self.report is not None or trainer.received_sigterm or trainer.fast_dev_run:
            return
        dm = trainer.datamodule
        val = dm.val_dataloader() if dm is not None and trainer.limit_val_batches else None
        self.report = run_head_stage(pl_module, dm.train_dataloader(), val, self.settings)
        log.info(summary_line(self.report))
        if trainer.logger is not None:
            flat = {f"head_stage/{when}_{k}": v for when in ("before", "after", "train_before", "train_after")
                    for k, v in self.report.get(when, {}).items()
                    if isinstance(v, float)}
            trainer.logger.log_metrics(flat, step=trainer.global_step)
        save_checkpoint_atomically(trainer, self.checkpoint_path)
        if trainer.is_global_zero:
            atomic_write_text(self.report_path, json.dumps(self.report, indent=1))

    def on_save_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict) -> None:
        if self.report is not None:
            checkpoint[CHECKPOINT_KEY] = self.report

    def on_load_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict) -> None:
        self.report = checkpoint.get(CHECKPOINT_KEY)


# ------------------------------------------------------------------------------------------------ CLI
def stage_run(run_dir: str | Path, checkpoint: str | Path | None = None, force: bool = False,
              **overrides: Any) -> dict[str, Any]:
    """Apply the stage to a finished run's checkpoint (default ``checkpoints/last.ckpt``), in place: the
    original is kept as ``<name>-pre-head-stage.ckpt`` and the new one written atomically. Settings come
    from the run's ``callbacks.head_stage`` where it has one, then ``overrides``."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    run = Path(run_dir)
    config = run_config_path(run)
    ckpt = Path(checkpoint) if checkpoint else run / "checkpoints" / "last.ckpt"
    if not ckpt.is_file():
        raise FileNotFoundError(f"checkpoint {ckpt} does not exist")
    raw = torch.load(ckpt, map_location="cpu", weights_only=False)
    if CHECKPOINT_KEY in raw and not force:
        raise ValueError(f"{ckpt} already went through the head stage (its '{CHECKPOINT_KEY}' entry); "
                         f"pass --force to run it again on top")
    cfg = OmegaConf.load(config)
    node = (cfg.get("callbacks") or {}).get("head_stage") or {}
    known = set(HeadStageSettings.__dataclass_fields__)
    from_run = {k: node[k] for k in known if k in node}  # key by key: the callback's paths need Hydra's runtime
    settings = HeadStageSettings(**{**from_run, **overrides})
    module = MammothModule(**raw["hyper_parameters"])  # from the dict already read: one load of the file
    module.load_state_dict(raw["state_dict"])
    module.eval()
    datamodule = instantiate(cfg.data)
    datamodule.prepare_data()
    datamodule.setup("fit")
    report = run_head_stage(module, datamodule.train_dataloader(), datamodule.val_dataloader(), settings)
    prefix = "ema.shadow." if module.ema is not None else "policy."
    for k, v in module.eval_policy.state_dict().items():
        if prefix + k in raw["state_dict"]:
            raw["state_dict"][prefix + k] = v
    raw[CHECKPOINT_KEY] = report
    backup = ckpt.with_name(f"{ckpt.stem}-pre-head-stage.ckpt")
    if not backup.exists():
        shutil.copy2(ckpt, backup)
    tmp = ckpt.with_name(f".{ckpt.name}.tmp")
    torch.save(raw, tmp)
    os.replace(tmp, ckpt)
    atomic_write_text(run / "head_stage.json", json.dumps(report, indent=1))
    return report


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``mammoth-head-stage``."""
    parser = argparse.ArgumentParser(prog="mammoth-head-stage", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", help="a train.py run directory (holds config.yaml and checkpoints/)")
    parser.add_argument("--checkpoint", default=None, help="default: RUN_DIR/checkpoints/last.ckpt (rewritten)")
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument("--lr", type=float, default=None)
    parser.add_argument("--mask-draws", type=int, default=None)
    parser.add_argument("--train-batches", type=int, default=None)
    parser.add_argument("--no-standardise", action="store_true")
    parser.add_argument("--force", action="store_true", help="run again on a checkpoint that went through it")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    overrides = {k: v for k, v in {"steps": args.steps, "batch_size": args.batch_size, "lr": args.lr,
                                   "mask_draws": args.mask_draws, "train_batches": args.train_batches}.items()
                 if v is not None}
    if args.no_standardise:
        overrides["standardise"] = False
    report = stage_run(args.run_dir, args.checkpoint, args.force, **overrides)
    print(summary_line(report))


if __name__ == "__main__":
    main()
