"""Validation metrics of trajectory quality (torchmetrics, so they reduce correctly across devices)."""

from __future__ import annotations

import torch
from torchmetrics import MeanMetric, MetricCollection


def trajectory_errors(pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample ADE and FDE in metres for ``pred, target [B, T, 2]``."""
    err = (pred - target).norm(dim=-1)
    return err.mean(-1), err[:, -1]


def cosine_similarity(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-sample cosine similarity of the flattened per-step displacements (NoMaD's action similarity)."""
    d_pred = torch.diff(pred, dim=1, prepend=torch.zeros_like(pred[:, :1])).flatten(1)
    d_true = torch.diff(target, dim=1, prepend=torch.zeros_like(target[:, :1])).flatten(1)
    return torch.nn.functional.cosine_similarity(d_pred, d_true, dim=1, eps=1e-8)


def make_metrics(prefix: str) -> MetricCollection:
    """ADE/FDE of the chosen trajectory, best-of-N ADE, cosine similarity, distance MSE and cost MAE."""
    names = ["ade", "fde", "best_of_n_ade", "cos_sim", "dist_mse", "cost_mae"]
    return MetricCollection({n: MeanMetric() for n in names}, prefix=prefix)
