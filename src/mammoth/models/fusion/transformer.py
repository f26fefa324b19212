"""Fusion backbones: self-attention + sparse MoE (MAMMOTH), self-attention + dense MLP (Modified-NoMaD)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from mammoth.models.fusion.moe import SparseMoE


@dataclass
class FusionOutput:
    """Pooled context for the heads plus what the MoE layers did."""

    context: torch.Tensor  # [B, D]
    aux_loss: torch.Tensor  # mean over MoE layers of CV^2(importance) + CV^2(load); 0 without MoE
    expert_counts: torch.Tensor | None  # [layers, routers, experts] or None


def masked_mean(tokens: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean over valid tokens only; ``valid`` has at least one True per row (the readout token)."""
    w = valid.unsqueeze(-1).to(tokens.dtype)
    return (tokens * w).sum(1) / w.sum(1).clamp_min(1.0)


#: How the fused tokens become the heads' context: ``mean`` over the valid tokens (NoMaD's pooling, which
#: the paper keeps) or the state of the ``readout`` token (the last one, never masked), which attends over
#: the others and so can weigh sensors by what they say instead of by how many tokens they have.
POOLING_TYPES = ("mean", "readout")


def pool_tokens(tokens: torch.Tensor, valid: torch.Tensor, pooling: str) -> torch.Tensor:
    """``tokens [B, S, D]``, ``valid [B, S]`` -> context ``[B, D]`` by ``pooling`` (:data:`POOLING_TYPES`)."""
    if pooling == "readout":
        return tokens[:, -1]
    return masked_mean(tokens, valid)


class FusionLayer(nn.Module):
    """Pre-norm multi-head self-attention followed by a sparse-MoE or dense feed-forward block.

    Masked tokens never act as keys, are never routed, never enter the load statistics and are zeroed at
    the output, so a masked modality's input cannot change anything downstream.
    """

    def __init__(self, dim: int, heads: int, ffn: nn.Module, dropout: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.norm2 = nn.LayerNorm(dim)
        self.ffn = ffn
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, valid: torch.Tensor, router_ids: torch.Tensor):
        h = self.norm1(x)
        attn, _ = self.attn(h, h, h, key_padding_mask=~valid, need_weights=False)
        x = (x + self.drop(attn)) * valid.unsqueeze(-1)
        h = self.norm2(x)
        idx = valid.nonzero(as_tuple=True)
        stats = None
        if isinstance(self.ffn, SparseMoE):
            y_valid, stats = self.ffn(h[idx], router_ids.expand_as(valid)[idx])
        else:
            y_valid = self.ffn(h[idx])
        y = torch.zeros_like(x)
        y[idx] = y_valid.to(y.dtype)
        return x + self.drop(y), stats


class FusionTransformer(nn.Module):
    """A stack of :class:`FusionLayer` followed by masked mean pooling.

    Args:
        dim: token size (256).
        depth: fusion layers (4).
        heads: attention heads (4).
        ffn: ``"moe"`` for MAMMOTH or ``"dense"`` for the dense-transformer baseline (Modified-NoMaD).
        hidden: feed-forward / expert hidden width.
        num_routers: routers handed to each MoE layer (set by the policy from ``router``).
        pooling: ``"mean"`` (paper, NoMaD) or ``"readout"``: the context is the last token's state, so the
            token layout must end with the never-masked readout token (:class:`~mammoth.models.policy.MammothPolicy`
            with ``readout=True``).
        moe_kwargs: ``num_experts``, ``top_k``, ``gating``, ``noisy_gating``, ``noise_eps``, ``router_init_std``.
    """

    def __init__(
        self,
        dim: int,
        depth: int,
        heads: int,
        ffn: str,
        hidden: int,
        dropout: float,
        num_routers: int,
        pooling: str = "mean",
        **moe_kwargs,
    ) -> None:
        super().__init__()
        if pooling not in POOLING_TYPES:
            raise ValueError(f"model.fusion.pooling must be one of {list(POOLING_TYPES)}, got {pooling!r}")
        self.pooling = pooling
        layers = []
        for _ in range(depth):
            if ffn == "moe":
                block: nn.Module = SparseMoE(dim, hidden=hidden, num_routers=num_routers, **moe_kwargs)
            elif ffn == "dense":
                block = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))
            else:
                raise ValueError(f"model.fusion.ffn must be 'moe' or 'dense', got {ffn!r}")
            layers.append(FusionLayer(dim, heads, block, dropout))
        self.layers = nn.ModuleList(layers)
        self.norm = nn.LayerNorm(dim)
        self.uses_moe = ffn == "moe"

    def forward(self, tokens: torch.Tensor, valid: torch.Tensor, router_ids: torch.Tensor) -> FusionOutput:
        aux, counts = [], []
        x = tokens * valid.unsqueeze(-1)
        for layer in self.layers:
            x, stats = layer(x, valid, router_ids)
            if stats is not None:
                aux.append(stats.aux_loss)
                counts.append(stats.counts)
        context = pool_tokens(self.norm(x), valid, self.pooling)
        aux_loss = torch.stack(aux).mean() if aux else tokens.new_zeros(())
        return FusionOutput(context, aux_loss, torch.stack(counts) if counts else None)


class ConcatFusion(nn.Module):
    """The Concat-fusion baseline: masked tokens are zeroed, all tokens concatenated and mixed by an MLP."""

    def __init__(self, dim: int, num_tokens: int, hidden: int, dropout: float) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.LayerNorm(num_tokens * dim),
            nn.Linear(num_tokens * dim, hidden),
            nn.GELU(),
            nn.Dropout(dropout),
            nn.Linear(hidden, dim),
        )
        self.uses_moe = False

    def forward(self, tokens: torch.Tensor, valid: torch.Tensor, router_ids: torch.Tensor) -> FusionOutput:
        x = (tokens * valid.unsqueeze(-1)).flatten(1)
        return FusionOutput(self.mlp(x), tokens.new_zeros(()), None)
