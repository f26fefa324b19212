"""TorchScript export round trip; topological planner on synthetic distances and with the Navigator."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mammoth.navigation.export import TracedBackend, export_policy
from mammoth.navigation.navigator import Navigator
from mammoth.navigation.topomap import TopoMap, TopoPlanner

from .conftest import feed, small_policy

EXPORT_TOL = 1e-4  # frozen graphs may fold ops (different float rounding); metres


@pytest.fixture(scope="module")
def exported(policy, tmp_path_factory):
    return TracedBackend.load(export_policy(policy, tmp_path_factory.mktemp("export"), num_samples=8))


def test_export_round_trip_same_trajectories(policy, exported, nav_cfg):
    """Exported (loaded from disk) components give policy.predict's trajectories for the same noise."""
    nav = Navigator(exported, nav_cfg)
    rng = np.random.default_rng(4)
    nav.set_goal(rng.integers(0, 256, (80, 80, 3), dtype=np.uint8))
    for s in range(5):
        feed(nav, 0.25 * s, rng, skip=("thermal",) if s == 2 else ())
        noise = torch.randn(nav.noise_shape(), generator=torch.Generator().manual_seed(s))
        out = nav.step(0.25 * s, noise=noise)
        batch, keep, goal_keep = nav.context_batch()
        ref = policy.predict(batch, keep, goal_keep, num_samples=8, noise=noise)
        assert np.abs(out.trajectories - ref.trajectories[0].numpy()).max() <= EXPORT_TOL
        assert np.abs(out.costs - ref.costs[0].numpy()).max() <= EXPORT_TOL
        assert out.chosen_index == int(ref.chosen_index[0])
        assert abs(out.distance - float(ref.distance[0])) <= 1e-3


def test_export_handles_empty_scan_and_batched_fuse(policy, exported):
    far = torch.tensor([[100.0, 0.0, 0.0, 1.0]])
    eager = policy.encoders["lidar"](far, torch.zeros(1, dtype=torch.long), 1)[0]
    assert torch.allclose(exported.encode_frame("lidar", far), eager, atol=1e-5)
    n, k, d = len(policy.modalities), policy.context, policy.embed_dim
    g = torch.Generator().manual_seed(0)
    tokens, keep = torch.randn(3, n, k, d, generator=g), torch.rand(3, n, k, generator=g) > 0.4
    goal, gk = torch.randn(3, d, generator=g), torch.tensor([True, False, True])
    t, v = policy.assemble([tokens[:, i] * keep[:, i, :, None] for i in range(n)], goal * gk[:, None], keep, gk)
    ref = policy.fusion(t, v, policy.router_ids).context
    got = exported.fuse(tokens * keep[..., None], keep, goal * gk[:, None], gk)
    assert torch.allclose(got, ref, atol=1e-5)


def test_readout_pooled_export_fuses_like_the_eager_policy(tmp_path):
    """The traced fusion pools as the eager one does with model.fusion.pooling=readout too."""
    policy = small_policy(["model.fusion.pooling=readout"])[0]
    exported = TracedBackend.load(export_policy(policy, tmp_path, num_samples=8))
    n, k, d = len(policy.modalities), policy.context, policy.embed_dim
    g = torch.Generator().manual_seed(1)
    tokens, keep = torch.randn(2, n, k, d, generator=g), torch.rand(2, n, k, generator=g) > 0.4
    goal, gk = torch.randn(2, d, generator=g), torch.tensor([True, False])
    t, v = policy.assemble([tokens[:, i] * keep[:, i, :, None] for i in range(n)], goal * gk[:, None], keep, gk)
    ref = policy.fusion(t, v, policy.router_ids).context
    assert torch.allclose(exported.fuse(tokens * keep[..., None], keep, goal * gk[:, None], gk), ref, atol=1e-5)


