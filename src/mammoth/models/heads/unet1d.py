"""A 1-D conditional U-Net noise-prediction network (Chi et al., Diffusion Policy, 2023), written for mammoth.

Residual blocks of Conv1d-GroupNorm-Mish are modulated by FiLM computed from the diffusion-step embedding
concatenated with the global condition (the fused observation/goal context): a per-channel scale and bias
(``cond_predict_scale=True``) or a bias only (``False``, what NoMaD trains with).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn


class SinusoidalEmbedding(nn.Module):
    """Transformer-style sinusoidal embedding of the (possibly fractional) diffusion step."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / max(half - 1, 1))
        angles = t.float().unsqueeze(-1) * freqs
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


def _conv_block(c_in: int, c_out: int, kernel: int, groups: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish())


class FiLMResBlock(nn.Module):
    """Two conv blocks with a FiLM modulation in between and a residual connection.

    ``predict_scale``: the FiLM linear gives ``[scale, bias]`` (``2 * c_out``); otherwise only a bias (``c_out``).
    """

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int, predict_scale: bool = True) -> None:
        super().__init__()
        self.block1 = _conv_block(c_in, c_out, kernel, groups)
        self.block2 = _conv_block(c_out, c_out, kernel, groups)
        self.predict_scale = predict_scale
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, (2 if predict_scale else 1) * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.block1(x)
        film = self.film(cond).unsqueeze(-1)
        if self.predict_scale:
            scale, bias = film.chunk(2, dim=1)
            h = h * scale + bias
        else:
            h = h + film
        h = self.block2(h)
        return h + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """Predicts noise (or velocity) for ``x [B, T, C]`` given step ``t [B]`` and condition ``cond [B, G]``."""

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        step_embed_dim: int = 256,
        down_dims: Sequence[int] = (64, 128, 256),
        kernel_size: int = 5,
        n_groups: int = 8,
        cond_predict_scale: bool = True,
    ) -> None:
        super().__init__()
        self.cond_predict_scale = cond_predict_scale
        self.step_embed = nn.Sequential(
            SinusoidalEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim
        dims = [input_dim, *down_dims]
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(zip(dims[:-1], dims[1:])):
            last = i == len(down_dims) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        FiLMResBlock(c_in, c_out, cond_dim, kernel_size, n_groups, cond_predict_scale),
                        FiLMResBlock(c_out, c_out, cond_dim, kernel_size, n_groups, cond_predict_scale),
                        nn.Conv1d(c_out, c_out, 3, stride=2, padding=1) if not last else nn.Identity(),
                    ]
                )
            )
        mid = down_dims[-1]
        self.mid = nn.ModuleList(
            [FiLMResBlock(mid, mid, cond_dim, kernel_size, n_groups, cond_predict_scale), FiLMResBlock(mid, mid, cond_dim, kernel_size, n_groups, cond_predict_scale)]
        )
        self.up = nn.ModuleList()
        rev = list(reversed(down_dims))
        for i, (c_out, c_in) in enumerate(zip(rev[1:], rev[:-1])):
            self.up.append(
                nn.ModuleList(
                    [
                        FiLMResBlock(2 * c_in, c_out, cond_dim, kernel_size, n_groups, cond_predict_scale),
                        FiLMResBlock(c_out, c_out, cond_dim, kernel_size, n_groups, cond_predict_scale),
                        nn.ConvTranspose1d(c_out, c_out, 4, stride=2, padding=1),
                    ]
                )
            )
        self.final = nn.Sequential(_conv_block(down_dims[0], down_dims[0], kernel_size, n_groups), nn.Conv1d(down_dims[0], input_dim, 1))

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = x.transpose(1, 2)  # [B, C, T]
        c = torch.cat([self.step_embed(t.expand(x.shape[0])), cond], dim=-1)
        skips = []
        for res1, res2, down in self.down:
            h = res2(res1(h, c), c)
            skips.append(h)
            h = down(h)
        for block in self.mid:
            h = block(h, c)
        for res1, res2, up in self.up:
            h = torch.cat([h, skips.pop()], dim=1)
            h = up(res2(res1(h, c), c))
        return self.final(h).transpose(1, 2)
