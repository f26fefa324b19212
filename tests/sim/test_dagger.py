"""DAgger data: a learner drives, the riding expert's plans are the labels (``mammoth-sim dagger``)."""

import json

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from mammoth.data.sources import load_source
from mammoth.sim.cli import main
from mammoth.sim.config import load_config
from mammoth.sim.dagger import learner_driver

SMALL = ["world.half_extent=10.0", "sensors.rgb.width=64", "sensors.rgb.height=48", "sensors.thermal.width=64",
         "sensors.thermal.height=48", "env.lidar_points=1500", "expert.driver=reactive", "expert.reactive.border=false"]


def test_dagger_cli_records_the_learners_driving_with_the_experts_labels(tmp_path, capsys):
    out = tmp_path / "dagger"
    args = ["dagger", "--learner", "straight", "--minutes", "0.4", "--worlds", "1", "--out", str(out)]
    for s in SMALL:
        args += ["--set", s]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "learner:" in printed and "data.datasets" in printed
    bag = next((out / "bags").glob("*.bag"))
    side = json.loads((bag.parent / (bag.name + ".json")).read_text())
    assert side["learner"] == "straight" and side["seconds"] == pytest.approx(24.0, abs=1.0)
    with AnyReader([bag]) as rd:
        counts = {c.topic: c.msgcount for c in rd.connections}
    src = load_source("sim")
    decisions = counts[src.topic("plan")]
    # the expert decides at every 10 Hz control tick (a reset ends a policy step early), sensors at their rates
    assert decisions == pytest.approx(10 * side["seconds"], rel=0.05)
    assert counts[src.topic("lidar")] == pytest.approx(10 * side["seconds"], rel=0.05)
    manifest = json.loads((out / "dataset" / "manifest.json").read_text())
    shard = manifest["shards"][0]
    assert shard["num_anchors"] > 0.5 * shard["num_frames"]
    sd = out / "dataset" / "shards" / shard["name"]
    wps, ok = np.load(sd / "waypoints.npy"), np.load(sd / "waypoint_valid.npy")
    # the learner drives dead straight; the labels are the expert's, which turn for what lies ahead
    assert (np.abs(wps[ok, -1, 1]) > 0.1).any()
    assert json.loads((out / "dagger.json").read_text())["learner_metrics"][0]["distance_m"] > 5.0


def test_dagger_learner_must_be_a_checkpoint_or_a_named_driver(tmp_path):
    with pytest.raises(FileNotFoundError, match="neither a checkpoint .* nor one of"):
        learner_driver(str(tmp_path / "missing.ckpt"), load_config())


def test_a_scan_readout_is_a_dagger_learner(tmp_path):
    """The recipe's LiDAR readout can drive the DAgger worlds itself: its own states, the expert's labels."""
    from mammoth.evaluation.scan_ceiling import (
        FitSettings,
        GridSettings,
        ScanReadoutDriver,
        ScanSamples,
        bev_grid,
        fit_readout,
    )

    rng = np.random.default_rng(0)
    scans = [rng.uniform([1, -2, 0, 0], [6, 2, 1, 0], (40, 4)).astype(np.float32) for _ in range(8)]
    samples = ScanSamples(np.stack([bev_grid(s, GridSettings()) for s in scans]), np.ones(8, np.float32),
                          rng.normal(size=(8, 8, 2)).astype(np.float32), np.arange(8) < 2, scans)
    path = fit_readout(samples, "signed", FitSettings(steps=1, eval_every=1))[1].save(tmp_path / "readout.pt")
    driver = learner_driver(str(path), load_config())
    assert isinstance(driver, ScanReadoutDriver)