def test_mixed_bf16_export_stays_close_to_fp32(policy, exported, nav_cfg, tmp_path):
    """The opt-in mixed-precision export (LiDAR backbone + MoE experts in bf16, heads fp32) is not exact;
    bound it: the same inputs and noise give trajectories within a few centimetres of the exact export."""
    mixed = TracedBackend.load(export_policy(policy, tmp_path, num_samples=8, mixed_bf16=True))
    assert mixed.manifest["mixed_bf16"] is True and exported.manifest["mixed_bf16"] is False
    navs = [Navigator(b, nav_cfg) for b in (exported, mixed)]
    rngs = [np.random.default_rng(6), np.random.default_rng(6)]
    worst = 0.0
    for s in range(4):
        noise = torch.randn(navs[0].noise_shape(), generator=torch.Generator().manual_seed(s))
        outs = []
        for nav, rng in zip(navs, rngs):
            feed(nav, 0.25 * s, rng)
            outs.append(nav.step(0.25 * s, noise=noise))
        worst = max(worst, float(np.abs(outs[0].trajectories - outs[1].trajectories).max()))
    pts = torch.from_numpy(np.random.default_rng(1).uniform(0, 20, (500, 4)).astype(np.float32))
    a, b = exported.encode_frame("lidar", pts), mixed.encode_frame("lidar", pts)
    rel = float((a - b).norm() / a.norm())
    assert 0 < rel < 0.05  # bf16 really ran, and stayed within bf16's few-per-mille rounding (amplified by depth)
    assert worst < 0.05


def test_mixed_bf16_needs_the_traced_backend(policy, nav_cfg):
    cfg = {**dict(nav_cfg), "inference": {**dict(nav_cfg.inference), "mixed_bf16": True, "backend": "eager"}}
    with pytest.raises(ValueError, match="traced"):
        Navigator(policy, cfg)


# ------------------------------------------------------------------------------------------ topological map
def _route_map(n: int = 12) -> TopoMap:
    imgs = np.stack([np.full((8, 8, 3), 10 * i, np.uint8) for i in range(n)])
    poses = np.stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)], 1)
    return TopoMap(imgs, poses)


def test_planner_follows_route_on_synthetic_distances():
    """A robot that moves towards its subgoal reaches the goal; the localisation never jumps backwards."""
    topo = _route_map(12)
    planner = TopoPlanner(topo, radius=4, close_threshold=3.0)
    position = 0.0  # along the route, in nodes
    rng = np.random.default_rng(0)
    closest, steps = [], 0
    while steps < 200:
        steps += 1
        plan = planner.step(lambda window, position=position: np.abs(np.asarray(window) - position) * 4.0 + rng.uniform(0, 0.3, len(window)))
        closest.append(plan.closest)
        assert plan.window[0] >= 0 and plan.window[-1] <= topo.goal_index
        assert plan.subgoal >= plan.closest
        if plan.reached:
            break
        position += float(np.clip(plan.subgoal - position, -0.4, 0.4))
    assert plan.reached and plan.closest == topo.goal_index
    assert np.all(np.diff(closest) >= 0)
    assert position > topo.goal_index - 1


def test_planner_relocalises_within_window_and_ignores_nan():
    planner = TopoPlanner(_route_map(10), radius=2, close_threshold=3.0, start=5)
    assert planner.candidates() == [3, 4, 5, 6, 7]
    plan = planner.update([9.0, np.nan, 8.0, 1.0, 7.0])
    assert plan.closest == 6 and plan.subgoal == 7 and not plan.reached
    plan = planner.update([9.0, 8.0, 7.0, 5.0, 4.0])  # window 4..8: all far -> subgoal = closest
    assert plan.closest == 8 and plan.subgoal == 8


def test_topomap_save_load(tmp_path):
    topo = _route_map(4)
    topo.save(tmp_path / "m.npz")
    back = TopoMap.load(tmp_path / "m.npz")
    assert np.array_equal(back.images, topo.images) and np.array_equal(back.poses, topo.poses)


def test_navigator_topological_step_batches_window(policy, nav_cfg):
    nav = Navigator(policy, nav_cfg)
    rng = np.random.default_rng(0)
    topo = TopoMap(np.random.default_rng(1).integers(0, 256, (7, 96, 96, 3), dtype=np.uint8))
    planner = TopoPlanner(topo, radius=4, close_threshold=3.0)
    feed(nav, 0.0, rng)
    noise = torch.randn(nav.noise_shape(), generator=torch.Generator().manual_seed(0))
    out, plan = nav.step_topological(0.0, planner, noise=noise)
    assert plan.window == [0, 1, 2, 3, 4] and len(plan.distances) == 5
    assert nav.stats["goals_encoded"] == 5  # the whole window in one batch, subgoal reused from the cache
    # equals a plain goal-mode step towards the chosen subgoal
    ref_nav = Navigator(policy, nav_cfg)
    feed(ref_nav, 0.0, np.random.default_rng(0))
    ref_nav.set_goal(topo.images[plan.subgoal])
    ref = ref_nav.step(0.0, noise=noise)
    assert np.abs(out.trajectories - ref.trajectories).max() <= 1e-5
    assert abs(out.distance - plan.distances[plan.window.index(plan.subgoal)]) <= 1e-4
