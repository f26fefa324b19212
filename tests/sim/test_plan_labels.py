"""Labels from the driver's intended path (``labels.source: plan``): the expert's rollout, its ``plan`` topic,
and waypoints read from it."""

import json

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from mammoth.data.labels import LabelConfig, plan_waypoints
from mammoth.data.preprocess import PreprocessConfig, PreprocessError, preprocess_bags
from mammoth.data.sources import load_source
from mammoth.sim.embedded import embedded_key
from mammoth.sim.expert import Expert
from mammoth.sim.recorder import record_world
from mammoth.sim.sim import Simulator
from mammoth.sim.world import generate_world

from .helpers import FAST_REC

PERIOD = 250_000_000  # 4 Hz samples
SEC = 10**9


def _arc_plan(t0_ns: int, x0: float, y0: float, yaw0: float, v: float, w: float, steps: int = 31,
              dt: float = 0.1) -> np.ndarray:
    """Poses (stamp ns, x, y, yaw) of a constant-twist arc from (x0, y0, yaw0)."""
    t = np.arange(steps) * dt
    yaw = yaw0 + w * t
    if abs(w) < 1e-12:
        x, y = x0 + v * t * np.cos(yaw0), y0 + v * t * np.sin(yaw0)
    else:
        x = x0 + v / w * (np.sin(yaw) - np.sin(yaw0))
        y = y0 - v / w * (np.cos(yaw) - np.cos(yaw0))
    return np.stack([t0_ns + np.round(t * SEC), x, y, yaw], axis=1)


def test_plan_waypoints_are_the_plans_positions_in_its_start_frame():
    cfg = LabelConfig(num_waypoints=8, waypoint_spacing=1)
    # a straight plan from (5, 2) heading +90 deg: in its own frame the waypoints run along +x at 1 m/s
    plans = np.stack([_arc_plan(0, 5.0, 2.0, np.pi / 2, 1.0, 0.0), _arc_plan(SEC, 0.0, 0.0, 0.0, 1.0, 0.5)])
    wps, ok = plan_waypoints(np.array([0, SEC]), plans, np.array([0, SEC + 40_000_000]), 100_000_000, PERIOD, cfg)
    assert ok.all()
    np.testing.assert_allclose(wps[0, :, 0], 0.25 * np.arange(1, 9), atol=1e-5)
    np.testing.assert_allclose(wps[0, :, 1], 0.0, atol=1e-5)
    # the arc turns left (w > 0): positive lateral offsets growing like v^2 t^2 w / 2
    t = 0.25 * np.arange(1, 9)
    np.testing.assert_allclose(wps[1, :, 0], np.sin(0.5 * t) / 0.5, atol=1e-3)
    np.testing.assert_allclose(wps[1, :, 1], (1 - np.cos(0.5 * t)) / 0.5, atol=1e-3)


def test_plan_waypoints_need_a_near_plan_that_spans_the_horizon():
    cfg = LabelConfig(num_waypoints=8, waypoint_spacing=1)
    short = _arc_plan(SEC, 0, 0, 0, 1.0, 0.0, steps=15)  # 1.4 s, padded by its last pose as the pipeline does
    plans = np.stack([_arc_plan(0, 0, 0, 0, 1.0, 0.0), np.concatenate([short, np.repeat(short[-1:], 16, axis=0)])])
    samples = np.array([0, 300_000_000, SEC])
    _, ok = plan_waypoints(np.array([0, SEC]), plans, samples, 100_000_000, PERIOD, cfg)
    # 0: its plan; 0.3 s: no plan within 0.1 s; 1 s: the plan ends before the 2 s horizon
    assert ok.tolist() == [True, False, False]
    _, none = plan_waypoints(np.array([], np.int64), np.zeros((0, 2, 4)), samples, 100_000_000, PERIOD, cfg)
    assert not none.any()


