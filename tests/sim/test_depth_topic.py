"""The simulator's depth camera reaches the training data: the recorder writes it as a 32FC1 Image topic,
the real pipeline stores it, and a FlowNav-style read (``data.include_depth: true``) gets non-zero depth
that agrees with the simulator's own depth render (and with ray casts through the scene)."""

import dataclasses
import hashlib
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf
from rosbags.highlevel import AnyReader

# imported here, at collection, before any test opens an EGL context: torchvision's triton import after one
# crashes the process (also at HEAD for tests/data/test_preprocess.py run after tests/sim/test_env.py)
from mammoth.data.datamodule import MammothDataModule
from mammoth.data.preprocess import depth_to_u8, resize_frame
from mammoth.data.sources import load_source
from mammoth.sim import embedded
from mammoth.sim.sim import Simulator

CONF = Path(__file__).resolve().parents[2] / "conf"
SECONDS = 10.0  # of simulated driving: 40 dataset frames at 4 Hz, enough for a few training anchors
TINY = {"lidar_points": 1000, "rgb_width": 64, "rgb_height": 48, "thermal_width": 64, "thermal_height": 48,
        "overrides": {"world.half_extent": 10.0}, "biomes": ["cluttered_forest"], "workers": 1, "progress": False}


def _ray_depth(sim: Simulator, step: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth along the RGB camera's optical axis by MuJoCo ray casts through every ``step``-th pixel centre
    (the groups the cameras draw: terrain, obstacles, canopy; not the vehicle). Returns (rows/cols, metres,
    geom group hit), NaN / -1 where a ray hits nothing."""
    m, d = sim.model, sim.data
    s = sim.cfg.sensors.rgb
    h, w = int(s.height), int(s.width)
    f = 0.5 * h / np.tan(np.deg2rad(float(s.fovy)) / 2)
    vv, uu = np.mgrid[step // 2:h:step, step // 2:w:step]
    # camera frame: x right, y up, looking along -z; a unit optical component makes the ray length the depth
    dirs_c = np.stack([(uu + 0.5 - w / 2) / f, -(vv + 0.5 - h / 2) / f, -np.ones(uu.shape)], -1).reshape(-1, 3)
    cam = m.camera("rgb").id
    R = d.cam_xmat[cam].reshape(3, 3)
    dirs = dirs_c @ R.T
    n = len(dirs)
    gid = np.full(n, -1, np.int32)
    dist = np.full(n, -1.0)
    mujoco.mj_multiRay(m, d, d.cam_xpos[cam].copy(), np.ascontiguousarray(dirs).ravel(),
                       np.array([1, 1, 1, 0, 0, 0], np.uint8), 1, -1, gid, dist, None, n, 100.0)
    miss = (dist < 0) | (gid < 0)
    dist[miss] = np.nan
    return np.stack([vv.ravel(), uu.ravel()], 1), dist, np.where(miss, -1, m.geom_group[np.maximum(gid, 0)])


@pytest.fixture(scope="module")
def flownav_run(tmp_path_factory):
    """The embedded dataset built through the FlowNav-FT config's data node (the robot data; the flownav row
    itself trains on the GNM-format stand-in, tests/sim/test_gnm_standin.py) (tiny), with every depth frame
    the simulator produced captured during recording and checked against a separate depth render."""
    tmp = tmp_path_factory.mktemp("depth")
    captured: list[np.ndarray] = []
    checks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    real_read = Simulator.read

    def spy(self, modality):
        out = real_read(self, modality)
        if modality == "depth":
            # the depth shared with the RGB render is exactly what a depth-mode render gives
            np.testing.assert_array_equal(out, self.cameras.depth(self.data))
            captured.append(out.copy())
            if len(captured) % 10 == 1:
                rc, metres, group = _ray_depth(self)
                checks.append((out[rc[:, 0], rc[:, 1]], metres, group))
        return out

    mp = pytest.MonkeyPatch()
    mp.setattr(Simulator, "read", spy)
    try:
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            cfg = compose("config", overrides=["experiment=flownav_ft", f"paths.output_dir={tmp / 'out'}",
                                               f"paths.cache_dir={tmp / 'cache'}"])
        OmegaConf.set_struct(cfg, False)
        node = cfg.data
        assert node.include_depth is True and node.prepare._target_.endswith("ensure_embedded_dataset")
        node.prepare = OmegaConf.merge(node.prepare, {"minutes": SECONDS / 60, "worlds": 1, **TINY})
        node.num_workers, node.batch_size = 0, 4
        dm = instantiate(node)
        assert isinstance(dm, MammothDataModule)
        dm.prepare_data()
    finally:
        mp.undo()
    ds = Path(dm.all_entries()[0]["path"])
    return {"dm": dm, "dataset": ds, "captured": captured, "checks": checks, "root": ds.parent}


def test_depth_topic_is_recorded_at_the_camera_rate(flownav_run):
    src = load_source("sim")
    assert src.topic("depth") == "/camera/depth/image"
    bags = sorted((flownav_run["root"] / "bags").glob("*.bag"))
    assert len(bags) == 1
    with AnyReader(bags) as rd:
        conns = {c.topic: c for c in rd.connections}
        dc, rgbc = conns[src.topic("depth")], conns[src.topic("rgb")]
        assert dc.msgtype == "sensor_msgs/msg/Image" and dc.msgcount == rgbc.msgcount
        assert abs(dc.msgcount - 10 * SECONDS) <= 2
        depth = [rd.deserialize(raw, dc.msgtype) for _, _, raw in rd.messages(connections=[dc])]
        rgb_stamps = [rd.deserialize(raw, rgbc.msgtype).header.stamp for _, _, raw in rd.messages(connections=[rgbc])]
    assert all(m.encoding == "32FC1" and m.header.frame_id == "camera" and m.height == 48 and m.width == 64
               for m in depth)
    # registered to the RGB camera: one depth image per RGB image, same stamps
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in depth] == [(s.sec, s.nanosec) for s in rgb_stamps]
    # the bag holds exactly the simulator's depth frames (metres, 0 = no return)
    cap = flownav_run["captured"]
    assert len(cap) == len(depth)
    for m, ref in zip(depth, cap):
        np.testing.assert_array_equal(np.frombuffer(m.data, "<f4").reshape(48, 64), ref)


def test_depth_agrees_with_ray_casts(flownav_run):
    """Metric depth: nearer surfaces give smaller metres, as MuJoCo's ray casts say, pixel by pixel.

    Terrain and solid obstacles (primitives drawn finely) agree to centimetres except at silhouettes; the
    canopy ellipsoids are drawn as coarse polygons, so against their analytic shape only overall."""
    checks = flownav_run["checks"]
    assert len(checks) >= 5
    max_range = 30.0  # sensors.depth.max_range: farther is stored as 0 (no return)
    for rendered, ray, group in checks:
        near = np.isfinite(ray) & (ray < max_range - 1.0)
        assert near.sum() > 0.5 * len(ray)
        solid = near & (group <= 1)  # terrain (0) and obstacles (1)
        assert solid.sum() > 0.3 * len(ray)
        err = np.abs(rendered - ray)
        assert np.mean(err[solid] <= 0.02 + 0.01 * ray[solid]) > 0.95, np.sort(err[solid])[-10:]
        # nearer along the rays -> smaller metres in the image, over a real spread of distances (rank
        # correlation: pixels at silhouettes, where a canopy polygon covers the ray's target, may swap)
        assert np.ptp(ray[solid]) > 2.0
        rank = [np.argsort(np.argsort(v)) for v in (rendered[solid], ray[solid])]
        assert np.corrcoef(*rank)[0, 1] > 0.9
        canopy = near & (group == 2)
        assert not canopy.any() or np.median(err[canopy]) < 0.25
        far = ~np.isfinite(ray) | (ray > max_range + 1.0)  # sky or beyond range
        assert not far.any() or np.mean(rendered[far] == 0) > 0.95


def test_pipeline_stores_depth_and_flownav_reads_it(flownav_run):
    from mammoth.data.storage import open_dataset

    stored = open_dataset(flownav_run["dataset"])
    assert len(stored.shards) == 1
    shard = stored.shards[0]
    assert shard.has("depth")
    have = np.asarray(shard.array("depth_available"))
    assert have.mean() > 0.9
    frames = np.asarray(shard.array("depth"))[have]
    size = frames.shape[1]
    # every stored frame is the pipeline's conversion of one of the simulator's depth frames
    want = {resize_frame(depth_to_u8(d, "32FC1", load_source("sim").depth_max_m), size).tobytes()
            for d in flownav_run["captured"]}
    assert all(f[:, :, 0].tobytes() in want for f in frames)
    assert (frames.reshape(len(frames), -1).max(1) > 0).all()
    assert np.mean(frames > 0) > 0.5  # mostly surfaces within range, not "no return"

    dm = flownav_run["dm"]
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    d = batch["depth"]
    assert d.shape[-3:] == (1, size, size)
    assert (d.flatten(2).amax(-1) > 0).all()  # every context frame of every sample carries depth


def test_cached_datasets_without_depth_are_not_reused(monkeypatch):
    """The cache key covers the embedded version and the sim topic map, so a dataset recorded before the
    bags carried depth (version 1, no depth topic) is regenerated, not silently reused."""
    kw = {k: v for k, v in TINY.items() if k not in ("workers", "progress")}
    key = embedded.embedded_key(SECONDS / 60, 1, 0, **kw)
    s = embedded._settings(SECONDS / 60, 1, 0, kw)
    assert s["version"] >= 2 and s["source"]["topics"]["depth"] == "/camera/depth/image"
    old = {k: v for k, v in s.items() if k != "source"} | {"version": 1}  # how version 1 hashed its settings
    assert hashlib.sha1(json.dumps(old, sort_keys=True).encode()).hexdigest()[:12] != key
    real = load_source("sim")
    no_depth = dataclasses.replace(real, topics={**real.topics, "depth": None})
    monkeypatch.setattr("mammoth.data.sources.load_source", lambda name: no_depth)
    assert embedded.embedded_key(SECONDS / 60, 1, 0, **kw) != key
