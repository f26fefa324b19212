"""The inference-only fast paths equal the plain computation they replace (issue 7: every optimisation guarded).

* DenseSampler (dense-map U-Net, split FiLM, channel-major loop) == head.sample, DDPM and flow matching.
* PointPillars' folded pillar net (eval) == the decorated pillar net with the same BatchNorm statistics.
* SparseMoE's capacity is traced as a run-time size: a trace reused on differently routed tokens is exact.
"""

from __future__ import annotations

import warnings

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from framework.helpers import compose_config, small_model_overrides
from mammoth.models.builder import build_policy
from mammoth.models.encoders.pointpillars import PointPillarsEncoder
from mammoth.models.heads.dense_sampler import DenseSampler, dense_linear_map
from mammoth.models.heads.generative import DDPMHead, FlowMatchingHead


def _trace(module: nn.Module, example: tuple) -> torch.jit.ScriptModule:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return torch.jit.trace(module.eval(), example, check_trace=False)


# ------------------------------------------------------------------------------------------ dense maps
@pytest.mark.parametrize(
    "layer, channels, length",
    [
        (nn.Conv1d(6, 5, 5, padding=2), 6, 8),
        (nn.Conv1d(6, 5, 5, padding=2), 6, 2),  # most taps only see padding
        (nn.Conv1d(6, 6, 3, stride=2, padding=1), 6, 8),
        (nn.ConvTranspose1d(6, 6, 4, stride=2, padding=1), 6, 4),
        (nn.Conv1d(6, 3, 1), 6, 8),
    ],
)
def test_dense_linear_map_is_the_layer(layer, channels, length):
    x = torch.randn(7, channels, length)
    m, b, t_out = dense_linear_map(layer, channels, length)
    got = (x.reshape(7, -1) @ m + b).view(7, -1, t_out)
    assert torch.allclose(got, layer(x).detach(), atol=1e-5)
    # every entry is one weight or zero (built from the identity basis, not fitted)
    assert set(m.unique().tolist()) <= set(layer.weight.detach().flatten().tolist()) | {0.0}


def _heads(horizon: int, down_dims: list[int]):
    torch.manual_seed(0)
    kw = dict(action_dim=3, horizon=horizon, cond_dim=12, down_dims=tuple(down_dims), n_groups=4, step_embed_dim=16)
    return DDPMHead(**kw).eval(), FlowMatchingHead(**kw).eval()


@settings(max_examples=12, deadline=None)
@given(
    batch=st.integers(1, 3),
    samples=st.integers(1, 5),
    horizon=st.sampled_from([4, 8, 16]),
    down_dims=st.sampled_from([[8, 16, 32], [8, 16]]),
    seed=st.integers(0, 2**16),
)
def test_dense_sampler_equals_head_sample(batch, samples, horizon, down_dims, seed):
    g = torch.Generator().manual_seed(seed)
    for head in _heads(horizon, down_dims):
        fast = DenseSampler(head, horizon)
        cond = torch.randn(batch, 12, generator=g) * 2
        noise = torch.randn(head.noise_shape_steps, batch * samples, horizon, 3, generator=g)
        with torch.no_grad():
            ref = head.sample(cond, samples, noise=noise)
            got = fast(cond, noise)
        assert got.shape == ref.shape == (batch, samples, horizon, 3)
        # 1e-4, not 1e-5: the first DDPM step divides by sqrt(alpha_bar_9) = 0.005 under the cosine schedule,
        # so float32 rounding differences of either computation (~1e-7) show up ~200x larger
        assert (got - ref).abs().max() <= 1e-4, type(head).__name__


def test_dense_sampler_on_the_paper_head_traces_and_matches():
    cfg = compose_config([])
    head = build_policy(cfg.model).head.eval()
    fast = DenseSampler(head, cfg.model.horizon)
    g = torch.Generator().manual_seed(0)  # not the global RNG: what ran before in this worker must not matter
    cond = torch.randn(1, head.net.down[0][0].film[1].in_features - 256, generator=g)
    noise = torch.randn(11, 8, 8, 3, generator=g)
    with torch.no_grad():
        ref = head.sample(cond, 8, noise=noise)
        traced = _trace(fast, (cond, noise))
        # 1e-4 as above (the first step's 1 / sqrt(alpha_bar) amplifies fp32 rounding ~200x): 1e-5 failed
        # at 1.03e-5 on one unseeded draw
        assert (traced(cond, noise) - ref).abs().max() <= 1e-4
        cond2, noise2 = torch.randn(1, cond.shape[1], generator=g), torch.randn(11, 8, 8, 3, generator=g)  # not the example
        assert (traced(cond2, noise2) - head.sample(cond2, 8, noise=noise2)).abs().max() <= 1e-4


def test_dense_sampler_rejects_horizons_the_unet_cannot_keep():
    ddpm, _ = _heads(8, [8, 16, 32])
    with pytest.raises(ValueError, match="divisible"):
        DenseSampler(ddpm, 6)


