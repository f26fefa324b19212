from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from mammoth.sim.recorder import record_world

from .helpers import FAST_REC  # kept tiny: a few seconds of driving


@pytest.mark.parametrize("fmt,name,layout", [("ros1", "a.bag", "xyzi"), ("mcap", "a.mcap", "livox_xyzrtl")])
def test_recorded_bag_reads_back(tmp_path, fmt, name, layout):
    seconds = 3.0
    res = record_world(tmp_path / name, seed=3, biome="clear_trail", minutes=seconds / 60, fmt=fmt,
                       overrides={**FAST_REC, "recorder.lidar_layout": layout})
    assert res.path.exists() and Path(str(res.path) + ".json").exists()
    from mammoth.data.sources import load_source

    src = load_source("sim")
    want = {
        src.topic("rgb"): ("sensor_msgs/msg/Image", 10),
        src.topic("thermal"): ("sensor_msgs/msg/Image", 10),
        src.topic("lidar"): ("sensor_msgs/msg/PointCloud2", 10),
        src.topic("imu"): ("sensor_msgs/msg/Imu", 200),
        src.topic("odom"): ("nav_msgs/msg/Odometry", 50),
        src.topic("depth"): ("sensor_msgs/msg/Image", 10),
    }
    with AnyReader([res.path]) as rd:
        got = {c.topic: (c.msgtype, c.msgcount) for c in rd.connections}
        assert set(got) == set(want)
        for topic, (mtype, rate) in want.items():
            assert got[topic][0] == mtype
            assert abs(got[topic][1] - rate * seconds) <= 2, (topic, got[topic])
        conn = [c for c in rd.connections if c.topic == src.topic("thermal")]
        _, _, raw = next(rd.messages(connections=conn))
        msg = rd.deserialize(raw, conn[0].msgtype)
        assert msg.encoding == "mono16" and msg.height == FAST_REC["sensors.thermal.height"]
        kelvin = np.frombuffer(msg.data, "<u2") / src.thermal.counts_per_kelvin
        assert 250 < kelvin.mean() < 310
        conn = [c for c in rd.connections if c.topic == src.topic("depth")]
        _, _, raw = next(rd.messages(connections=conn))
        msg = rd.deserialize(raw, conn[0].msgtype)
        assert msg.encoding == "32FC1" and msg.header.frame_id == "camera"
        assert (msg.height, msg.width) == (FAST_REC["sensors.rgb.height"], FAST_REC["sensors.rgb.width"])
        metres = np.frombuffer(msg.data, "<f4")
        assert metres.max() > 0 and metres.min() >= 0


def test_tartandrive2_source_rotates_yaw_and_omits_thermal(tmp_path):
    from mammoth.data.sources import load_source

    src = load_source("tartandrive2")
    res = record_world(tmp_path / "td.bag", seed=3, biome="clear_trail", minutes=1.0 / 60, fmt="ros1",
                       source="tartandrive2", overrides=FAST_REC)
    with AnyReader([res.path]) as rd:
        topics = {c.topic for c in rd.connections}
        assert src.topic("odom") in topics and src.topic("rgb") in topics and "/thermal/image_raw" not in topics
        conn = [c for c in rd.connections if c.topic == src.topic("odom")]
        _, _, raw = next(rd.messages(connections=conn))
        q = rd.deserialize(raw, conn[0].msgtype).pose.pose.orientation
    yaw = np.arctan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2))
    from mammoth.sim.config import load_config
    from mammoth.sim.world import generate_world

    true_yaw = generate_world(3, cfg=load_config("clear_trail", FAST_REC)).start[2]
    err = (yaw + src.yaw_offset - true_yaw + np.pi) % (2 * np.pi) - np.pi
    assert abs(err) < 0.05


def test_bag_goes_through_the_data_pipeline(tmp_path):
    pre = pytest.importorskip("mammoth.data.preprocess")
    if not hasattr(pre, "preprocess_bags"):
        pytest.skip("preprocess_bags not available yet")
    res = record_world(tmp_path / "p.bag", seed=3, biome="clear_trail", minutes=8.0 / 60, fmt="ros1",
                       overrides=FAST_REC)
    out = pre.preprocess_bags([res.path], "sim", tmp_path / "ds", workers=1, progress=False)
    assert Path(out).exists() and any(Path(out).iterdir())
