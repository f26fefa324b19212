"""The ROS 2 node's logic with fake rclpy-like message objects (rclpy itself is not installed here)."""

from __future__ import annotations

import array
import math
from types import SimpleNamespace as NS

import numpy as np

from mammoth.navigation.navigator import Navigator
from mammoth.navigation.ros2_node import NodeLogic, to_path_msg, trajectory_poses


def _header(t: float):
    return NS(stamp=NS(sec=int(t), nanosec=int(round((t % 1) * 1e9))), frame_id="x")


def image_msg(t: float, arr: np.ndarray, encoding: str):
    h, w = arr.shape[:2]
    data = array.array("B", np.ascontiguousarray(arr).view(np.uint8).tobytes())  # rclpy uses array.array
    return NS(header=_header(t), height=h, width=w, encoding=encoding, is_bigendian=0, step=len(data) // h, data=data)


def cloud_msg(t: float, pts: np.ndarray):
    fields = [NS(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate(("x", "y", "z", "intensity"))]
    data = array.array("B", pts.astype(np.float32).tobytes())
    return NS(header=_header(t), height=1, width=len(pts), fields=fields, is_bigendian=False, point_step=16,
              row_step=16 * len(pts), data=data, is_dense=True)


def odom_msg(t: float, v: float):
    vec = lambda x, y, z: NS(x=x, y=y, z=z)
    return NS(header=_header(t), pose=NS(pose=NS(position=vec(0, 0, 0), orientation=NS(x=0, y=0, z=0, w=1))),
              twist=NS(twist=NS(linear=vec(v, 0, 0), angular=vec(0, 0, 0))))


class _Msg(NS):
    def __init__(self):
        super().__init__(header=NS(frame_id="", stamp=None), poses=[], pose=NS(position=NS(), orientation=NS()))


def test_node_logic_end_to_end(policy, nav_cfg):
    logic = NodeLogic(Navigator(policy, nav_cfg), nav_cfg)
    rng = np.random.default_rng(0)
    for i in range(3):
        t = 100.0 + 0.5 * i
        assert logic.on_message("rgb", image_msg(t, rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), "rgb8"), "Image") == "ok"
        assert logic.on_message("thermal", image_msg(t, rng.integers(26000, 30000, (24, 32)).astype("<u2"), "mono16"), "Image") == "ok"
        pts = np.stack([rng.uniform(1, 20, 500), rng.uniform(-9, 9, 500), rng.uniform(-1, 1, 500), rng.uniform(0, 1, 500)], 1)
        assert logic.on_message("lidar", cloud_msg(t, pts), "PointCloud2") == "ok"
        assert logic.on_message("odom", odom_msg(t, 0.8), "Odometry") == "ok"
        spec = logic.on_timer(t + 0.05)
        assert not spec.safe_stop and len(spec.poses) == 8 and spec.frame_id == nav_cfg.ros2.frame_id
    assert logic.last.mask == {"rgb": True, "thermal": True, "lidar": True, "velocity": True}
    assert logic.on_message("goal", image_msg(t, np.zeros((30, 30, 3), np.uint8), "rgb8"), "Image") == "ok"
    assert logic.on_timer(t + 0.1).poses and logic.last.distance is not None
    # a corrupt message is counted, not raised
    bad = image_msg(t, np.zeros((4, 4, 3), np.uint8), "rgb8")
    bad.encoding = "weird"
    assert logic.on_message("rgb", bad, "Image") == "decode-error" and logic.decode_errors == 1
    # sensors silent for 10 s -> safe stop path at the origin
    spec = logic.on_timer(t + 10.0)
    assert spec.safe_stop and all(p.x == 0 and p.y == 0 for p in spec.poses)
    msg = to_path_msg(spec, _Msg, _Msg, lambda s: ("stamp", s))
    assert len(msg.poses) == 8 and msg.header.frame_id == spec.frame_id and msg.header.stamp == ("stamp", spec.stamp)


def test_trajectory_poses_heading():
    out = NS(chosen=np.array([[1.0, 0.0], [1.0, 1.0], [1.0, 1.0]], np.float32))
    poses = trajectory_poses(out)
    assert [round(p.yaw, 6) for p in poses] == [0.0, round(math.pi / 2, 6), round(math.pi / 2, 6)]
