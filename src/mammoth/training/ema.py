"""Exponential moving average of the policy weights, used for validation, evaluation and export."""

from __future__ import annotations

import copy

import torch
from torch import nn


class EMA(nn.Module):
    """Keeps ``shadow``, an EMA copy of ``model``, with NoMaD-style warm-up of the decay.

    The decay at update ``n`` is ``min(decay, (1 + n) / (10 + n))`` so early weights are not frozen in.
    Buffers (BatchNorm statistics) are copied, not averaged. The shadow lives in the LightningModule, so it is
    saved in and restored from checkpoints with everything else.
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        super().__init__()
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"ema.decay={decay} must be in [0, 1)")
        self.decay = decay
        self.shadow = copy.deepcopy(model)
        self.shadow.requires_grad_(False)
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        n = float(self.updates)
        d = min(self.decay, (1.0 + n) / (10.0 + n))
        for s, p in zip(self.shadow.parameters(), model.parameters()):
            s.lerp_(p.detach(), 1.0 - d)
        for s, b in zip(self.shadow.buffers(), model.buffers()):
            s.copy_(b)
