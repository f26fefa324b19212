"""Normalisation of waypoint (+ traversability cost) sequences for the generative heads.

A trajectory of ``T`` waypoints ``(x_i, y_i)`` in metres (robot frame, x forward, y left) is turned into
per-step displacements, divided by ``max_step_m`` and clipped to [-1, 1]; the cost ``c_i`` in [0, 1] becomes
``2 c_i - 1``. Displacements (as NoMaD does) keep every channel in the same range whatever the horizon.
Decoding integrates the displacements back to positions and maps the cost back to [0, 1].
"""

from __future__ import annotations

import torch


class ActionCodec:
    """Encode labels to the generator's normalised space and decode samples back to metres and cost."""

    def __init__(self, max_step_m: float, heuristic: bool) -> None:
        if max_step_m <= 0:
            raise ValueError(f"model.action.max_step_m must be > 0, got {max_step_m}")
        self.max_step_m = float(max_step_m)
        self.heuristic = heuristic

    @property
    def dim(self) -> int:
        """Channels per waypoint: (x, y, c) with the heuristic, (x, y) without."""
        return 3 if self.heuristic else 2

    def encode(self, waypoints: torch.Tensor, cost: torch.Tensor) -> torch.Tensor:
        """``waypoints [..., T, 2]``, ``cost [..., T]`` -> ``[..., T, dim]`` in [-1, 1]."""
        deltas = torch.diff(waypoints, dim=-2, prepend=torch.zeros_like(waypoints[..., :1, :]))
        z = (deltas / self.max_step_m).clamp(-1.0, 1.0)
        if self.heuristic:
            z = torch.cat([z, (2.0 * cost.clamp(0.0, 1.0) - 1.0).unsqueeze(-1)], dim=-1)
        return z

    def decode(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``[..., T, dim]`` -> ``(waypoints [..., T, 2] in metres, cost [..., T] in [0, 1] or None)``."""
        waypoints = torch.cumsum(z[..., :2].clamp(-1.0, 1.0) * self.max_step_m, dim=-2)
        cost = ((z[..., 2] + 1.0) / 2.0).clamp(0.0, 1.0) if self.heuristic else None
        return waypoints, cost