# ------------------------------------------------------------------------------------------ PointPillars
def _scan(seed: int, n: int = 3000, frames: int = 3):
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(n, 4, generator=g) * torch.tensor([30.0, 40.0, 5.0, 1.0]) - torch.tensor([2.0, 20.0, 2.5, 0.0])
    pts = torch.cat([pts, pts[:200] + 0.01])  # crowded pillars
    pts[5, 0] = float("nan")  # cropped like any out-of-range point
    return pts, torch.randint(0, frames, (pts.shape[0],), generator=g)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_folded_pillar_net_equals_decorated(seed):
    torch.manual_seed(seed)
    enc = PointPillarsEncoder(embed_dim=16, pillar_channels=8, backbone_channels=(8, 16)).eval()
    with torch.no_grad():  # non-trivial statistics, including negative BN scales (the max must become a min)
        enc.pfn_norm.running_mean.normal_()
        enc.pfn_norm.running_var.uniform_(0.2, 3.0)
        enc.pfn_norm.weight.normal_()
        enc.pfn_norm.bias.normal_()
    pts, frame = _scan(seed)
    with torch.no_grad():
        folded = enc.bev(pts, frame, 3)
        enc.training = True  # the decorated net, BatchNorm still with running statistics
        enc.pfn_norm.eval()
        decorated = enc.bev(pts, frame, 3)
    assert decorated.abs().max() > 0
    assert (folded - decorated).abs().max() <= 1e-4 * float(decorated.abs().max())


def test_pillars_empty_scan_and_empty_frames():
    enc = PointPillarsEncoder(embed_dim=16, pillar_channels=8, backbone_channels=(8, 16)).eval()
    with torch.no_grad():
        empty = enc.bev(torch.zeros(0, 4), torch.zeros(0, dtype=torch.long), 2)
        assert empty.shape == (2, 8, enc.ny, enc.nx) and not empty.any()
        pts = torch.tensor([[5.0, 0.0, 0.0, 0.5]])
        canvas = enc.bev(pts, torch.tensor([1]), 2)
        assert not canvas[0].any() and canvas[1].count_nonzero() <= 8


def test_spatial_pool_keeps_where_a_feature_lies_and_global_pool_cannot():
    """The same backbone activation at two places of the BEV map (an obstacle left or right of the robot):
    the global max/mean token is the same by construction, the spatial token is not."""
    torch.manual_seed(0)
    spatial = PointPillarsEncoder(embed_dim=16, pillar_channels=8, backbone_channels=(8, 16), pool="spatial").eval()
    flat = PointPillarsEncoder(embed_dim=16, pillar_channels=8, backbone_channels=(8, 16), pool="global").eval()
    fy, fx = spatial.backbone(torch.zeros(1, 8, spatial.ny, spatial.nx)).shape[2:]
    assert spatial.proj.in_features == spatial.reduce.out_channels * fy * fx
    left, right = torch.zeros(1, 16, fy, fx), torch.zeros(1, 16, fy, fx)
    left[0, :, fy // 2 + 2, 1] = right[0, :, fy // 2 - 2, 1] = torch.rand(16)
    with torch.no_grad():
        assert torch.equal(flat.pool(left), flat.pool(right))
        a, b = spatial.pool(left), spatial.pool(right)
    assert (a - b).norm() > 0.1 * a.norm()


def test_pointpillars_rejects_unknown_pool():
    with pytest.raises(ValueError, match="encoder.lidar.pool"):
        PointPillarsEncoder(pool="attention")


# ------------------------------------------------------------------------------------------ MoE trace
def test_traced_fusion_sizes_moe_capacity_at_run_time():
    from mammoth.navigation.export import StaticFusion

    torch.manual_seed(0)
    policy = build_policy(compose_config(small_model_overrides()).model).eval()
    n, k, d = len(policy.modalities), policy.context, policy.embed_dim
    example = (torch.randn(2, n, k, d), torch.ones(2, n, k, dtype=torch.bool), torch.randn(2, d), torch.ones(2, dtype=torch.bool))
    with torch.no_grad():
        traced = torch.jit.freeze(_trace(StaticFusion(policy), example))
        capacities = set()
        for seed in range(6):
            g = torch.Generator().manual_seed(seed)
            tok = torch.randn(1, n, k, d, generator=g) * (1 + seed)
            keep = torch.rand(1, n, k, generator=g) > 0.3
            goal = torch.randn(1, d, generator=g)
            tokens, valid = policy.assemble([tok[:, i] for i in range(n)], goal, keep, torch.tensor([True]))
            ref = policy.fusion(tokens, valid, policy.router_ids)
            moe = policy.fusion.layers[0].ffn
            idx, _, _, _ = moe.route(policy.fusion.layers[0].norm2(tokens[valid]), policy.router_ids.expand_as(valid)[valid])
            capacities.add(int(torch.bincount(idx.flatten()).max()))
            assert (traced(tok, keep, goal, torch.tensor([True])) - ref.context).abs().max() <= 1e-5
    assert len(capacities) > 1  # the inputs really were routed differently from each other
