"""Validation metrics of trajectory quality (torchmetrics, so they reduce correctly across devices)."""

from __future__ import annotations

import torch
from torchmetrics import MeanMetric, MetricCollection, PearsonCorrCoef


def trajectory_errors(pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample ADE and FDE in metres for ``pred, target [B, T, 2]``."""
    err = (pred - target).norm(dim=-1)
    return err.mean(-1), err[:, -1]


def cosine_similarity(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-sample cosine similarity of the flattened per-step displacements (NoMaD's action similarity)."""
    d_pred = torch.diff(pred, dim=1, prepend=torch.zeros_like(pred[:, :1])).flatten(1)
    d_true = torch.diff(target, dim=1, prepend=torch.zeros_like(target[:, :1])).flatten(1)
    return torch.nn.functional.cosine_similarity(d_pred, d_true, dim=1, eps=1e-8)


def turn_agreement(pred: torch.Tensor, target: torch.Tensor, threshold_m: float) -> torch.Tensor:
    """Per turning sample: 1 where the predicted last waypoint lies on the same side as the label's, else 0.

    ``pred, target [B, T, 2]`` in the vehicle frame (x forward, y left). A sample turns when its label's last
    waypoint is more than ``threshold_m`` to either side; the others are left out (the result has one entry per
    turning sample, possibly none). 0.5 is chance: the figure asks whether the policy turns the way the expert
    did where the expert turned, which ADE and cosine similarity, dominated by the forward motion, hide.
    """
    return side_agreement(pred[:, -1, 1], target[:, -1, 1], threshold_m)


def side_agreement(lateral_pred: torch.Tensor, lateral_true: torch.Tensor, threshold_m: float) -> torch.Tensor:
    """:func:`turn_agreement` on lateral offsets ``[B]`` of the last waypoint (one entry per turning label)."""
    if threshold_m < 0:
        raise ValueError(f"turn threshold {threshold_m} m must be >= 0")
    turning = lateral_true.abs() > threshold_m
    return (torch.sign(lateral_pred[turning]) == torch.sign(lateral_true[turning])).float()


def subset_name(modalities: list[str] | tuple[str, ...]) -> str:
    """Metric-name suffix of a modality subset: ``[lidar, velocity]`` -> ``lidar_velocity``."""
    return "_".join(modalities)


def make_metrics(prefix: str, subsets: list[list[str]] | tuple = ()) -> MetricCollection:
    """ADE/FDE of the chosen trajectory, best-of-N ADE, cosine similarity, the distance's MSE and correlation
    with its label, and cost MAE (goal-conditioned), and the exploration pass's (goal masked) ADE, turn
    agreement and correlation of the last waypoint's lateral offset with the label's, for the chosen
    trajectory, for the mean of the samples (less sampling noise: whether the context carries the turn at all)
    and for the sample nearest that mean (what ``model.ranking=consensus`` would drive). Each modality subset
    in ``subsets`` adds its own goal-masked turn agreement and correlations (``explore_*_<subset>``).

    Whether the goal image steers (samples with a goal and a valid action, mean of the samples' lateral end):
    ``goal_mean_lateral_r`` (the goal pass's correlation with the label, beside ``explore_mean_lateral_r``),
    ``goal_shift_m`` (how far the goal moves it from the goal-masked pass, m) and ``goal_shift_r`` (the
    correlation of that move with what the masked pass misses, label minus masked: ~0 when the goal is
    ignored or moves the prediction at random)."""
    names = ["ade", "fde", "best_of_n_ade", "cos_sim", "dist_mse", "cost_mae", "explore_ade"]
    metrics: dict = {n: MeanMetric() for n in names}
    # dist_mse alone cannot tell a head that ranks goals from one that predicts the labels' mean (its MSE is
    # the labels' variance, ~37 for goals 0-20 frames ahead); the topological memory needs the ranking
    metrics["dist_r"] = PearsonCorrCoef()
    metrics["goal_shift_m"] = MeanMetric()
    metrics["goal_mean_lateral_r"] = PearsonCorrCoef()
    metrics["goal_shift_r"] = PearsonCorrCoef()
    for suffix in ["", *(f"_{subset_name(s)}" for s in subsets)]:
        metrics[f"explore_turn_agreement{suffix}"] = MeanMetric()
        metrics[f"explore_lateral_r{suffix}"] = PearsonCorrCoef()
        metrics[f"explore_mean_lateral_r{suffix}"] = PearsonCorrCoef()
        metrics[f"explore_consensus_lateral_r{suffix}"] = PearsonCorrCoef()
    return MetricCollection(metrics, prefix=prefix)
