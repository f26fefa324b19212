"""Ego-velocity encoder: Fourier features of the speed followed by an MLP (paper, Implementation Details)."""

from __future__ import annotations

import math

import torch
from torch import nn


class FourierVelocityEncoder(nn.Module):
    """Encode a scalar speed into a token.

    The speed is lifted with fixed log-spaced sinusoids ``[sin(2^j pi v / v_max), cos(...)]`` (the Fourier
    features IRisPath uses to expose high-frequency structure) and then mapped to ``embed_dim`` by an MLP.
    """

    def __init__(self, embed_dim: int = 256, num_frequencies: int = 16, max_speed: float = 3.0, hidden: int = 256) -> None:
        super().__init__()
        self.register_buffer("freqs", (2.0 ** torch.arange(num_frequencies)) * math.pi / max_speed, persistent=False)
        self.mlp = nn.Sequential(
            nn.Linear(2 * num_frequencies + 1, hidden), nn.SiLU(), nn.Linear(hidden, embed_dim)
        )

    def forward(self, speed: torch.Tensor) -> torch.Tensor:
        """``speed``: ``[N, 1]`` in m/s -> ``[N, embed_dim]``."""
        angles = speed.float() * self.freqs
        return self.mlp(torch.cat([speed.float(), torch.sin(angles), torch.cos(angles)], dim=-1))
