"""Goal warm start: fit the goal encoder on the temporal distance alone before the policy trains.

At cpu scale the distance head learnt nothing (held-out r 0.05, its error the labels' variance; the
topological memory then skips the map), while the images plainly carry the distance (the mean absolute
difference of current and goal frame alone: r 0.62, ``mammoth-distance-probe``). A fresh goal encoder
supervised on the distance alone learns it within the policy's step budget (held-out r 0.56 and 0.58 after
900-1,000 steps in two seeds, report/cpu/REPRODUCE.md "A distance gradient that reaches the goal encoder");
inside the policy its gradient is the plan and denoising losses', which do not ask for the distance.

:func:`resolve_goal_warm_start` runs in ``train.py`` after the data are prepared and before the policy is
built: it fits the goal encoder (the NoMaD stack of current frame and goal image) with an MLP of the distance
head's shape on the goal-conditioned samples of the run's own training loader (held-out worlds only score
it), caches the result by datasets, data settings, encoder and fit, and sets ``model.goal.pretrained_path``:
:class:`~mammoth.models.encoders.image.EfficientNetEncoder` then loads the whole fitted encoder (stem,
features and projection). The run's ``config.yaml`` names the file; checkpoints do not (the state dict
carries the weights). The paper trains every encoder end to end from the start: ``goal_warm_start.enabled=false``
(the root config's default) is that.

Measured (same REPRODUCE section): the policy's own training erases the fit. 150 steps of the cpu recipe's loss
took the goal token's held-out r from 0.67 to 0.08 and the fused context's from 0.50 to 0.09, with
``loss.alpha`` 0.01 or 0.1; so it stays off until the goal encoder keeps what it learnt.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, open_dict
from tqdm import tqdm

from mammoth.evaluation.context_probe import pearson
from mammoth.models.builder import ConfigError
from mammoth.models.encoders.image import GOAL_WARM_START_FORMAT
from mammoth.models.policy import distance_mlp
from mammoth.training.warm_start import check_fit_settings

log = logging.getLogger(__name__)

#: bump when the fit changes in a way that should refit cached goal encoders
GOAL_WARM_START_VERSION = 2


@dataclass(frozen=True)
class GoalWarmStart:
    """The ``goal_warm_start`` config node (conf/config.yaml): whether and how the goal encoder is fitted."""

    enabled: bool = False
    steps: int = 1000              # AdamW steps, one training batch's goal-conditioned samples each
    lr: float = 1e-3
    weight_decay: float = 1e-2
    eval_every: int = 250          # held-out r of the distance is logged at these steps (nothing is chosen on it)
    eval_batches: int = 30         # held-out batches scored
    cache_dir: str | None = None   # null: beside the first dataset, in readouts/

    def __post_init__(self) -> None:
        check_fit_settings(self, "goal_warm_start", ("steps", "eval_every", "eval_batches"))


def goal_key(datasets: list[Path], data_cfg: Mapping[str, Any], encoder: Mapping[str, Any],
             settings: GoalWarmStart, embed_dim: int, seed: int) -> str:
    """Hash of everything that decides the fitted encoder: the datasets' manifests, the data settings (goal
    sampling, split, batches), the encoder (not its memory layout, which changes only float32 rounding), the fit
    and the seed."""
    blob = {"version": GOAL_WARM_START_VERSION,
            "manifests": [hashlib.sha1((d / "manifest.json").read_bytes()).hexdigest() for d in datasets],
            "data": {k: v for k, v in data_cfg.items() if k not in ("num_workers", "persistent_workers", "pin_memory")},
            "encoder": {k: v for k, v in encoder.items() if k not in ("pretrained_path", "channels_last")},
            "fit": {k: v for k, v in asdict(settings).items() if k not in ("enabled", "cache_dir")},
            "embed_dim": int(embed_dim), "seed": int(seed)}
    return hashlib.sha1(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:12]


def goal_inputs(batch: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The goal encoder's input (current RGB frame stacked with the goal image, ``[N, 6, H, W]``) and the
    distance label of a batch's samples that have a goal image; None when none has."""
    g = batch["goal_available"].bool()
    if not bool(g.any()):
        return None
    return torch.cat([batch["rgb"][:, -1][g], batch["goal_rgb"][g]], dim=1), batch["distance"][g].float()


def _batches(loader: Any) -> Iterator[Mapping[str, torch.Tensor]]:
    """``loader``'s batches, epoch after epoch."""
    while True:
        empty = True
        for batch in loader:
            empty = False
            yield batch
        if empty:
            raise ConfigError("goal_warm_start: the training loader yields no batch")


@torch.no_grad()
def _score(encoder: torch.nn.Module, head: torch.nn.Module, held_out: list[tuple[torch.Tensor, torch.Tensor]]
           ) -> dict[str, float]:
    encoder.eval()
    head.eval()
    pred = torch.cat([head(encoder(x)).squeeze(-1) for x, _ in held_out])
    label = torch.cat([y for _, y in held_out])
    encoder.train()
    head.train()
    return {"val_r": pearson(pred, label), "val_mse": float(((pred - label) ** 2).mean()),
            "val_label_var": float(label.var(unbiased=False)), "val_pred_std": float(pred.std())}