def test_intended_path_follows_the_experts_path(fast_cfg):
    cfg = fast_cfg("leafy_no_trail")
    sim = Simulator(generate_world(3, cfg=cfg), cfg=cfg, sensors=["odom"])
    with sim:
        expert = Expert(sim, seed=0)
        x, y, yaw = sim.pose()
        left = yaw + np.pi / 2  # a path 1 m to the robot's left, running along its heading
        s = np.arange(0, 8, 0.4)[:, None]
        expert.path = np.array([x, y]) + np.array([np.cos(left), np.sin(left)]) + s * [np.cos(yaw), np.sin(yaw)]
        plan = expert.intended_path(3.0, 0.1)
        assert plan.shape == (31, 4) and plan[0, 0] == 0.0 and plan[-1, 0] == pytest.approx(3.0)
        np.testing.assert_allclose(plan[0, 1:], sim.pose())  # it starts where the robot stands
        c, sn = np.cos(yaw), np.sin(yaw)
        lat = -sn * (plan[:, 1] - x) + c * (plan[:, 2] - y)
        assert lat[-1] == pytest.approx(1.0, abs=0.15)  # it converges onto the path, to the left
        assert np.all(np.diff(lat) > -1e-9)
        assert np.allclose(sim.pose(), [x, y, yaw])  # a rollout, not a drive
        expert.path = None
        np.testing.assert_allclose(expert.intended_path(1.0, 0.1)[:, 1:3], [[x, y]] * 11)  # no path: it stays


def test_plan_labels_from_a_perturbed_recording(tmp_path):
    seconds = 12.0
    ov = {**FAST_REC, "recorder.plan.enabled": True, "recorder.perturbation.enabled": True,
          "recorder.perturbation.gap_s": [2.0, 3.0]}
    res = record_world(tmp_path / "plan.bag", seed=4, biome="leafy_no_trail", minutes=seconds / 60, overrides=ov)
    topic = load_source("sim").topic("plan")
    with AnyReader([res.path]) as rd:
        conn = [c for c in rd.connections if c.topic == topic]
        assert conn and conn[0].msgtype == "nav_msgs/msg/Path"
        assert abs(conn[0].msgcount - 10 * seconds) <= 2  # one per expert decision
    shards = {}
    for source in ("odometry", "plan"):
        preprocess_bags([res.path], "sim", tmp_path / source, cfg=PreprocessConfig(labels=LabelConfig(source=source)),
                        progress=False)
        meta = json.loads((tmp_path / source / "manifest.json").read_text())["shards"][0]
        sd = tmp_path / source / "shards" / meta["name"]
        shards[source] = (meta, np.load(sd / "waypoints.npy"), np.load(sd / "waypoint_valid.npy"),
                          np.load(sd / "cost_raw.npy"))
    (m_o, w_o, v_o, _), (m_p, w_p, v_p, c_p) = shards["odometry"], shards["plan"]
    # the odometry labels drop the perturbed windows; the plan labels keep them (the expert's label of the
    # state reached), so they anchor more samples, with the cost unknown inside the bursts
    assert m_o["num_perturbed_anchors_dropped"] > 0 and m_p["num_anchors"] > m_o["num_anchors"]
    assert (v_p & ~v_o).any() and np.isnan(c_p[v_p & ~v_o]).all()
    both = v_o & v_p
    # where both exist, the first waypoint (0.25 s ahead) is where the robot went: same frames and timing
    assert np.median(np.linalg.norm(w_o[both, 0] - w_p[both, 0], axis=-1)) < 0.05
    # but not on the last one (2 s on): the driven future holds later decisions too
    assert np.median(np.linalg.norm(w_o[both, -1] - w_p[both, -1], axis=-1)) > np.median(
        np.linalg.norm(w_o[both, 0] - w_p[both, 0], axis=-1))


def test_plan_labels_refuse_a_bag_without_the_plan_topic_and_unknown_sources(tmp_path):
    res = record_world(tmp_path / "plain.bag", seed=4, biome="leafy_no_trail", minutes=0.05, overrides=FAST_REC)
    out = tmp_path / "ds"
    with pytest.raises(PreprocessError, match=r"plain\.bag: topic /expert/plan \(plan\) not found in bag"):
        preprocess_bags([res.path], "sim", out, cfg=PreprocessConfig(labels=LabelConfig(source="plan")), progress=False)
    with pytest.raises(PreprocessError, match="labels.source"):
        preprocess_bags([res.path], "sim", tmp_path / "x", cfg=PreprocessConfig(labels=LabelConfig(source="gps")))


def test_plan_labels_are_a_data_option_that_keeps_plain_keys():
    assert embedded_key(2.0, 3, recovery="dart") == embedded_key(2.0, 3, recovery="dart", labels="odometry")
    assert embedded_key(2.0, 3, recovery="dart", labels="plan") != embedded_key(2.0, 3, recovery="dart")
    with pytest.raises(ValueError, match="labels"):
        embedded_key(2.0, 3, labels="lidar")
