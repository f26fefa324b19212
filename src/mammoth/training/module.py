"""The one LightningModule that trains every MAMMOTH variant and baseline.

Loss (paper, Sec. "Loss function"):
    L = alpha * L_dist + (1 - alpha) * beta * L_diff + (1 - beta) * L_MoE,
    L_MoE = lambda_aux * (CV^2(importance) + CV^2(load))      (averaged over MoE layers)
Defaults (``conf/config.yaml``): alpha = 1e-4 (NoMaD's value: the distance target is in samples, up to 20, so
its squared error is two orders larger than the noise loss), beta = 0.99 and lambda_aux = 1.0, which put
an effective weight of 0.01 on each CV^2 term, in Shazeer et al.'s 0.01-0.1 range.

L_dist is averaged over goal-conditioned samples only (NoMaD averages before masking, which scales the
loss by the share of goal samples instead of ignoring the others). L_diff counts samples whose waypoints are
a valid action (not negatives mined from other runs).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any, Mapping

import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

from mammoth.data.batch import validate_batch
from mammoth.evaluation.scan_geometry import GeometrySettings, batch_geometry
from mammoth.models.builder import build_policy, without_pretrained_weights
from mammoth.models.heads.generative import masked_mse
from mammoth.models.masking import ModalityDropout
from mammoth.models.nomad import is_nomad_state, nomad_to_policy_state
from mammoth.models.policy import POLICY_MODALITIES, MammothPolicy, Prediction
from mammoth.models.ranking import pick
from mammoth.training.ema import EMA
from mammoth.training.metrics import (
    cosine_similarity,
    make_metrics,
    subset_name,
    trajectory_errors,
    turn_agreement,
)

log = logging.getLogger(__name__)


def _plain(cfg: Any) -> Any:
    return OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg


def loss_weights(batch: Mapping[str, torch.Tensor], action_dim: int) -> torch.Tensor:
    """Which entries ``[B, T, C]`` of the normalised action count in the generative loss: every channel of
    samples with a valid action, except the cost channel (the third) of waypoints whose cost is unknown
    (``cost_valid`` False: no IMU coverage, GNM imports); unknown costs read 0 and would otherwise teach the
    head that such terrain is perfectly smooth."""
    valid = batch["action_valid"]
    b, t = batch["waypoints"].shape[:2]
    w = valid.view(b, 1, 1).expand(b, t, action_dim).clone()
    if action_dim > 2:
        w[..., 2] &= batch["cost_valid"]
    return w


def scale_gradient(x: torch.Tensor, factor: float) -> torch.Tensor:
    """``x`` in the forward pass; its gradient multiplied by ``factor`` in the backward pass (0 = detached)."""
    if factor == 1.0:
        return x
    detached = x.detach()
    return detached if factor == 0.0 else detached + factor * (x - detached)


def loss_term_weights(loss: Mapping[str, Any]) -> dict[str, float]:
    """The weight of each term of :meth:`MammothModule.losses` in the total (module docstring): ``alpha`` on the
    distance, ``(1 - alpha) * beta`` on the denoising loss, ``1 - beta`` on the MoE balance, ``lambda_plan`` and
    ``lambda_geometry`` on the training-only plan and geometry regressions."""
    alpha, beta = float(loss["alpha"]), float(loss["beta"])
    return {"dist": alpha, "diff": (1 - alpha) * beta, "moe": 1 - beta,
            "plan": float(loss.get("lambda_plan") or 0.0), "geometry": float(loss.get("lambda_geometry") or 0.0)}


def goal_distance_loss(pred: torch.Tensor, target: torch.Tensor, goal_keep: torch.Tensor) -> torch.Tensor:
    """Squared temporal-distance error averaged over the goal-conditioned samples only (see module docstring)."""
    w = goal_keep.to(pred.dtype)
    return (((pred - target) ** 2) * w).sum() / w.sum().clamp_min(1.0)


def warmup_cosine(step: int, total: int, warmup: int, floor: float = 0.0) -> float:
    """Learning-rate multiplier: linear warm-up over ``warmup`` steps, then a cosine decay from 1 to ``floor``
    at ``total``."""
    if step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress))


#: ``optim.schedule_clock``: what moves the warm-up and cosine schedule along. ``steps``: the optimizer steps
#: of ``trainer.max_steps`` (repeatable; the paper). ``steps_or_time``: the steps, or the share of
#: ``trainer.max_time`` already spent where that is further, so that a slower machine, whose run the time
#: limit stops before ``max_steps``, still ends its schedule at the floor instead of mid-decay.
SCHEDULE_CLOCKS = ("steps", "steps_or_time")


def schedule_position(step: int, total: int, elapsed_s: float | None = None, budget_s: float | None = None) -> float:
    """The (fractional) step the schedule is at: ``step``, or ``total`` times the share of the time budget
    spent (``elapsed_s / budget_s``, at most 1) where that is further."""
    if elapsed_s is None or not budget_s or budget_s <= 0:
        return float(step)
    return max(float(step), min(1.0, max(0.0, elapsed_s) / budget_s) * total)


def plan_head(policy: MammothPolicy, loss: Mapping[str, Any]) -> nn.Module | None:
    """Training-only regression of the normalised action ``[T, C]`` from the fused context, weighted by
    ``loss.lambda_plan`` (None when 0 or absent: the paper's loss).

    Why: with a few thousand samples and a from-scratch encoder stack (the CPU recipe), the denoising loss
    alone drives the fused context to a constant: the head learns the unconditional trajectory prior first
    and the context's input-dependent part shrinks (measured: its across-batch spread fell from 0.50 at
    initialisation to 0.03 after 150-600 steps, and masking every sensor left val ADE unchanged). A direct
    regression target keeps the context informative about the plan. The head is not part of the policy:
    never exported, never used at inference; ranking and sampling are the paper's."""
    weight = float(loss.get("lambda_plan", 0.0) or 0.0)
    if weight < 0:
        raise ValueError(f"loss.lambda_plan={weight} must be >= 0")
    if weight == 0:
        return None
    dim, out = policy.embed_dim, policy.horizon * policy.codec.dim
    hidden = int(loss.get("plan_hidden", dim))
    return nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, out))


