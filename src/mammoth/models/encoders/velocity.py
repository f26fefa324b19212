"""Ego-velocity encoder: Fourier features of the speed followed by an MLP (paper, Implementation Details)."""

from __future__ import annotations

import math

import torch
from torch import nn


def octave_count(max_speed: float, resolution: float) -> int:
    """Octaves ``2^j pi / max_speed`` (j = 0, 1, ...) whose top stays at or below ``pi / resolution``.

    The lowest sinusoid spans the whole speed range with half a period (one-to-one over [0, max_speed]); each
    octave halves the period, and the last one still has a half-period of at least ``resolution``, so no
    feature oscillates faster than the speeds it must tell apart (faster ones only alias sensor noise)."""
    if not max_speed > 0 or not resolution > 0:
        raise ValueError(f"max_speed and resolution must be > 0, got {max_speed}, {resolution}")
    return max(1, int(math.floor(math.log2(max_speed / resolution) + 1e-9)) + 1)


class FourierVelocityEncoder(nn.Module):
    """Encode a scalar speed into a token.

    The speed is lifted with fixed log-spaced sinusoids ``[sin(2^j pi v / v_max), cos(...)]`` (the Fourier
    features IRisPath uses to expose high-frequency structure) and then mapped to ``embed_dim`` by an MLP.
    The octaves run from the speed range ``max_speed`` down to ``resolution`` (:func:`octave_count`); an explicit
    ``num_frequencies`` (checkpoints written before: 16 octaves, up to 3.4e4 rad per m/s) overrides that.
    """

    def __init__(self, embed_dim: int = 256, num_frequencies: int | None = None, max_speed: float = 10.0,
                 resolution: float = 0.05, hidden: int = 256) -> None:
        super().__init__()
        n = int(num_frequencies) if num_frequencies is not None else octave_count(max_speed, resolution)
        self.register_buffer("freqs", (2.0 ** torch.arange(n)) * math.pi / max_speed, persistent=False)
        self.mlp = nn.Sequential(nn.Linear(2 * n + 1, hidden), nn.SiLU(), nn.Linear(hidden, embed_dim))

    def forward(self, speed: torch.Tensor) -> torch.Tensor:
        """``speed``: ``[N, 1]`` in m/s -> ``[N, embed_dim]``."""
        angles = speed.float() * self.freqs
        return self.mlp(torch.cat([speed.float(), torch.sin(angles), torch.cos(angles)], dim=-1))