def fit_goal_encoder(encoder_cfg: Mapping[str, Any], embed_dim: int, train_loader: Any, val_loader: Any,
                     settings: GoalWarmStart, seed: int, out: Path, progress: bool = True) -> dict[str, Any]:
    """Fit a fresh goal encoder and a distance MLP on the distance labels of ``train_loader``'s batches, score
    them on ``val_loader``'s first ``eval_batches`` and save both to ``out`` (atomically); returns the fit's
    summary, also written beside it as ``<out>.json``. The global RNG is left as it was."""
    from mammoth.data.storage import atomic_write_json

    t0 = time.time()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        encoder = instantiate({**encoder_cfg, "pretrained_path": None}).train()
        head = distance_mlp(embed_dim).train()
        held_out = [x for x in (goal_inputs(b) for _, b in zip(range(settings.eval_batches), val_loader)) if x]
        if not held_out:
            raise ConfigError("goal_warm_start: no held-out sample has a goal image")
        opt = torch.optim.AdamW([*encoder.parameters(), *head.parameters()], lr=settings.lr,
                                weight_decay=settings.weight_decay)
        # cosine decay to 0: the last steps settle the weights and BatchNorm's running statistics, which the
        # held-out score (eval mode) and the policy's inference use
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 0.5 * (1 + math.cos(math.pi * min(i, settings.steps)
                                                                                   / settings.steps)))
        batches = _batches(train_loader)
        curve, losses = [], []
        bar = tqdm(range(1, settings.steps + 1), desc="goal warm start", disable=not progress, leave=False)
        for step in bar:
            inputs = None
            while inputs is None:
                inputs = goal_inputs(next(batches))
            x, y = inputs
            if step == 1:  # start at the labels' mean: a first error of ~10 frames would jolt the fresh encoder
                with torch.no_grad():
                    head[-1].bias.fill_(float(y.mean()))
            loss = torch.nn.functional.mse_loss(head(encoder(x)).squeeze(-1), y)
            value = loss.item()
            if not math.isfinite(value):
                raise FloatingPointError(f"goal_warm_start: non-finite distance loss at step {step}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(value)
            bar.set_postfix(loss=f"{value:.1f}", refresh=False)
            if step % settings.eval_every == 0 or step == settings.steps:
                row = {"step": step, "train_mse": sum(losses) / len(losses), **_score(encoder, head, held_out)}
                losses = []
                curve.append(row)
                log.info("goal_warm_start: step %d held-out distance r %.3f (mse %.1f, labels' variance %.1f)",
                         step, row["val_r"], row["val_mse"], row["val_label_var"])
    summary = {"format": GOAL_WARM_START_FORMAT, "settings": asdict(settings), "curve": curve, "final": curve[-1],
               "held_out_samples": int(sum(len(y) for _, y in held_out)), "wall_s": round(time.time() - t0, 1)}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    torch.save({"format": GOAL_WARM_START_FORMAT, "in_channels": int(encoder.in_channels), "embed_dim": int(embed_dim),
                "state_dict": encoder.state_dict(), "distance_head": head.state_dict(), "meta": summary}, tmp)
    tmp.replace(out)
    atomic_write_json(out.with_name(out.name + ".json"), summary)
    return summary


def resolve_goal_warm_start(cfg: DictConfig, datamodule: Any, progress: bool = True) -> Path | None:
    """Fit (or reuse) the goal encoder and point ``model.goal.pretrained_path`` at it.

    Does nothing (returns None) when ``goal_warm_start.enabled`` is false, when the model has no goal encoder,
    when the goal encoder already names its weights, and when the policy's weights come from elsewhere
    (``init_from``: a fine-tuning row; ``ckpt_path``: a resumed run)."""
    node = cfg.get("goal_warm_start")
    settings = GoalWarmStart(**(OmegaConf.to_container(node, resolve=True) if node is not None else {}))
    if not settings.enabled:
        return None
    goal = cfg.model.get("goal")
    if not goal:
        log.info("goal_warm_start: this model has no goal encoder; nothing to warm-start")
        return None
    if goal.get("pretrained_path"):
        log.info("goal_warm_start: model.goal.pretrained_path=%s is set; it is used as given", goal.pretrained_path)
        return None
    for key in ("init_from", "ckpt_path"):
        if cfg.get(key):
            log.info("goal_warm_start: the policy's weights come from %s=%s; no warm start", key, cfg.get(key))
            return None
    if not hasattr(datamodule, "all_entries"):
        raise ConfigError(f"goal_warm_start: {type(datamodule).__name__} does not list its datasets; set "
                          "goal_warm_start.enabled=false")
    datasets = [Path(e["path"]).resolve() for e in datamodule.all_entries()]
    if not datasets:
        raise ConfigError("goal_warm_start: the run trains on no dataset (data.datasets is empty)")
    encoder = OmegaConf.to_container(goal, resolve=True)
    data_cfg = OmegaConf.to_container(cfg.data, resolve=True)
    key = goal_key(datasets, data_cfg, encoder, settings, int(cfg.model.embed_dim), int(cfg.seed))
    root = Path(settings.cache_dir).expanduser() if settings.cache_dir else datasets[0].parent / "readouts"
    out = root / f"goal-{key}.pt"
    if out.is_file():
        log.info("goal_warm_start: reusing the goal encoder %s", out)
    else:
        datamodule.setup("fit")
        log.info("goal_warm_start: fitting the goal encoder on the distance (%d steps) -> %s", settings.steps, out)
        summary = fit_goal_encoder(encoder, int(cfg.model.embed_dim), datamodule.train_dataloader(),
                                   datamodule.val_dataloader(), settings, int(cfg.seed), out, progress)
        f = summary["final"]
        log.info("goal_warm_start: held-out distance r %.3f (mse %.1f against the labels' variance %.1f) after "
                 "%d steps, %.0f s", f["val_r"], f["val_mse"], f["val_label_var"], f["step"], summary["wall_s"])
    with open_dict(cfg.model.goal):
        cfg.model.goal.pretrained_path = str(out)
    return out