def geometry_target_settings(loss: Mapping[str, Any]) -> GeometrySettings:
    """The scan features the LiDAR tokens regress (``loss.geometry_target``; defaults where keys are missing)."""
    return GeometrySettings(**dict(loss.get("geometry_target") or {}))


def geometry_head(policy: MammothPolicy, loss: Mapping[str, Any]) -> nn.Module | None:
    """Training-only regression of each kept LiDAR frame's scan geometry (nearest obstacle range and point
    count per azimuth sector, :mod:`mammoth.evaluation.scan_geometry`) from that frame's token, weighted
    by ``loss.lambda_geometry`` (None when 0 or absent: the paper's loss, or a policy without LiDAR).

    Why: ``mammoth-probe`` found that such plain features of the 4-scan context explain the expert's turn
    on held-out worlds better than the context a cpu-scale run learns end to end; a self-supervised target
    that the scan itself provides tells the from-scratch LiDAR encoder what to keep. Never exported, never
    used at inference."""
    weight = float(loss.get("lambda_geometry", 0.0) or 0.0)
    if weight < 0:
        raise ValueError(f"loss.lambda_geometry={weight} must be >= 0")
    if weight == 0 or "lidar" not in policy.modalities:
        return None
    dim = policy.embed_dim
    return nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, geometry_target_settings(loss).per_frame))


