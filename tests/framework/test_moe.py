"""Sparse MoE maths: sparse dispatch equals the dense reference, gating, noise and the balance loss."""

import warnings

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mammoth.models.fusion.moe import SparseMoE, cv_squared


def make(e=16, k=4, routers=5, gating="laplace", dim=32):
    torch.manual_seed(0)
    return SparseMoE(dim, num_experts=e, top_k=k, hidden=48, num_routers=routers, gating=gating)


@settings(max_examples=25, deadline=None)
@given(
    tokens=st.integers(1, 40),
    experts=st.integers(1, 12),
    k_frac=st.floats(0.0, 1.0),
    gating=st.sampled_from(["laplace", "softmax"]),
    routers=st.integers(1, 5),
)
def test_sparse_equals_dense_reference(tokens, experts, k_frac, gating, routers):
    k = max(1, round(k_frac * experts))
    moe = make(experts, k, routers, gating).eval()
    x = torch.randn(tokens, 32)
    rid = torch.randint(0, routers, (tokens,))
    idx, gates, _, _ = moe.route(x, rid)
    dense = moe.experts_dense_reference(x, idx, gates)
    # both dispatch forms (gathered per expert for few pairs, split segments for many) and the padded comparison
    assert (moe._experts_gathered(x, idx, gates) - dense).abs().max() < 1e-5
    assert (moe._experts_padded(x, idx, gates) - dense).abs().max() < 1e-5
    assert (moe._experts_segments(x, idx, gates) - dense).abs().max() < 1e-5
    sparse = moe._experts_sparse(x, idx, gates)
    y, _ = moe(x, rid)
    assert torch.allclose(y, sparse)


def test_dispatch_switches_to_segments_at_the_configured_size():
    moe = make().eval()
    calls = []
    moe._experts_segments = lambda *a: calls.append("segments") or SparseMoE._experts_segments(moe, *a)
    moe._experts_gathered = lambda *a: calls.append("gathered") or SparseMoE._experts_gathered(moe, *a)
    for tokens in (moe.segment_min_pairs // moe.top_k - 1, moe.segment_min_pairs // moe.top_k):
        x = torch.randn(tokens, 32)
        moe(x, torch.zeros(tokens, dtype=torch.long))
    assert calls == ["gathered", "segments"]


def test_gates_are_softmax_over_kept_k_and_laplace_logits_are_negative_distances():
    moe = make().eval()
    x = torch.randn(10, 32)
    rid = torch.zeros(10, dtype=torch.long)
    logits = moe.router.logits(x, rid)
    expected = -torch.cdist(x, moe.router.weight[0])
    assert torch.allclose(logits, expected, atol=1e-4)
    idx, gates, _, _ = moe.route(x, rid)
    assert torch.allclose(gates.sum(-1), torch.ones(10))
    assert torch.equal(idx, expected.topk(4, dim=-1).indices)


def test_balance_loss_sends_gradient_to_router_and_noise_weights():
    moe = make().train()
    x = torch.randn(64, 32)
    _, stats = moe(x, torch.randint(0, 5, (64,)))
    stats.aux_loss.backward()
    assert moe.router.weight.grad is not None and moe.router.weight.grad.abs().sum() > 0
    assert moe.router.noise_weight.grad is not None and moe.router.noise_weight.grad.abs().sum() > 0


def test_eval_mode_is_deterministic_and_finite():
    moe = make().eval()
    x = torch.randn(20, 32)
    rid = torch.randint(0, 5, (20,))
    y1, s1 = moe(x, rid)
    y2, s2 = moe(x, rid)
    assert torch.equal(y1, y2) and torch.isfinite(y1).all() and torch.isfinite(s1.aux_loss)


def test_routers_start_untied():
    """Zero-initialised routers send every token to the same experts; ours must not."""
    moe = make().eval()
    idx, _, _, _ = moe.route(torch.randn(200, 32), torch.zeros(200, dtype=torch.long))
    assert idx[:, 0].unique().numel() > 4


def test_counts_are_per_router_and_sum_to_tokens_times_k():
    moe = make().eval()
    rid = torch.tensor([0] * 7 + [3] * 5)
    _, stats = moe(torch.randn(12, 32), rid)
    assert stats.counts.shape == (5, 16)
    assert stats.counts[0].sum() == 7 * 4 and stats.counts[3].sum() == 5 * 4 and stats.counts[1].sum() == 0


def test_cv_squared():
    assert cv_squared(torch.ones(8)) == 0
    assert cv_squared(torch.tensor([2.0])) == 0
    assert torch.isclose(cv_squared(torch.tensor([0.0, 2.0])), torch.tensor(1.0))


def test_top_k_above_experts_is_rejected():
    with pytest.raises(ValueError, match="top_k"):
        SparseMoE(8, num_experts=4, top_k=5)


def test_segment_gathered_and_padded_forms_have_the_same_gradients():
    """Training at the paper's batch takes the segment path, small batches the gathered one: their backward
    must match the padded form's."""
    moe = make().train()
    x = torch.randn(300, 32)
    idx, gates, _, _ = moe.route(x, torch.randint(0, 5, (300,)))
    grads = []
    for form in (moe._experts_segments, moe._experts_gathered, moe._experts_padded):
        moe.zero_grad(set_to_none=True)
        xg, gg = x.clone().requires_grad_(True), gates.detach().clone().requires_grad_(True)
        form(xg, idx, gg).pow(2).sum().backward()
        grads.append([xg.grad, gg.grad, moe.w1.grad, moe.b1.grad, moe.w2.grad, moe.b2.grad])
    for ref in grads[1:]:
        for a, b in zip(grads[0], ref):
            assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)


