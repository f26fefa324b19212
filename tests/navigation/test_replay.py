"""mammoth-replay on a small bag written with BagWriter: checkpoint -> MP4 and PNG strip."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from framework.helpers import compose_config, small_model_overrides
from mammoth.data.bags.writer import BagWriter
from mammoth.data.sources import load_source
from mammoth.navigation import replay as replay_mod
from mammoth.navigation.viz import PinholeCamera
from mammoth.training.module import load_eval_policy


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """3 s of a sim-like drive: RGB 10 Hz (160x120), mono16 thermal, 2000-point LiDAR, odometry 20 Hz."""
    topics = load_source("sim").topics
    path = tmp_path_factory.mktemp("bag") / "drive.bag"
    rng = np.random.default_rng(0)
    t0 = 1_700_000_000 * 10**9
    yy, xx = np.mgrid[0:120, 0:160]
    with BagWriter(path, "ros1") as w:
        for i in range(60):
            t = t0 + i * 50_000_000
            if i % 2 == 0:
                img = np.stack([(xx + 3 * i) % 256, yy * 2, np.full_like(xx, 90)], -1).astype(np.uint8)
                w.write_image(topics["rgb"], t, img, "rgb8")
                w.write_image(topics["thermal"], t, rng.integers(27000, 31000, (60, 80)).astype(np.uint16), "mono16")
                pts = np.stack([rng.uniform(1, 20, 2000), rng.uniform(-10, 10, 2000), rng.uniform(-1, 1, 2000),
                                rng.uniform(0, 1, 2000)], 1).astype(np.float32)
                w.write_pointcloud(topics["lidar"], t, pts)
            w.write_odometry(topics["odom"], t, (0.04 * i, 0, 0), (0, 0, 0, 1), (0.8, 0, 0), (0, 0, 0.1))
    return path


def test_replay_writes_png_strip_with_trajectories(checkpoint, bag, tmp_path, capsys):
    out = tmp_path / "strip.png"
    rc = replay_mod.main([str(checkpoint), str(bag), "-o", str(out), "--max-steps", "8", "--set", "replay.strip_columns=4"])
    assert rc == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["steps"] == 8 and info["safe_stops"] == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape[1] == 4 * 480 and img.shape[0] == 2 * 360
    # the candidates' colour (light blue, BGR 255,200,0) and the chosen one's (magenta) are on the image
    rgb = img[:, :, ::-1].astype(int)
    assert (np.abs(rgb - (0, 200, 255)).sum(-1) < 60).sum() > 50
    assert (np.abs(rgb - (255, 40, 200)).sum(-1) < 60).sum() > 50


def test_replay_mp4_with_modality_subset(checkpoint, bag, tmp_path):
    policy = load_eval_policy(checkpoint)
    out = tmp_path / "run.mp4"
    res = replay_mod.replay(policy, bag, out, modalities=["rgb", "velocity"], max_steps=6)
    assert res.steps == 6 and out.stat().st_size > 1000
    assert all(set(s["masked"]) >= {"thermal", "lidar"} for s in res.summary)
    cap = cv2.VideoCapture(str(out))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 6


def test_replay_lidar_only_and_all_missing(checkpoint, bag, tmp_path):
    policy = load_eval_policy(checkpoint)
    res = replay_mod.replay(policy, bag, tmp_path / "l.png", modalities=["lidar"], max_steps=3)
    assert res.safe_stops == 0
    res = replay_mod.replay(policy, bag, tmp_path / "v.png", modalities=["velocity"], max_steps=3)
    assert res.safe_stops == 3  # no perception modality -> every step is a safe stop, still drawn


def test_camera_projection_geometry():
    cam = PinholeCamera(640, 480, 320, 320, 320, 240, (0.0, 0.0, 1.0), pitch_deg=0.0)
    uv, ok = cam.project(np.array([[10.0, 0.0, 1.0], [5.0, 0.0, 0.0], [5.0, 1.0, 1.0], [-1.0, 0, 0]]))
    assert ok.tolist() == [True, True, True, False]
    assert np.allclose(uv[0], (320, 240))  # on the optical axis
    assert np.allclose(uv[1], (320, 240 + 320 / 5))  # ground ahead is below the centre
    assert uv[2, 0] < 320  # a point to the left (y > 0) is left in the image
    down = PinholeCamera(640, 480, 320, 320, 320, 240, (0.0, 0.0, 1.0), pitch_deg=20.0)
    assert down.project(np.array([[10.0, 0, 1.0]]))[0][0, 1] < 240  # tilting down moves the horizon up
    assert np.allclose(cam.scaled(320, 240).project(np.array([[5.0, 0, 0]]))[0], (160, 120 + 160 / 5))


def test_replay_feeds_depth_to_a_flownav_checkpoint(tmp_path):
    """FlowNav's depth prior is read from the bag's depth topic (32FC1 metres) and used, not masked."""
    import lightning

    from mammoth.training.module import MammothModule

    torch.manual_seed(0)
    cfg = compose_config([*small_model_overrides(), "experiment=flownav"])
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema)
    ckpt = tmp_path / "flownav.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
                "pytorch-lightning_version": lightning.__version__}, ckpt)
    topics = load_source("sim").topics
    bag_path = tmp_path / "depth.bag"
    t0 = 1_700_000_000 * 10**9
    with BagWriter(bag_path, "ros1") as w:
        for i in range(12):
            t = t0 + i * 100_000_000
            w.write_image(topics["rgb"], t, np.full((120, 160, 3), 20 * i, np.uint8), "rgb8")
            depth = np.full((120, 160), 3.0 + 0.5 * i, np.float32)
            w.write_image(topics["depth"], t, depth, "32FC1")
            w.write_odometry(topics["odom"], t, (0.1 * i, 0, 0), (0, 0, 0, 1), (0.8, 0, 0), (0, 0, 0, 0))
    policy = load_eval_policy(ckpt)
    assert "depth" in policy.modalities
    res = replay_mod.replay(policy, bag_path, tmp_path / "f.png", max_steps=4)
    assert res.steps == 4 and res.safe_stops == 0
    assert all("depth" not in s["masked"] for s in res.summary[1:])
