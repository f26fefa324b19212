"""Labels on known trajectories and known vibrations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mammoth.data.bags.decoders import quaternion_yaw
from mammoth.data.labels import (
    LabelConfig,
    band_power,
    cost_statistics,
    local_waypoints,
    normalise_cost,
    resample_odometry,
    segment_runs,
    waypoint_band_power,
)

RATE = 4.0


def _odom(t_s: np.ndarray, xy: np.ndarray, yaw: np.ndarray, speed: float) -> np.ndarray:
    out = np.zeros((len(t_s), 13))
    out[:, :2] = xy
    out[:, 5], out[:, 6] = np.sin(yaw / 2), np.cos(yaw / 2)
    out[:, 7] = speed
    return out


def _labels(t_odom, odom, yaw_offset=0.0, cfg=None):
    cfg = cfg or LabelConfig()
    ot = (t_odom * 1e9).astype(np.int64)
    st = np.arange(ot[0], ot[-1] + 1, int(1e9 / RATE))
    odo = resample_odometry(ot, odom, st, 0.1, cfg.max_odom_gap_s, yaw_offset, quaternion_yaw)
    run = segment_runs(odo.xy, odo.yaw, odo.valid, 1 / RATE, cfg)
    wps, ok = local_waypoints(odo.xy, odo.yaw, run, cfg)
    return odo, run, wps, ok


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.5])
def test_straight_line_gives_waypoints_at_known_positions(heading: float) -> None:
    speed = 2.0
    t = np.arange(0, 10, 0.02)
    xy = speed * t[:, None] * np.array([math.cos(heading), math.sin(heading)]) + [5.0, -3.0]
    odo, run, wps, ok = _labels(t, _odom(t, xy, np.full(len(t), heading), speed))
    assert (run == 0).all()
    assert ok[: len(ok) - 8].all() and not ok[-8:].any()
    expect = np.stack([speed / RATE * np.arange(1, 9), np.zeros(8)], axis=1)  # 0.5 m steps straight ahead
    np.testing.assert_allclose(wps[ok], np.broadcast_to(expect, wps[ok].shape), atol=1e-6)
    np.testing.assert_allclose(odo.speed, speed)


def test_yaw_offset_is_applied() -> None:
    # TartanDrive-like: the odometry frame is rotated so that the robot moves along +y while its
    # quaternion yaw says 0; GNM adds pi/2 to yaw, after which motion is straight ahead again
    t = np.arange(0, 6, 0.02)
    xy = np.stack([np.zeros_like(t), 1.0 * t], axis=1)
    odom = _odom(t, xy, np.zeros(len(t)), 1.0)
    _, _, wps_raw, ok_raw = _labels(t, odom, yaw_offset=0.0, cfg=LabelConfig(max_backward_speed=1e9))
    np.testing.assert_allclose(wps_raw[ok_raw][0, :, 0], 0.0, atol=1e-6)  # without it: all sideways (left)
    np.testing.assert_allclose(wps_raw[ok_raw][0, :, 1], 0.25 * np.arange(1, 9), atol=1e-6)
    _, _, wps, ok = _labels(t, odom, yaw_offset=math.pi / 2)
    np.testing.assert_allclose(wps[ok][0, :, 0], 0.25 * np.arange(1, 9), atol=1e-6)
    np.testing.assert_allclose(wps[ok][0, :, 1], 0.0, atol=1e-6)


def test_runs_split_when_reversing_and_on_jumps() -> None:
    t = np.arange(0, 30, 0.02)
    x = np.where(t < 10, t, np.where(t < 15, 10 - (t - 10), 5 + (t - 15)))  # forward, back, forward
    x = np.where(t >= 22, x + 50.0, x)  # odometry jump of 50 m
    xy = np.stack([x, np.zeros_like(t)], axis=1)
    _, run, wps, ok = _labels(t, _odom(t, xy, np.zeros(len(t)), 1.0))
    st = np.arange(len(run)) / RATE
    assert (run[(st > 10.5) & (st < 14.5)] == -1).all()      # reversing frames are not usable
    ids = [run[np.argmin(np.abs(st - s))] for s in (5.0, 18.0, 26.0)]
    assert len(set(ids)) == 3 and min(ids) >= 0
    assert (np.abs(wps[ok]) < 5).all()                      # no label spans the jump or the reversal


def test_band_power_of_known_vibration_in_and_out_of_band() -> None:
    fs, amp = 200.0, 2.0
    t = np.arange(0, 20, 1 / fs)
    tn = (t * 1e9).astype(np.int64)
    centres = tn[::200][2:-2]
    cfg = LabelConfig(cost_window_s=2.0, cost_segment_s=0.64)  # 128 samples at 200 Hz
    inband = band_power(tn, amp * np.sin(2 * np.pi * 10 * t) + 9.81, centres, cfg)
    np.testing.assert_allclose(inband, amp**2 / 2, rtol=0.05)  # a sine's variance, gravity removed
    low = band_power(tn, amp * np.sin(2 * np.pi * 0.2 * t) + 9.81, centres, cfg)
    high = band_power(tn, amp * np.sin(2 * np.pi * 60 * t) + 9.81, centres, cfg)
    assert (low < 0.05 * amp**2 / 2).all() and (high < 0.02 * amp**2 / 2).all()


def test_band_is_capped_at_nyquist_and_gaps_are_unknown() -> None:
    fs = 40.0  # Nyquist 20 Hz < 30 Hz band top
    t = np.arange(0, 10, 1 / fs)
    tn = (t * 1e9).astype(np.int64)
    sig = np.sin(2 * np.pi * 15 * t)
    keep = (t < 4) | (t > 6)  # a 2 s IMU dropout
    bp = band_power(tn[keep], sig[keep], (np.array([2.0, 5.0, 8.0]) * 1e9).astype(np.int64), LabelConfig())
    assert bp[0] == pytest.approx(0.5, rel=0.1) and bp[2] == pytest.approx(0.5, rel=0.1)
    assert math.isnan(bp[1])


def test_cost_normalisation_uses_platform_statistics() -> None:
    rng = np.random.default_rng(0)
    raw = 10 ** rng.uniform(-3, 1, (500, 8))
    raw[0, 0] = np.nan
    cfg = LabelConfig()
    stats = cost_statistics(raw, cfg)
    assert stats is not None and stats["log10_low"] == pytest.approx(-2.8, abs=0.1)
    c = normalise_cost(raw, stats)
    assert c.dtype == np.float32 and c.min() >= 0 and c.max() <= 1 and c[0, 0] == 0.0
    assert np.isfinite(c).all()
    # a platform ten times rougher gets the same normalised costs from its own statistics
    np.testing.assert_allclose(normalise_cost(raw * 10, cost_statistics(raw * 10, cfg)), c, atol=1e-5)
    assert cost_statistics(np.full((3, 8), np.nan), cfg) is None
    assert (normalise_cost(raw, None) == 0).all()


def test_waypoint_cost_is_band_power_at_the_waypoint_sample() -> None:
    bp = np.arange(20, dtype=float)
    valid = np.ones(20, bool)
    valid[-8:] = False
    out = waypoint_band_power(bp, valid, LabelConfig(waypoint_spacing=2, num_waypoints=3))
    np.testing.assert_array_equal(out[0], [2, 4, 6])
    assert np.isnan(out[-1]).all()


def test_shard_split_holds_out_whole_bags():
    from mammoth.data.storage import compute_shard_split

    anchors = [np.ones(100, bool), np.ones(90, bool), np.ones(120, bool), np.ones(80, bool), np.ones(110, bool)]
    val = compute_shard_split(anchors, seed=3, val_fraction=0.2, block_frames=40)
    shards = sorted({s for s, _ in val})
    assert len(shards) == 1  # about a fifth of 500 anchors: one whole bag
    s = shards[0]
    assert sorted(b for t, b in val if t == s) == list(range(int(np.ceil(len(anchors[s]) / 40))))  # every block
    assert compute_shard_split(anchors, seed=3, val_fraction=0.2, block_frames=40) == val  # seeded
    assert compute_shard_split(anchors[:1], seed=3, val_fraction=0.2, block_frames=40) == []  # one bag: all train