def scaled_geometry(batch: Mapping[str, torch.Tensor], context: int, settings: GeometrySettings,
                    count_scale: float) -> torch.Tensor:
    """:func:`~mammoth.evaluation.scan_geometry.batch_geometry` per frame ``[B, K, 2S]`` on a unit scale:
    ranges over ``max_range_m``, log point counts over ``count_scale`` (about ``log1p`` of a scan's points)."""
    geo = batch_geometry(batch, context, settings)[:, :-1].view(-1, context, settings.per_frame)
    s = settings.sectors
    return torch.cat([geo[..., :s] / settings.max_range_m, geo[..., s:] / count_scale], -1)


class NonFiniteLossError(FloatingPointError):
    """Raised when too many consecutive steps had a NaN/inf loss."""


class MammothModule(L.LightningModule):
    """Trains a :class:`~mammoth.models.policy.MammothPolicy` built from ``model`` (a Hydra ``model`` config).

    Args:
        model: the ``model`` config section (modalities, encoders, fusion, head, masking, ...).
        loss: ``alpha``, ``beta``, ``lambda_aux`` and ``lambda_plan`` and ``lambda_geometry`` (optional, default 0: the paper's loss;
            ``geometry_target``: the scan features' settings).
        optim: ``lr``, ``weight_decay``, ``betas``, ``warmup_fraction``, ``min_lr_ratio``.
        ema: ``enabled``, ``decay``.
        validation: ``explore`` (default true: a second, goal-masked pass per validation batch that logs
            ``val/explore_*``), ``turn_threshold_m`` (default 0.3, what counts as a turning label) and
            ``explore_subsets`` (modality subsets, each a further goal-masked pass with only those sensors:
            ``val/explore_*_<subset>``; subsets this policy lacks a sensor of are skipped).
        max_nonfinite_steps: consecutive non-finite losses tolerated (each skipped) before training stops.
    """

    def __init__(
        self,
        model: Mapping[str, Any],
        loss: Mapping[str, float],
        optim: Mapping[str, Any],
        ema: Mapping[str, Any],
        validation: Mapping[str, Any] | None = None,
        max_nonfinite_steps: int = 5,
    ) -> None:
        super().__init__()
        model, loss, optim, ema, validation = (_plain(x) for x in (model, loss, optim, ema, validation or {}))
        # the checkpoint's config names no weights file: the state dict carries the weights (without_pretrained_weights)
        self.save_hyperparameters({"model": without_pretrained_weights(model), "loss": loss, "optim": optim, "ema": ema, "validation": validation,
                                   "max_nonfinite_steps": max_nonfinite_steps})
        for key in ("alpha", "beta"):
            if not 0.0 <= float(loss[key]) <= 1.0:
                raise ValueError(f"loss.{key}={loss[key]} must be in [0, 1]")
        self.policy: MammothPolicy = build_policy(model)
        self.dropout = ModalityDropout.from_config(self.policy.modalities, model["masking"])
        self.ema = EMA(self.policy, float(ema["decay"])) if ema["enabled"] else None
        self.plan_head = plan_head(self.policy, loss)
        self.geometry_head = geometry_head(self.policy, loss)
        self._geometry = geometry_target_settings(loss) if self.geometry_head is not None else None
        self._diffusion_context_grad = float(loss.get("diffusion_context_grad", 1.0))
        if not 0.0 <= self._diffusion_context_grad <= 1.0:
            raise ValueError(f"loss.diffusion_context_grad={self._diffusion_context_grad} must be in [0, 1]")
        self.num_samples = int(model["num_samples"])
        self.validate_explore = bool(validation.get("explore", True))
        self.turn_threshold_m = float(validation.get("turn_threshold_m", 0.3))
        if self.turn_threshold_m < 0:
            raise ValueError(f"validation.turn_threshold_m={self.turn_threshold_m} must be >= 0")
        self.explore_subsets = []
        for subset in [list(x) for x in validation.get("explore_subsets") or []]:
            unknown = [m for m in subset if m not in POLICY_MODALITIES]
            if not subset or unknown:
                raise ValueError(f"validation.explore_subsets entry {subset}: "
                                 f"{'empty' if not subset else f'unknown modality {unknown}'} "
                                 f"(modalities: {list(POLICY_MODALITIES)})")
            if all(m in self.policy.modalities for m in subset):
                self.explore_subsets.append(subset)
            else:  # one scale's subsets serve every row, sensor ablations included
                log.info("validation.explore_subsets: skipping %s, which this policy (%s) does not have",
                         subset, self.policy.modalities)
        # which modality rows of the keep mask [B, M, K] each subset's pass keeps (built once, not per batch)
        self._subset_rows = [self.policy.subset_rows(subset) for subset in self.explore_subsets]
        self.val_metrics = make_metrics("val/", self.explore_subsets)
        self._nonfinite = 0
        self._skipped_step = False
        self._clip_warned = False
        self._val_counts: torch.Tensor | None = None
        self.last_expert_load: dict[str, list[float]] | None = None

    @property
    def eval_policy(self) -> MammothPolicy:
        """The EMA weights when enabled (used for validation, evaluation and export), else the live policy."""
        return self.ema.shadow if self.ema is not None else self.policy

    # -------------------------------------------------------------------------------------- training
    def losses(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """All loss terms for one batch with freshly sampled modality and goal masks."""
        p = self.policy
        b = batch["waypoints"].shape[0]
        drop, goal_drop = self.dropout.sample(b, device=self.device)
        keep = p.availability(batch) & ~drop.unsqueeze(-1)
        goal_keep = p.effective_goal_keep(batch, ~goal_drop)
        frame_tokens = p.encode_all_frames(batch, keep)
        fused = p.fuse(batch, frame_tokens, keep, goal_keep)
        x0, clipped = p.codec.encode_with_clip(batch["waypoints"], batch["cost"], self._action_scale(batch))
        weights = loss_weights(batch, p.codec.dim)
        # loss.diffusion_context_grad < 1 lets less of the denoising loss's gradient reach the encoders
        # (the paper's loss: 1); the head itself trains on the full loss either way
        l_diff = p.head.loss(scale_gradient(fused.context, self._diffusion_context_grad), x0, weights)
        l_dist = goal_distance_loss(p.distance_head(fused.context).squeeze(-1), batch["distance"], goal_keep)
        cfg = self.hparams.loss
        l_moe = float(cfg["lambda_aux"]) * fused.aux_loss
        w = loss_term_weights(cfg)
        total = w["dist"] * l_dist + w["diff"] * l_diff + w["moe"] * l_moe
        terms = {"dist": l_dist, "diff": l_diff, "moe": l_moe}
        if self.plan_head is not None:
            plan = self.plan_head(fused.context).view_as(x0)
            terms["plan"] = masked_mse(plan, x0, weights)
            total = total + w["plan"] * terms["plan"]
        if self.geometry_head is not None:
            lidar = p.modalities.index("lidar")
            kept = keep[:, lidar]
            if bool(kept.any()):
                target = scaled_geometry(batch, p.context, self._geometry, float(cfg.get("geometry_count_scale", 8.0)))
                target = target.to(frame_tokens[lidar].dtype)
                pred = self.geometry_head(frame_tokens[lidar][kept])
                terms["geometry"] = nn.functional.mse_loss(pred, target[kept])
            else:  # LiDAR dropped for the whole batch: a zero that keeps the head in the graph
                terms["geometry"] = sum(q.sum() for q in self.geometry_head.parameters()) * 0.0
            total = total + w["geometry"] * terms["geometry"]
        return {"loss": total, **terms, "masked_fraction": (~keep).float().mean(), "label_clip_fraction": clipped}

    def trainable_parameters(self) -> list[nn.Parameter]:
        """What the optimizer updates: the policy and the training-only plan and geometry heads (never the EMA copy)."""
        extra = [q for head in (self.plan_head, self.geometry_head) if head is not None for q in head.parameters()]
        return [p for p in [*self.policy.parameters(), *extra] if p.requires_grad]

    def _action_scale(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor | None:
        """Per-sample platform step scale from the batch when ``model.action.from_data`` (else the codec's)."""
        action = self.hparams.model.get("action") or {}
        if action.get("from_data", False) and "action_scale" in batch:
            return batch["action_scale"]
        return None

    def _all_ranks(self, decision: bool, every: bool) -> bool:
        """``decision`` of every rank combined (``every``: and, else or); this process's alone outside a trainer."""
        if self._trainer is None:
            return bool(decision)
        return bool(self.trainer.strategy.reduce_boolean_decision(bool(decision), all=every))

    def training_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int):
        if batch_idx == 0 and self.current_epoch == 0:
            validate_batch(batch, self.policy.context, self.policy.horizon)
        terms = self.losses(batch)
        limit = float((self.hparams.model.get("action") or {}).get("clip_warning", 0.001))
        if not self._clip_warned and float(terms["label_clip_fraction"]) > limit:
            self._clip_warned = True  # once per run: the datamodule's setup log names the dataset
            log.warning("%.2f%% of waypoint steps in this batch exceed the platform step scale and are clipped to "
                        "+-1: the labels are faster than the configured max speed (model.action / the source's "
                        "max_speed_mps)", 100 * float(terms["label_clip_fraction"]))
        # Every rank must agree: with DDP one rank skipping backward (returning None) while the others run it
        # hangs the gradient all-reduce, and a partial skip would average a real gradient with nothing.
        finite = bool(torch.isfinite(terms["loss"]))
        self._skipped_step = not self._all_ranks(finite, every=True)
        if self._skipped_step:
            self._nonfinite += 1
            log.warning("non-finite loss at step %d on %s (dist=%s diff=%s moe=%s): step skipped on every rank, "
                        "weights untouched", self.global_step, "this rank" if not finite else "another rank",
                        terms["dist"].item(), terms["diff"].item(), terms["moe"].item())
            if self._nonfinite > int(self.hparams.max_nonfinite_steps):
                raise NonFiniteLossError(f"{self._nonfinite} consecutive non-finite losses; stopping training")
            # A zero loss over every trainable parameter keeps backward (and DDP's all-reduce) in step on all
            # ranks without NaN; on_after_backward then drops the gradients so the optimizer leaves the
            # weights, moments and weight decay alone.
            return sum((p * 0.0).sum() for p in self.trainable_parameters())
        self._nonfinite = 0
        b = batch["waypoints"].shape[0]
        self.log_dict({f"train/{k}": v.detach() for k, v in terms.items()}, on_step=True, on_epoch=True, batch_size=b,
                      prog_bar=False)
        self.log("train/loss_step", terms["loss"].detach(), prog_bar=True, on_step=True, on_epoch=False, batch_size=b)
        return terms["loss"]

    def on_after_backward(self) -> None:
        if self._skipped_step:  # see training_step: AdamW skips parameters whose gradient is None
            for p in self.trainable_parameters():
                p.grad = None

    def optimizer_step(self, *args, **kwargs) -> None:
        super().optimizer_step(*args, **kwargs)
        # Here rather than in on_train_batch_end: callbacks (checkpointing) run before the module's
        # on_train_batch_end, so a checkpoint saved there would miss this step's EMA update.
        if self.ema is not None and not self._skipped_step:
            self.ema.update(self.policy)

    # -------------------------------------------------------------------------------------- validation
    def validation_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> None:
        p = self.eval_policy
        keep = p.availability(batch)
        goal_keep = p.effective_goal_keep(batch, torch.ones_like(batch["goal_available"]))
        gen = torch.Generator().manual_seed(batch_idx)
        valid = batch["action_valid"]
        explore = self.validate_explore and bool(valid.any())
        # one encoding of the frames for every pass: the goal token and the kept sensors differ
        frame_tokens = p.encode_all_frames(batch, keep)
        fused = p.fuse(batch, frame_tokens, keep, goal_keep)
        scale = self._action_scale(batch)
        pred = p.predict_from_context(fused, self.num_samples, generator=gen, action_scale=scale)
        b = valid.shape[0]
        if valid.any():
            target = batch["waypoints"][valid]
            ade, fde = trajectory_errors(pred.chosen[valid], target)
            all_ade = (pred.trajectories[valid] - target.unsqueeze(1)).norm(dim=-1).mean(-1)
            self.val_metrics["ade"].update(ade)
            self.val_metrics["fde"].update(fde)
            self.val_metrics["best_of_n_ade"].update(all_ade.min(dim=1).values)
            self.val_metrics["cos_sim"].update(cosine_similarity(pred.chosen[valid], target))
            if pred.costs is not None:
                chosen_cost = pred.costs[torch.arange(b, device=valid.device), pred.chosen_index][valid]
                known = batch["cost_valid"][valid].to(chosen_cost.dtype)  # unknown costs are not a target
                n = known.sum(-1)
                if bool((n > 0).any()):
                    err = ((chosen_cost - batch["cost"][valid]).abs() * known).sum(-1)
                    self.val_metrics["cost_mae"].update(err[n > 0] / n[n > 0])
        if goal_keep.any():
            self.val_metrics["dist_mse"].update((pred.distance[goal_keep] - batch["distance"][goal_keep]) ** 2)
            if int(goal_keep.sum()) > 1:  # a correlation needs two samples
                self.val_metrics["dist_r"].update(pred.distance[goal_keep].float(),
                                                  batch["distance"][goal_keep].float())
        if explore:
            no_goal = torch.zeros_like(goal_keep)
            passes = [(keep, ""), *((keep & rows.to(keep.device), f"_{subset_name(subset)}")
                                    for rows, subset in zip(self._subset_rows, self.explore_subsets))]
            for sub_keep, suffix in passes:
                explored = p.predict_from_context(p.fuse(batch, frame_tokens, sub_keep, no_goal), self.num_samples,
                                                  generator=torch.Generator().manual_seed(batch_idx),
                                                  action_scale=scale)
                self._validate_exploration(explored, batch, valid, suffix)
                if not suffix:
                    self._validate_goal_effect(pred, explored, batch, valid & goal_keep)
        if pred.expert_counts is not None:
            counts = pred.expert_counts.sum(0)  # [routers, experts]
            self._val_counts = counts if self._val_counts is None else self._val_counts + counts

    def _validate_exploration(self, pred: Prediction, batch: Mapping[str, torch.Tensor], valid: torch.Tensor,
                              suffix: str = "") -> None:
        """Metrics of a goal-masked pass: in exploration the sensors alone must explain a turn (the goal pass
        can read it off the goal image), so this is where a context blind to obstacles shows. ``suffix`` names
        the modality subset the pass kept ("" = every available sensor)."""
        chosen, target = pred.chosen[valid], batch["waypoints"][valid]
        if not suffix:
            self.val_metrics["explore_ade"].update(trajectory_errors(chosen, target)[0])
        agree = turn_agreement(chosen, target, self.turn_threshold_m)
        if agree.numel():
            self.val_metrics[f"explore_turn_agreement{suffix}"].update(agree)
        lateral = target[:, -1, 1].float()
        self.val_metrics[f"explore_lateral_r{suffix}"].update(chosen[:, -1, 1].float(), lateral)
        mean_lateral = pred.trajectories[valid][:, :, -1, 1].float().mean(1)
        self.val_metrics[f"explore_mean_lateral_r{suffix}"].update(mean_lateral, lateral)
        consensus = pick("consensus", pred.trajectories[valid], None)
        self.val_metrics[f"explore_consensus_lateral_r{suffix}"].update(consensus[:, -1, 1].float(), lateral)

    def _validate_goal_effect(self, with_goal: Prediction, masked: Prediction, batch: Mapping[str, torch.Tensor],
                              rows: torch.Tensor) -> None:
        """Does the goal image steer? The same samples with the goal and goal-masked (same sensors, same noise
        seed): the move of the samples' mean lateral end, and whether it goes where the masked pass falls short
        of the label (:func:`~mammoth.training.metrics.make_metrics`)."""
        if int(rows.sum()) < 2:  # a correlation needs two samples
            return
        label = batch["waypoints"][rows][:, -1, 1].float()
        goal = with_goal.trajectories[rows][:, :, -1, 1].float().mean(1)
        free = masked.trajectories[rows][:, :, -1, 1].float().mean(1)
        self.val_metrics["goal_shift_m"].update((goal - free).abs())
        self.val_metrics["goal_mean_lateral_r"].update(goal, label)
        self.val_metrics["goal_shift_r"].update(goal - free, label - free)

    def on_validation_epoch_end(self) -> None:
        values = {}
        for name, metric in self.val_metrics.items():
            # Metrics never updated (e.g. cost without heuristic) are not logged. The decision is taken over
            # all ranks: compute() synchronises, so a rank that saw no update must still take part.
            if self._all_ranks(bool(metric.update_count), every=False):
                values[name] = metric.compute()
            metric.reset()
        if values:
            self.log_dict(values, prog_bar=True)
        counts = self._val_counts
        if self._trainer is not None and self.trainer.world_size > 1:  # expert-load counts of all ranks
            have_all = self._all_ranks(counts is not None, every=True)
            if self._all_ranks(counts is not None, every=False):
                if not have_all:  # raised on every rank alike, so none waits in the reduction below
                    raise RuntimeError("expert-load counts on some ranks only: every rank must validate batches")
                counts = self.trainer.strategy.reduce(counts.float(), reduce_op="sum")
        if counts is not None:
            load = counts / counts.sum(-1, keepdim=True).clamp_min(1.0)
            names = [*self.policy.modalities, "context"] if load.shape[0] > 1 else ["joint"]
            self.last_expert_load = {n: load[i].tolist() for i, n in enumerate(names)}
            for i, n in enumerate(names):
                if counts[i].sum() > 0:
                    self.log(f"val/expert_load_cv/{n}", load[i].std() / load[i].mean().clamp_min(1e-8))
            self._val_counts = None

    # -------------------------------------------------------------------------------------- optimiser
    def configure_optimizers(self):
        cfg = self.hparams.optim
        opt = build_adamw(self.trainable_parameters(), cfg)
        total = self._total_steps()
        warmup = int(float(cfg["warmup_fraction"]) * total)
        floor = float(cfg["min_lr_ratio"])

        timer = self._schedule_timer(str(cfg.get("schedule_clock", "steps")))

        def multiplier(step: int) -> float:
            if timer is None:
                return warmup_cosine(step, total, warmup, floor)
            elapsed, left = timer.time_elapsed("train"), timer.time_remaining("train")
            return warmup_cosine(schedule_position(step, total, elapsed, elapsed + (left or 0.0)), total, warmup, floor)

        sched = torch.optim.lr_scheduler.LambdaLR(opt, multiplier)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    def _schedule_timer(self, clock: str) -> Any:
        """The trainer's time limit (Lightning's ``Timer``, which a resumed run restores) for
        ``optim.schedule_clock=steps_or_time``; None for ``steps``."""
        if clock not in SCHEDULE_CLOCKS:
            raise ValueError(f"optim.schedule_clock={clock!r}; allowed {list(SCHEDULE_CLOCKS)}")
        if clock == "steps":
            return None
        from lightning.pytorch.callbacks import Timer

        timers = [c for c in self.trainer.callbacks if isinstance(c, Timer)]
        if not timers or timers[0].time_remaining("train") is None:
            raise ValueError("optim.schedule_clock=steps_or_time needs a time limit: set trainer.max_time")
        return timers[0]

    def _total_steps(self) -> int:
        """Optimizer steps of the whole run, for the cosine schedule.

        ``trainer.estimated_stepping_batches`` is not used: it sets up the training data loader before a
        resumed run's loader position is restored, which would silently restart the epoch from its start.
        """
        t = self.trainer
        if t.max_steps and t.max_steps > 0:
            return int(t.max_steps)
        loader = t.datamodule.train_dataloader() if t.datamodule is not None else None
        batches = len(loader) if loader is not None else 1
        limit = t.limit_train_batches
        batches = int(limit) if isinstance(limit, int) else max(1, int(batches * float(limit)))
        per_epoch = math.ceil(batches / max(1, t.accumulate_grad_batches))
        return max(1, per_epoch * max(1, int(t.max_epochs or 1)))

    # -------------------------------------------------------------------------------------- weights
    def load_policy_weights(self, path: str) -> None:
        """Initialise policy (and EMA) weights for fine-tuning (``init_from=``) from a mammoth checkpoint or from
        the NoMaD authors' state dict format (``experiment=nomad`` only: :mod:`mammoth.models.nomad`)."""
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        state = ckpt.get("state_dict", ckpt)
        src = {k[len("ema.shadow."):]: v for k, v in state.items() if k.startswith("ema.shadow.")}
        if not src and is_nomad_state(state):
            src = nomad_to_policy_state(state)
        if not src:
            src = {k[len("policy."):]: v for k, v in state.items() if k.startswith("policy.")}
        if not src:
            raise ValueError(f"init_from={path}: no 'policy.*' or 'ema.shadow.*' weights in this checkpoint")
        missing, unexpected = self.policy.load_state_dict(src, strict=False)
        if missing:
            raise ValueError(f"init_from={path} does not match this architecture: missing {missing[:5]} ...")
        if unexpected:
            log.warning("init_from=%s: ignoring %d unexpected keys, e.g. %s", path, len(unexpected), unexpected[:3])
        if self.ema is not None:
            self.ema.shadow.load_state_dict(self.policy.state_dict())


#: ``optim.implementation``: AdamW's per-parameter loop, its multi-tensor (foreach) form, or its fused kernel.
ADAMW_IMPLEMENTATIONS = ("for_loop", "foreach", "fused")


def build_adamw(params: Any, optim: Mapping[str, Any]) -> torch.optim.AdamW:
    """AdamW from the ``optim`` config (``lr``, ``weight_decay``, ``betas``, ``implementation``).

    The three implementations compute the same update (equal to float32 rounding, tested); ``fused`` and
    ``foreach`` run it in a few kernels over all parameters instead of ~10 small ops per parameter tensor
    (this policy has ~300), which is dispatch overhead on CPU. A missing key means ``for_loop`` (old configs).
    """
    impl = str(optim.get("implementation", "for_loop"))
    if impl not in ADAMW_IMPLEMENTATIONS:
        raise ValueError(f"optim.implementation={impl!r}; expected one of {ADAMW_IMPLEMENTATIONS}")
    kw: dict[str, bool] = {"fused": True} if impl == "fused" else {"foreach": impl == "foreach"}
    return torch.optim.AdamW(params, lr=float(optim["lr"]), weight_decay=float(optim["weight_decay"]),
                             betas=tuple(optim["betas"]), **kw)


def load_eval_policy(checkpoint: str | Path, device: str = "cpu") -> MammothPolicy:
    """The EMA (else live) policy of a mammoth checkpoint in eval mode; the checkpoint carries its model config."""
    path = Path(checkpoint)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    module = MammothModule.load_from_checkpoint(str(path), map_location=device, weights_only=False)
    return module.eval_policy.eval().to(device)
