"""Sparse Mixture-of-Experts with per-modality routers, Laplace or softmax gating and noisy top-k.

Follows FuseMoE (Han et al., 2024) as used by MAMMOTH (Methodology, "Synergistic Multi-Modal Fusion"):
several routers share one pool of experts; each token is routed by the router of its modality.

Known traps of public copies that this module avoids, each covered by a test:
* the balance loss is returned (and added to the total loss by the LightningModule), never dropped;
* the noise scale is only used in training, so eval mode never divides by a zero noise std;
* routers start from random (not zero) weights, so experts are not tied at initialisation;
* softmax and Laplace routers start with the same gate entropy (``router_init="matched"``), so the
  softmax-gating ablation compares gatings, not a near-hard top-1 router with a soft one;
* only the chosen experts compute for a token, and only for the chosen (token, expert) pairs: sorted
  segments for many pairs, one gathered segment per expert for few pairs and under a trace; never
  compute-all-then-mask, and no padding of every expert to the largest group.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.distributions.normal import Normal


@dataclass
class RoutingStats:
    """What one MoE call did: used for the auxiliary loss and for logging expert load per router."""

    aux_loss: torch.Tensor  # CV^2(importance) + CV^2(load), unscaled by lambda_aux
    counts: torch.Tensor  # [num_routers, num_experts] tokens dispatched (no gradient)


def cv_squared(values: torch.Tensor, eps: float = 1e-10) -> torch.Tensor:
    """Squared coefficient of variation ``var / mean^2`` (0 for a single expert)."""
    if values.numel() <= 1:
        return values.new_zeros(())
    values = values.float()
    return values.var(unbiased=False) / (values.mean() ** 2 + eps)


def matched_softmax_std(laplace_std: float, dim: int) -> float:
    """Std of softmax router projections whose logits spread across experts as Laplace logits do.

    Routed tokens come out of a LayerNorm, so ``||x||^2 = D``. With centres ``c ~ N(0, s^2 I)`` the Laplace logit
    ``-||x - c||`` varies across experts with std ``s * sqrt((1 + s^2 / 2) / (1 + s^2))`` (first order in the
    variation of ``||x - c||^2``, whose mean is ``D (1 + s^2)``), independent of ``D``; the softmax logit
    ``x . w`` with ``w ~ N(0, t^2 I)`` has std ``t * sqrt(D)``. Equal spreads give equal top-k gate entropy
    (tested at the paper's sizes: 1.31 nats both, top-1 gate 0.39; sharing ``s = 1`` gave softmax a spread
    of 16 and a top-1 gate of 0.92).
    """
    s = float(laplace_std)
    return s * math.sqrt((1.0 + s * s / 2.0) / (1.0 + s * s)) / math.sqrt(dim)


class Router(nn.Module):
    """A bank of routers (one per modality, or a single joint one) producing gating logits.

    ``init``: ``"matched"`` (default) draws softmax projections with :func:`matched_softmax_std` of ``init_std``
    so both gatings start equally soft; ``"shared"`` uses ``init_std`` for both (softmax then starts almost
    hard top-1: the confounded setting, kept to reproduce older runs).
    """

    def __init__(self, dim: int, num_experts: int, num_routers: int, gating: str, init_std: float,
                 init: str = "matched") -> None:
        super().__init__()
        if gating not in ("laplace", "softmax"):
            raise ValueError(f"model.fusion.gating must be 'laplace' or 'softmax', got {gating!r}")
        if init not in ("matched", "shared"):
            raise ValueError(f"model.fusion.router_init must be 'matched' or 'shared', got {init!r}")
        self.gating = gating
        if gating == "softmax" and init == "matched":
            init_std = matched_softmax_std(init_std, dim)
        # Laplace: weights are expert centres in token space; softmax: weights are linear logit projections.
        self.weight = nn.Parameter(torch.randn(num_routers, num_experts, dim) * init_std)
        # Shazeer's learned noise scale; zero init means softplus(0) = 0.69 at start, which does not tie experts.
        self.noise_weight = nn.Parameter(torch.zeros(num_routers, num_experts, dim))

    def logits(self, x: torch.Tensor, router_ids: torch.Tensor) -> torch.Tensor:
        """``x [T, D]``, ``router_ids [T]`` -> clean logits ``[T, E]``."""
        w = self.weight[router_ids]  # [T, E, D]
        if self.gating == "laplace":
            # -||x - c_e||_2, computed via the expansion for memory; clamp guards sqrt at zero.
            sq = (x * x).sum(-1, keepdim=True) - 2 * torch.einsum("td,ted->te", x, w) + (w * w).sum(-1)
            return -sq.clamp_min(1e-12).sqrt()
        return torch.einsum("td,ted->te", x, w)

    def noise_std(self, x: torch.Tensor, router_ids: torch.Tensor, eps: float) -> torch.Tensor:
        return nn.functional.softplus(torch.einsum("td,ted->te", x, self.noise_weight[router_ids])) + eps


class SparseMoE(nn.Module):
    """Top-k sparse MoE feed-forward layer over a shared pool of GELU MLP experts.

    Args:
        dim: token size.
        num_experts: size of the shared expert pool (16 in the paper).
        top_k: experts per token (4 in the paper).
        hidden: expert hidden width.
        num_routers: routers sharing the pool (one per modality; 1 for the joint-router ablation).
        gating: ``"laplace"`` (paper) or ``"softmax"``.
        noisy_gating: add Shazeer's learned Gaussian noise to the logits in training.
        noise_eps: floor of the noise std.
        router_init_std: std of the random router initialisation (the Laplace centres').
        router_init: ``"matched"``: softmax projections scaled to start with the Laplace gate entropy;
            ``"shared"``: ``router_init_std`` for both gatings (see :class:`Router`).
        segment_min_pairs: (token, expert) pairs from which the split segments (one host sync for the sizes)
            replace the gathered ones (one ``nonzero`` per expert, traceable); both compute exactly the chosen
            pairs' rows.
    """

    def __init__(
        self,
        dim: int,
        num_experts: int = 16,
        top_k: int = 4,
        hidden: int = 1024,
        num_routers: int = 1,
        gating: str = "laplace",
        noisy_gating: bool = True,
        noise_eps: float = 1e-2,
        router_init_std: float = 1.0,
        segment_min_pairs: int = 1024,
        router_init: str = "matched",
    ) -> None:
        super().__init__()
        self.segment_min_pairs = segment_min_pairs
        if not 1 <= top_k <= num_experts:
            raise ValueError(f"model.fusion.top_k={top_k} must be in [1, num_experts={num_experts}]")
        self.num_experts, self.top_k, self.noisy_gating, self.noise_eps = num_experts, top_k, noisy_gating, noise_eps
        self.num_routers = num_routers
        self.router = Router(dim, num_experts, num_routers, gating, router_init_std, router_init)
        self.w1 = nn.Parameter(torch.empty(num_experts, dim, hidden))
        self.b1 = nn.Parameter(torch.zeros(num_experts, hidden))
        self.w2 = nn.Parameter(torch.empty(num_experts, hidden, dim))
        self.b2 = nn.Parameter(torch.zeros(num_experts, dim))
        nn.init.normal_(self.w1, std=dim**-0.5)
        nn.init.normal_(self.w2, std=hidden**-0.5)

    # ----------------------------------------------------------------------------------------- routing
    def route(self, x: torch.Tensor, router_ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Return ``(topk_idx [T,k], topk_gates [T,k], importance [E], load [E])``."""
        clean = self.router.logits(x, router_ids)
        noisy_training = self.training and self.noisy_gating
        if noisy_training:
            std = self.router.noise_std(x, router_ids, self.noise_eps)
            logits = clean + torch.randn_like(clean) * std
        else:
            logits = clean
        k = self.top_k
        take = min(k + 1, self.num_experts)
        top_vals, top_idx = logits.topk(take, dim=-1)
        topk_idx, topk_vals = top_idx[:, :k], top_vals[:, :k]
        gates = torch.softmax(topk_vals, dim=-1)
        importance = torch.zeros(x.shape[0], self.num_experts, device=x.device, dtype=gates.dtype)
        importance = importance.scatter(1, topk_idx, gates).sum(0)
        if noisy_training and k < self.num_experts:
            load = self._smooth_load(clean, logits, std, top_vals)
        else:
            load = torch.zeros(self.num_experts, device=x.device).index_add_(
                0, topk_idx.reshape(-1), torch.ones(topk_idx.numel(), device=x.device)
            )
        return topk_idx, gates, importance, load

    def _smooth_load(self, clean: torch.Tensor, noisy: torch.Tensor, std: torch.Tensor, top_vals: torch.Tensor) -> torch.Tensor:
        """Shazeer et al. (2017) differentiable load: P(expert stays in the top-k under fresh noise)."""
        k = self.top_k
        threshold_if_in = top_vals[:, k : k + 1]  # the (k+1)-th value: what an in-expert must beat
        threshold_if_out = top_vals[:, k - 1 : k]  # the k-th value: what an out-expert must beat
        normal = Normal(torch.zeros((), device=clean.device), torch.ones((), device=clean.device))
        is_in = noisy > threshold_if_in
        prob_if_in = normal.cdf((clean - threshold_if_in) / std)
        prob_if_out = normal.cdf((clean - threshold_if_out) / std)
        return torch.where(is_in, prob_if_in, prob_if_out).sum(0)

    # ----------------------------------------------------------------------------------------- experts
    def _experts_sparse(self, x: torch.Tensor, topk_idx: torch.Tensor, gates: torch.Tensor) -> torch.Tensor:
        """Only the chosen (token, expert) pairs compute: split segments for many pairs, gathered segments for
        few pairs (one robot step) and under a trace (split sizes would be baked into the graph)."""
        if torch.jit.is_tracing() or topk_idx.numel() < self.segment_min_pairs:
            return self._experts_gathered(x, topk_idx, gates)
        return self._experts_segments(x, topk_idx, gates)

    def _experts_gathered(self, x: torch.Tensor, topk_idx: torch.Tensor, gates: torch.Tensor,
                          weights: tuple[torch.Tensor, ...] | None = None) -> torch.Tensor:
        """Per expert, gather the tokens that chose it (``nonzero``: a run-time size, so a trace stays exact for
        any routing) and run its two matmuls on exactly those rows: cost follows the chosen pairs, an expert
        nobody chose costs a few empty kernel calls and no weight reads.

        ``weights``: ``(w1, b1, w2, b2)`` to use instead of the parameters (the runtime's bf16 copies); the
        matmuls then run in their dtype and the per-token sum of the gated expert outputs stays in ``x``'s.
        """
        w1, b1, w2, b2 = weights if weights is not None else (self.w1, self.b1, self.w2, self.b2)
        k = topk_idx.shape[1]
        flat_expert = topk_idx.reshape(-1)
        token = torch.div(torch.arange(flat_expert.numel(), device=x.device), k, rounding_mode="floor")
        flat_gate = gates.reshape(-1)
        xw = x.to(w1.dtype)
        out = x.new_zeros(x.shape)
        for e in range(self.num_experts):
            pair = (flat_expert == e).nonzero().squeeze(1)
            tok = token.index_select(0, pair)
            h = nn.functional.gelu(torch.addmm(b1[e], xw.index_select(0, tok), w1[e]))
            y = torch.addmm(b2[e], h, w2[e]).to(x.dtype) * flat_gate.index_select(0, pair).unsqueeze(1).to(x.dtype)
            out = out.index_add(0, tok, y)
        return out

    def _experts_segments(self, x: torch.Tensor, topk_idx: torch.Tensor, gates: torch.Tensor) -> torch.Tensor:
        """Sort (token, expert) pairs by expert once, then one matmul pair per expert on its contiguous segment:
        exactly ``top_k / num_experts`` of the dense work, no padding (measured in benchmarks/bench_policy.py)."""
        k = topk_idx.shape[1]
        flat_expert = topk_idx.reshape(-1)
        order = torch.argsort(flat_expert, stable=True)
        token_sorted = torch.div(order, k, rounding_mode="floor")
        counts = torch.bincount(flat_expert, minlength=self.num_experts).tolist()
        outs = []
        for e, seg in enumerate(torch.split(x[token_sorted], counts)):
            if counts[e]:
                h = nn.functional.gelu(torch.addmm(self.b1[e], seg, self.w1[e]))
                outs.append(torch.addmm(self.b2[e], h, self.w2[e]))
        contrib = torch.cat(outs) * gates.reshape(-1)[order].unsqueeze(1).to(outs[0].dtype)
        return x.new_zeros(x.shape).index_add_(0, token_sorted, contrib.to(x.dtype))

    def _experts_padded(self, x: torch.Tensor, topk_idx: torch.Tensor, gates: torch.Tensor,
                        weights: tuple[torch.Tensor, ...] | None = None) -> torch.Tensor:
        """Sort tokens by expert, pad each expert's group to the largest one and run one batched matmul.

        Not on the dispatch path any more (it computes ``num_experts x`` the largest group's rows, 151 for 72
        pairs at 16 experts): kept as the comparison for tests and ``benchmarks/bench_policy.py``.

        ``weights``: ``(w1, b1, w2, b2)`` to use instead of the parameters (the runtime's bf16 copies); the
        matmuls then run in their dtype and the per-token sum of the gated expert outputs stays in ``x``'s.
        """
        w1, b1, w2, b2 = weights if weights is not None else (self.w1, self.b1, self.w2, self.b2)
        t, k = topk_idx.shape
        flat_expert = topk_idx.reshape(-1)
        order = torch.argsort(flat_expert, stable=True)
        expert_sorted = flat_expert[order]
        token_sorted = torch.div(order, k, rounding_mode="floor")
        counts = torch.bincount(expert_sorted, minlength=self.num_experts)
        starts = torch.cumsum(counts, 0) - counts
        pos = torch.arange(t * k, device=x.device) - starts[expert_sorted]
        # The padded capacity is the largest group. It is taken as the length of a tensor (not int(...)), so a
        # TorchScript trace of this method sizes the buffer at run time instead of baking the example's value.
        slots = (torch.arange(t, device=x.device) < counts.max()).nonzero().squeeze(1)
        buf = x.new_zeros(self.num_experts, slots.shape[0], x.shape[1], dtype=w1.dtype)
        buf[expert_sorted, pos] = x[token_sorted].to(w1.dtype)
        h = nn.functional.gelu(torch.baddbmm(b1.unsqueeze(1), buf, w1))
        y = torch.baddbmm(b2.unsqueeze(1), h, w2)
        contrib = y[expert_sorted, pos].to(x.dtype) * gates.reshape(-1)[order].unsqueeze(1).to(x.dtype)
        return x.new_zeros(x.shape).index_add_(0, token_sorted, contrib)

    def experts_dense_reference(self, x: torch.Tensor, topk_idx: torch.Tensor, gates: torch.Tensor) -> torch.Tensor:
        """Every expert on every token, combined with the sparse gates: a slow reference for tests only."""
        h = nn.functional.gelu(torch.einsum("td,edh->teh", x, self.w1) + self.b1)
        y = torch.einsum("teh,ehd->ted", h, self.w2) + self.b2
        dense_gates = torch.zeros(x.shape[0], self.num_experts, device=x.device, dtype=y.dtype)
        dense_gates.scatter_(1, topk_idx, gates.to(y.dtype))
        return (y * dense_gates.unsqueeze(-1)).sum(1)

    def forward(self, x: torch.Tensor, router_ids: torch.Tensor) -> tuple[torch.Tensor, RoutingStats]:
        """``x [T, D]`` (only tokens that take part), ``router_ids [T]`` -> ``(y [T, D], stats)``."""
        if self.num_routers == 1:
            router_ids = torch.zeros_like(router_ids)
        if x.shape[0] == 0:
            zero = x.new_zeros(())
            return x, RoutingStats(zero, torch.zeros(self.num_routers, self.num_experts, device=x.device))
        topk_idx, gates, importance, load = self.route(x, router_ids)
        y = self._experts_sparse(x, topk_idx, gates)
        with torch.no_grad():
            counts = torch.zeros(self.num_routers, self.num_experts, device=x.device)
            flat = router_ids.unsqueeze(1).expand_as(topk_idx) * self.num_experts + topk_idx
            counts.view(-1).index_add_(0, flat.reshape(-1), torch.ones(flat.numel(), device=x.device))
        return y, RoutingStats(cv_squared(importance) + cv_squared(load), counts)