def _gate_stats(moe: SparseMoE, tokens: int = 2000) -> tuple[float, float]:
    """(mean entropy of the top-k gates, mean top-1 gate) at initialisation on LayerNorm'd tokens (what
    the fusion layers route)."""
    torch.manual_seed(1)
    x = torch.nn.functional.layer_norm(torch.randn(tokens, moe.w1.shape[1]) * 2 + 0.5, (moe.w1.shape[1],))
    with torch.no_grad():
        _, gates, _, _ = moe.eval().route(x, torch.randint(0, moe.num_routers, (tokens,)))
    entropy = -(gates * gates.clamp_min(1e-12).log()).sum(-1).mean()
    return float(entropy), float(gates.max(-1).values.mean())


def _paper_moe(overrides: list[str]) -> SparseMoE:
    from mammoth.models.builder import MOE_KEYS

    from .helpers import compose_config

    cfg = compose_config(overrides).model
    f = cfg.fusion
    torch.manual_seed(0)
    return SparseMoE(cfg.embed_dim, hidden=64, num_routers=5, **{k: f[k] for k in MOE_KEYS})


def test_softmax_and_laplace_gating_start_with_the_same_gate_entropy():
    """Table IV's softmax row must differ from MAMMOTH in the gating, not in how hard the router starts
    (a shared init gave softmax a top-1 gate of 0.92 against Laplace's 0.38)."""
    lap = _gate_stats(_paper_moe([]))
    soft = _gate_stats(_paper_moe(["experiment=ablation/softmax_gating"]))
    assert abs(soft[0] - lap[0]) < 0.05 * lap[0], (soft, lap)
    assert abs(soft[1] - lap[1]) < 0.03, (soft, lap)
    assert 0.3 < lap[1] < 0.5  # soft at the start: far from one-hot (top-k = 4 -> 0.25 is uniform)
    shared = _gate_stats(_paper_moe(["experiment=ablation/softmax_gating", "model.fusion.router_init=shared"]))
    assert shared[1] > 0.85  # the confounded old setting, still available by name


class _Experts(torch.nn.Module):
    """What the export traces: the expert computation alone, routing given."""

    def __init__(self, moe: SparseMoE) -> None:
        super().__init__()
        self.moe = moe

    def forward(self, x, idx, gates):
        return self.moe._experts_sparse(x, idx, gates)


def _flops(fn) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter, torch.no_grad():
        fn()
    return counter.get_total_flops()


@pytest.mark.parametrize("experts", [8, 16, 32])
def test_inference_cost_follows_the_chosen_pairs_eager_and_traced(experts):
    """One robot step (18 tokens, top-4 = 72 pairs) costs the 72 pairs' matmuls whatever the expert count, also
    in the traced export; the padded batch computed experts x largest group rows (151 at 16, 229 at 32)."""
    dim, hidden, tokens = 64, 128, 18
    torch.manual_seed(experts)
    moe = SparseMoE(dim, experts, 4, hidden, num_routers=5).eval()
    x = torch.nn.functional.layer_norm(torch.randn(tokens, dim), (dim,))
    idx, gates, _, _ = moe.route(x, torch.randint(0, 5, (tokens,)))
    assert idx.numel() < moe.segment_min_pairs
    pair_flops = 2 * idx.numel() * (dim * hidden + hidden * dim)
    assert _flops(lambda: moe._experts_sparse(x, idx, gates)) == pair_flops
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(_Experts(moe), (x, idx, gates))
    assert _flops(lambda: traced(x, idx, gates)) == pair_flops
    # the trace sizes each expert's group at run time: other tokens, other routing, still exact and pair-priced
    x2 = torch.nn.functional.layer_norm(torch.randn(30, dim), (dim,))
    idx2, gates2, _, _ = moe.route(x2, torch.randint(0, 5, (30,)))
    with torch.no_grad():
        assert (traced(x2, idx2, gates2) - moe.experts_dense_reference(x2, idx2, gates2)).abs().max() < 1e-5
    assert _flops(lambda: traced(x2, idx2, gates2)) == 2 * idx2.numel() * 2 * dim * hidden
