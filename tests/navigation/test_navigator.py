"""Navigator: cached == uncached, masking has no effect, health masking, safe stop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mammoth.navigation.navigator import Navigator

from .conftest import feed, small_policy

# float32 rounding only: the cached runtime encodes each frame on its own, the reference all K frames in one
# batch, and the LiDAR token's 4,480-wide spatial projection sums them in another order (1.06e-5 m seen)
TOL = 5e-5


def _run_and_compare(policy, nav_cfg, steps: int = 6, goal: bool = True, skip=()):
    """Step a cached Navigator and compare every step with ``policy.predict`` on the same context and noise."""
    nav = Navigator(policy, nav_cfg)
    rng = np.random.default_rng(1)
    if goal:
        nav.set_goal(rng.integers(0, 256, (90, 70, 3), dtype=np.uint8))
    worst = 0.0
    for s in range(steps):
        t = 0.25 * s
        feed(nav, t, rng, skip=skip)
        noise = torch.randn(nav.noise_shape(), generator=torch.Generator().manual_seed(s))
        out = nav.step(t, noise=noise)
        assert not out.safe_stop
        batch, keep, goal_keep = nav.context_batch()
        ref = policy.predict(batch, keep, goal_keep, num_samples=nav.num_samples, noise=noise)
        worst = max(worst, float(np.abs(out.trajectories - ref.trajectories[0].numpy()).max()))
        assert out.chosen_index == int(ref.chosen_index[0])
        if goal:
            assert abs(out.distance - float(ref.distance[0])) <= TOL
        if out.costs is not None:
            assert np.abs(out.costs - ref.costs[0].numpy()).max() <= TOL
    return nav, worst


def test_cached_equals_uncached_goal_mode(policy, nav_cfg):
    nav, worst = _run_and_compare(policy, nav_cfg, steps=6, goal=True)
    assert worst <= TOL
    # each observation encoded exactly once although it took part in up to K=4 steps
    assert nav.stats["frames_encoded"] == 6 * len(nav.modalities)


def test_cached_equals_uncached_exploration_and_partial(policy, nav_cfg):
    _, worst = _run_and_compare(policy, nav_cfg, steps=5, goal=False, skip=("thermal",))
    assert worst <= TOL


def test_uncached_navigator_is_policy_predict(policy, nav_cfg):
    """cache=false literally calls policy.predict; the cached one must agree with it step by step."""
    nav_cfg.cache = False
    a, b = Navigator(policy, nav_cfg), Navigator(policy, {**dict(nav_cfg), "cache": True})
    ra, rb = np.random.default_rng(3), np.random.default_rng(3)
    goal = np.random.default_rng(9).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    a.set_goal(goal), b.set_goal(goal)
    for s in range(5):
        feed(a, s * 0.25, ra), feed(b, s * 0.25, rb)
        noise = torch.randn(a.noise_shape(), generator=torch.Generator().manual_seed(s))
        oa, ob = a.step(s * 0.25, noise), b.step(s * 0.25, noise)
        assert np.abs(oa.trajectories - ob.trajectories).max() <= TOL
        assert oa.chosen_index == ob.chosen_index
    assert a.stats["frames_encoded"] == 0 and b.stats["frames_encoded"] == 5 * 4


def test_nomad_configuration(nomad_policy, nav_cfg):
    _, worst = _run_and_compare(nomad_policy, nav_cfg, steps=4, goal=True)
    assert worst <= TOL


def test_masked_modality_inputs_have_no_effect(policy, nav_cfg):
    """A stale modality's data (here: wildly different thermal frames) cannot change the output."""
    outs = []
    for variant in range(2):
        nav = Navigator(policy, nav_cfg)
        rng = np.random.default_rng(5)
        trng = np.random.default_rng(100 + variant)
        for s in range(5):
            t = 0.25 * s
            feed(nav, t, rng, skip=("thermal",))
            # thermal arrives, but is too old to be used (stamp 10 s in the past)
            nav.observe("thermal", t - 10.0, trng.integers(0, 65535, (40, 50), dtype=np.uint16))
            out = nav.step(t, noise=torch.randn(nav.noise_shape(), generator=torch.Generator().manual_seed(s)))
            assert not out.mask["thermal"] and out.health.modalities["thermal"].reason == "stale"
        outs.append(out)
    assert np.array_equal(outs[0].trajectories, outs[1].trajectories)
    assert outs[0].distance == outs[1].distance


@pytest.mark.parametrize("fault", ["stale", "nan", "frozen", "missing", "shape"])
def test_faulty_sensor_is_masked_and_reported(policy, nav_cfg, fault):
    nav = Navigator(policy, nav_cfg)
    rng = np.random.default_rng(7)
    frozen = np.random.default_rng(0).uniform(0, 10, (200, 4)).astype(np.float32)
    for s in range(6):
        t = 0.25 * s
        override, skip = {}, ()
        if fault == "stale":
            skip = ("lidar",) if s > 0 else ()
        elif fault == "nan" and s == 5:
            pts = rng.uniform(0, 10, (200, 4)).astype(np.float32)
            pts[3, 1] = np.nan
            override = {"lidar": pts}
        elif fault == "frozen":
            override = {"lidar": frozen}
        elif fault == "missing":
            skip = ("lidar",)
        elif fault == "shape":
            override = {"lidar": rng.uniform(0, 10, (200, 3)).astype(np.float32)}
        feed(nav, t, rng, skip=skip, override=override)
        out = nav.step(t)
    expected = {"stale": "stale", "nan": "non-finite", "frozen": "frozen", "missing": "missing", "shape": "bad-shape"}
    h = out.health.modalities["lidar"]
    assert not h.ok and h.reason == expected[fault], out.health.summary()
    assert "lidar" in out.health.masked
    assert not out.keep[nav.modalities.index("lidar")].any()  # whole history masked (mask_history_on_fault)
    assert out.keep[nav.modalities.index("rgb")].any()
    assert not out.safe_stop and np.isfinite(out.trajectories).all()


