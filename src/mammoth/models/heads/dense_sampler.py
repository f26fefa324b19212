"""Inference-only form of the trajectory heads' sampling loop, for the runtime (exact up to float rounding).

At the runtime's shapes (horizon 8, 8 samples) the U-Net is ~35 convolutions on ``[8, C, T <= 8]`` tensors,
repeated for every denoising step: oneDNN's per-call dispatch costs several times the arithmetic. Three
rewrites remove most of that work and keep the function:

1. Every convolution (stride 1 or 2, transposed or not) at a fixed input length is a linear map of the
   flattened ``[C * T]`` signal, so it becomes one ``addmm`` with a dense matrix built once by applying the
   layer to the identity basis (each entry is one weight or 0, so the matrix is exact). At T <= 8 the
   dense map does at most ~1.6x the multiply-adds of the convolution (fewer at T = 2, where most taps
   would only see padding) and needs no im2col copy.
2. The FiLM layers see ``mish(cat(step embedding, context))``; Mish is elementwise, so each FiLM linear
   splits exactly into a step part (precomputed for the few step values the sampler visits) plus a context
   part computed once per sampling run, on the context rows (not on the repeated sample rows).
3. The signal stays in the channel-major ``[N, C * T]`` layout for the whole loop (GroupNorm, FiLM and the
   DDPM/Euler update all work on views of it); only the noise going in and the sample coming out are
   transposed.

``DenseSampler(head, horizon)(context, noise)`` equals ``head.sample(context, S, noise=noise)`` up to float
rounding (tested: 1e-5 on the paper's head; 1e-4 over random small heads, where the first DDPM step's
division by sqrt(alpha_bar) = 0.005 magnifies rounding) and traces to TorchScript (not freezable with
torch 2.14, see :mod:`mammoth.navigation.export`). It snapshots the head's weights: rebuild it after
changing them.
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn import functional as F

from mammoth.models.heads.generative import IterativeHead
from mammoth.models.heads.unet1d import ConditionalUnet1D, FiLMResBlock


def dense_linear_map(layer: nn.Module, channels: int, length: int) -> tuple[torch.Tensor, torch.Tensor, int]:
    """``(matrix [C_in*T, C_out*T_out], bias [C_out*T_out], T_out)`` of a Conv1d/ConvTranspose1d applied to a
    channel-major flattened input of ``channels`` x ``length`` (exact: built from the identity basis)."""
    n = channels * length
    basis = torch.eye(n, dtype=layer.weight.dtype, device=layer.weight.device).view(n, channels, length)
    bias = layer.bias
    no_bias = copy.deepcopy(layer)
    no_bias.bias = None  # the map of the weights alone: each entry is then exactly one weight or 0
    with torch.no_grad():
        out = no_bias(basis)
    t_out = out.shape[-1]
    b = bias.detach().repeat_interleave(t_out) if bias is not None else out.new_zeros(out.shape[1] * t_out)
    return out.reshape(n, -1).contiguous(), b.contiguous(), t_out


class _Dense(nn.Module):
    """A convolution as ``x [N, C_in*T] -> x @ M + b`` on the flattened signal."""

    def __init__(self, layer: nn.Module, channels: int, length: int) -> None:
        super().__init__()
        m, b, self.t_out = dense_linear_map(layer, channels, length)
        self.c_out = m.shape[1] // self.t_out
        self.register_buffer("matrix", m)
        self.register_buffer("bias", b)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.addmm(self.bias, x, self.matrix)


class _GroupNormMish(nn.Module):
    """GroupNorm + Mish on the flattened ``[N, C*T]`` signal (a view as ``[N, C, T]``)."""

    def __init__(self, gn: nn.GroupNorm, channels: int, length: int) -> None:
        super().__init__()
        self.gn, self.channels, self.length = gn, channels, length

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # no shape reads in submodules: the tracer mixed up tensors' sizes across submodule calls
        h = x.view(-1, self.channels, self.length)
        return F.mish(F.group_norm(h, self.gn.num_groups, self.gn.weight, self.gn.bias, self.gn.eps)).flatten(1)


class _Block(nn.Module):
    """One ``FiLMResBlock`` at a fixed length; FiLM scale and bias are passed in per row, ``[N, C, 1]``."""

    def __init__(self, blk: FiLMResBlock, c_in: int, length: int) -> None:
        super().__init__()
        conv1, gn1, _ = blk.block1
        conv2, gn2, _ = blk.block2
        self.conv1 = _Dense(conv1, c_in, length)
        c = self.c_out = self.conv1.c_out
        self.length = length
        self.norm1 = _GroupNormMish(gn1, c, length)
        self.conv2 = _Dense(conv2, c, length)
        self.norm2 = _GroupNormMish(gn2, c, length)
        self.skip = _Dense(blk.skip, c_in, length) if isinstance(blk.skip, nn.Conv1d) else None

    def forward(self, x: torch.Tensor, scale: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        h = self.norm1(self.conv1(x))
        h = torch.addcmul(bias, h.view(-1, self.c_out, self.length), scale).flatten(1)
        h = self.norm2(self.conv2(h))
        return h + (x if self.skip is None else self.skip(x))


class DenseSampler(nn.Module):
    """The sampling loop of an :class:`~mammoth.models.heads.generative.IterativeHead` (DDPM, flow matching)
    over a dense-map U-Net.

    Args:
        head: the trained head (its weights are copied into dense maps and step tables).
        horizon: action sequence length the maps are built for (the policy's horizon).
    """

    def __init__(self, head: IterativeHead, horizon: int) -> None:
        super().__init__()
        if not isinstance(head, IterativeHead) or not isinstance(head.net, ConditionalUnet1D):
            raise TypeError(f"DenseSampler needs an IterativeHead over a ConditionalUnet1D, got {type(head).__name__}")
        net: ConditionalUnet1D = head.net
        self.head = head  # supplies sampling_times / update / finish; its U-Net weights are copied into the maps
        self.steps, self.horizon, self.action_dim = head.steps, horizon, head.action_dim
        res_blocks: list[FiLMResBlock] = []
        self.down, self.downsample, self.mid, self.up, self.upsample = (nn.ModuleList() for _ in range(5))
        c, t = head.action_dim, horizon
        skip_channels = []
        for r1, r2, down in net.down:
            for blk in (r1, r2):
                self.down.append(_Block(blk, c, t))
                c = self.down[-1].c_out
                res_blocks.append(blk)
            skip_channels.append(c)
            if isinstance(down, nn.Conv1d):
                self.downsample.append(_Dense(down, c, t))
                t = self.downsample[-1].t_out
            else:  # the last level keeps its length
                self.downsample.append(nn.Identity())
        for blk in net.mid:
            self.mid.append(_Block(blk, c, t))
            res_blocks.append(blk)
        for r1, r2, up in net.up:
            c = c + skip_channels.pop()
            for blk in (r1, r2):
                self.up.append(_Block(blk, c, t))
                c = self.up[-1].c_out
                res_blocks.append(blk)
            self.upsample.append(_Dense(up, c, t))
            t = self.upsample[-1].t_out
        if t != horizon:
            raise ValueError(f"the U-Net maps horizon {horizon} to length {t}: horizon must be divisible by "
                             f"2**{len(net.down) - 1}")
        self.final_norm = _GroupNormMish(net.final[0][1], c, t)
        self.final_conv1 = _Dense(net.final[0][0], c, t)
        self.final_conv2 = _Dense(net.final[1], c, t)
        self.channels = [b.c_out for b in (*self.down, *self.mid, *self.up)]
        self._build_film_tables(head, net, res_blocks)

    def _build_film_tables(self, head, net: ConditionalUnet1D, blocks: list[FiLMResBlock]) -> None:
        """Step part ``[steps, sum 2C]`` (bias included) and the context weights ``[G, sum 2C]`` of all FiLMs."""
        se_dim = net.step_embed[-1].out_features
        ws, bs = [], []
        for b in blocks:
            lin = b.film[1]
            if b.predict_scale:
                ws.append(lin.weight)
                bs.append(lin.bias)
            else:  # bias-only FiLM (NoMaD) as scale 1 (zero weights, unit bias) + bias: exact, same layout
                ws += [torch.zeros_like(lin.weight), lin.weight]
                bs += [torch.ones_like(lin.bias), lin.bias]
        w = torch.cat(ws, dim=0).detach()  # [sum 2C, se_dim + G]
        bias = torch.cat(bs).detach()
        times = torch.tensor(head.sampling_times(), device=w.device)  # long (DDPM) or float (flow), as in sample()
        with torch.no_grad():
            emb = F.mish(net.step_embed(times))  # [steps, se_dim]
            step_part = torch.addmm(bias, emb, w[:, :se_dim].t())
        self.register_buffer("film_step", step_part.contiguous())
        self.register_buffer("film_context_weight", w[:, se_dim:].t().contiguous())

    # ------------------------------------------------------------------------------------------ forward
    def _net(self, x: torch.Tensor, films: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        i = 0
        skips: list[torch.Tensor] = []
        h = x
        for level, down in enumerate(self.downsample):
            for blk in (self.down[2 * level], self.down[2 * level + 1]):
                h = blk(h, films[i][0], films[i][1])
                i += 1
            skips.append(h)
            h = down(h)
        for blk in self.mid:
            h = blk(h, films[i][0], films[i][1])
            i += 1
        for level, up in enumerate(self.upsample):
            h = torch.cat([h, skips.pop()], dim=1)
            for blk in (self.up[2 * level], self.up[2 * level + 1]):
                h = blk(h, films[i][0], films[i][1])
                i += 1
            h = up(h)
        return self.final_conv2(self.final_norm(self.final_conv1(h)))

    def _films(self, step_part: torch.Tensor, ctx_rows: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """FiLM ``(scale, bias)`` per block, each ``[N, C, 1]``, for one step."""
        film = (step_part + ctx_rows).unsqueeze(-1)  # [N, sum 2C, 1]
        out, start = [], 0
        for c in self.channels:
            out.append((film[:, start:start + c], film[:, start + c:start + 2 * c]))
            start += 2 * c
        return out

    def forward(self, context: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """``context [B, G]``, ``noise [noise_steps, B*S, T, C]`` -> samples ``[B, S, T, C]`` (normalised)."""
        b = context.shape[0]
        n = noise.shape[1]
        samples = n // b
        # context part of every FiLM, once per run, then repeated for the sample rows (b * S + s)
        ctx_rows = (F.mish(context) @ self.film_context_weight).repeat_interleave(samples, dim=0)
        z = noise.transpose(-1, -2).reshape(noise.shape[0], n, -1)  # channel-major [steps+1, N, C*T]
        x = z[0]
        for i in range(self.steps):
            # the head's own update rule; it is elementwise, so it runs on the channel-major layout as is
            x = self.head.update(self._net(x, self._films(self.film_step[i], ctx_rows)), i, x, z)
        x = self.head.finish(x)
        return x.view(b, samples, self.action_dim, self.horizon).transpose(-1, -2)
