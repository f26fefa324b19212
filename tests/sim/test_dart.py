"""DART recovery data: perturbed expert commands are recorded, and the pipeline labels only clean driving."""

import json

import numpy as np
from rosbags.highlevel import AnyReader

from mammoth.data.preprocess import perturbed_label_windows, preprocess_bags
from mammoth.data.sources import load_source
from mammoth.sim.recorder import CommandPerturbation, record_world

from .helpers import FAST_REC

PERIOD = 250_000_000  # 4 Hz samples


def test_label_windows_that_overlap_a_perturbation_are_marked():
    samples = np.arange(20, dtype=np.int64) * PERIOD
    # one perturbed command at 2.6 s: samples whose window (t - 0.25 s, t + 2 s] holds it are 0.75 s .. 2.75 s
    hit = perturbed_label_windows(np.array([2_600_000_000]), samples, PERIOD, 8)
    assert np.flatnonzero(hit).tolist() == list(range(3, 12))
    assert not perturbed_label_windows(np.array([], np.int64), samples, PERIOD, 8).any()


def test_perturbation_alternates_clean_gaps_and_constant_bursts():
    cfg = {"gap_s": [1.0, 1.0], "duration_s": [0.5, 0.5], "yaw_rate_std": 1.0, "speed_std": 0.0}
    p = CommandPerturbation(cfg, seed=0)
    offsets = [p(t) for t in np.arange(0, 3.0, 0.1)]
    on = np.array([o != (0.0, 0.0) for o in offsets])
    # clean for 1 s, burst for 0.5 s, clean for 1 s, burst ...
    assert not on[:10].any() and on[10:15].all() and not on[15:25].any() and on[25:30].all()
    assert len({o for o, b in zip(offsets[10:15], on[10:15]) if b}) == 1  # held constant within a burst


def test_perturbed_recording_drops_only_the_perturbed_label_windows(tmp_path):
    seconds = 12.0
    ov = {**FAST_REC, "recorder.perturbation.enabled": True, "recorder.perturbation.gap_s": [2.0, 3.0]}
    res = record_world(tmp_path / "dart.bag", seed=4, biome="leafy_no_trail", minutes=seconds / 60, overrides=ov)
    assert res.metrics["perturbed_seconds"] > 0
    topic = load_source("sim").topic("perturbation")
    with AnyReader([res.path]) as rd:
        conn = [c for c in rd.connections if c.topic == topic]
        assert conn and conn[0].msgtype == "geometry_msgs/msg/TwistStamped"
        assert abs(conn[0].msgcount - 10 * seconds) <= 2  # one per expert decision
    preprocess_bags([res.path], "sim", tmp_path / "ds")
    shard = json.loads((tmp_path / "ds" / "manifest.json").read_text())["shards"][0]
    assert shard["num_perturbed_anchors_dropped"] > 0
    assert shard["num_anchors"] > 0  # clean stretches still label