def test_nan_velocity_and_thermal_are_masked(policy, nav_cfg):
    nav = Navigator(policy, nav_cfg)
    rng = np.random.default_rng(8)
    feed(nav, 0.0, rng, override={"velocity": float("nan"), "thermal": np.full((20, 20), np.inf, np.float32)})
    out = nav.step(0.0)
    assert out.health.modalities["velocity"].reason == "non-finite"
    assert out.health.modalities["thermal"].reason == "non-finite"
    assert np.isfinite(out.trajectories).all() and not out.safe_stop


def test_all_perception_missing_gives_safe_stop(policy, nav_cfg):
    nav = Navigator(policy, nav_cfg)
    rng = np.random.default_rng(2)
    nav.observe("velocity", 0.0, 0.7)
    out = nav.step(0.0)
    assert out.safe_stop and out.reasons
    assert np.array_equal(out.trajectories, np.zeros_like(out.trajectories)) and out.distance is None
    assert np.all(out.costs == 1.0)
    # sensors come back -> normal operation; then all go stale -> safe stop again
    feed(nav, 1.0, rng)
    assert not nav.step(1.0).safe_stop
    out = nav.step(5.0)
    assert out.safe_stop and set(out.health.masked) >= {"rgb", "thermal", "lidar"}


def test_non_finite_output_becomes_safe_stop(nav_cfg):
    policy, _ = small_policy(seed=3)
    with torch.no_grad():
        policy.distance_head[-1].bias.fill_(float("nan"))
    nav = Navigator(policy, nav_cfg)
    nav.set_goal(np.zeros((96, 96, 3), np.uint8))
    feed(nav, 0.0, np.random.default_rng(0))
    out = nav.step(0.0)
    assert out.safe_stop and "non-finite" in out.reasons[0]
    assert np.isfinite(out.trajectories).all()


@pytest.mark.parametrize("shape", [(96, 96), (150, 200), (480, 640), (512, 640), (1024, 1280)])
def test_runtime_frames_equal_the_data_pipelines(nav_cfg, shape):
    """What the runtime feeds the encoders is bit-identical to what preprocessing stored for training
    (same resize, including its decimation stage; per-pixel normalisation after decimation commutes)."""
    from types import SimpleNamespace

    from mammoth.data.preprocess import depth_to_u8, resize_frame, thermal_to_u8
    from mammoth.data.sources import load_source
    from mammoth.navigation.navigator import prepare_depth, prepare_rgb, prepare_thermal

    rng = np.random.default_rng(0)
    src = load_source("sim")
    norm = SimpleNamespace(**nav_cfg.thermal)
    rgb = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    assert np.array_equal(prepare_rgb(rgb, 96), resize_frame(rgb, 96).transpose(2, 0, 1))
    counts = rng.integers(25000, 33000, shape, dtype=np.uint16)
    kelvin = rng.uniform(240.0, 330.0, shape).astype(np.float32)
    for img in (counts, kelvin):
        assert np.array_equal(prepare_thermal(img, 96, norm)[0], resize_frame(thermal_to_u8(img, src), 96))
    metres = rng.uniform(0.0, 30.0, shape).astype(np.float32)
    metres[0, :5] = np.nan
    millimetres = (metres * 1000).astype(np.uint16)
    for img in (metres, millimetres):
        ref = resize_frame(depth_to_u8(img, str(img.dtype), nav_cfg.depth_max_m), 96)
        assert np.array_equal(prepare_depth(img, 96, nav_cfg.depth_max_m)[0], ref)


@pytest.mark.parametrize("backend", ["eager", "traced"])
def test_encoder_threads_change_nothing(policy, nav_cfg, backend):
    """Encoding a step's new frames and goal on worker threads gives exactly the sequential result."""
    navs = []
    for threads in (0, 2):
        cfg = {**dict(nav_cfg), "inference": {**dict(nav_cfg.inference), "encoder_threads": threads, "backend": backend}}
        navs.append(Navigator(policy, cfg))
    assert navs[0]._pool is None and navs[1]._pool is not None
    rngs = [np.random.default_rng(5), np.random.default_rng(5)]
    goal = np.random.default_rng(2).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    for nav in navs:
        nav.set_goal(goal, goal_id=7)
    for s in range(5):
        noise = torch.randn(navs[0].noise_shape(), generator=torch.Generator().manual_seed(s))
        outs = []
        for nav, rng in zip(navs, rngs):
            feed(nav, 0.25 * s, rng, skip=("thermal",) if s == 2 else ())
            outs.append(nav.step(0.25 * s, noise=noise))
        assert np.array_equal(outs[0].trajectories, outs[1].trajectories)
        assert outs[0].distance == outs[1].distance and outs[0].chosen_index == outs[1].chosen_index
    assert navs[0].stats == navs[1].stats
    navs[1].close()
