"""A configurable "researcher's own robot" bag for the issue-15 tests (real ROS message types via BagWriter).

Unlike ``conftest.write_bag`` (the simulator-like robot), this one can mount the IMU with any axis up,
write odometry whose yaw is off the direction of travel, mount the LiDAR sideways (with or without a
``/tf_static``), record depth as image_transport's ``compressedDepth`` and add header-less topics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from drive_schedule import ticks, write_straight_odometry

from mammoth.data.bags.checks import rpy_matrix
from mammoth.data.bags.writer import BagWriter

G = 9.80665
ROBOT_TOPICS = {
    "rgb": "/front/color/image_raw",
    "thermal": "/boson/thermal/image_raw",
    "lidar": "/os1/points",
    "imu": "/imu/data_raw",
    "odom": "/wheel/odometry",
    "depth": "/front/depth/image_rect/compressedDepth",
}


@dataclass
class RobotSpec:
    """What the bag holds. The robot drives straight along world yaw ``heading`` at ``speed``."""

    duration_s: float = 8.0
    t0_s: float = 2000.0
    speed: float = 1.0
    heading: float = 0.4
    yaw_error: float = 0.0          # added to the yaw written into the odometry (pi = reversed heading)
    imu_up: str = "z"               # IMU axis that points up: x, y, z, -x, -y, -z
    imu_hz: float = 200.0
    vib_hz: float = 10.0
    vib_amp: float = 1.0
    lidar_yaw: float | None = 0.0   # LiDAR mounting yaw (rad) on the base; None = no LiDAR
    tf_static: bool = False         # record the LiDAR mounting on /tf_static
    depth: str | None = None        # "16UC1" / "32FC1" compressedDepth, None = no depth topic
    rgb: str = "rgb8"               # Image encoding or "jpeg"
    thermal: bool = True
    tf_dynamic: bool = False        # a header-less /tf (odom -> base_link) at the odometry rate
    n_points: int = 300
    chunk_bytes: int | None = None


LIDAR_MOUNT = (0.2, 0.0, 0.5)   # translation of the LiDAR on the base (m)


def base_points(n: int, seed: int = 0) -> np.ndarray:
    """Points ahead of and slightly right of the robot, in the base frame (x forward, y left)."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(1.0, 20.0, n), rng.uniform(-6.0, 1.0, n), rng.uniform(-0.5, 1.0, n),
                            rng.uniform(0, 100, n)]).astype(np.float32)


def to_sensor(points: np.ndarray, yaw: float) -> np.ndarray:
    """Base-frame points expressed in a LiDAR frame mounted with ``yaw`` at LIDAR_MOUNT."""
    rot = rpy_matrix(0.0, 0.0, yaw)
    out = points.copy()
    out[:, :3] = ((points[:, :3] - np.asarray(LIDAR_MOUNT, np.float32)) @ rot).astype(np.float32)  # R^T (p - t)
    return out


def _imu_vector(up: str, vertical: float, side: float) -> tuple[float, float, float]:
    vec = [side, 0.5 * side, side]
    i = "xyz".index(up[-1])
    vec[i] = -vertical if up.startswith("-") else vertical
    return vec[0], vec[1], vec[2]


def write_robot_bag(path: Path, spec: RobotSpec | None = None, fmt: str = "ros1") -> Path:
    """Write the drive described by ``spec`` into ``path``."""
    spec = spec or RobotSpec()
    t = ROBOT_TOPICS
    rng = np.random.default_rng(1)
    pts_sensor = to_sensor(base_points(spec.n_points), spec.lidar_yaw) if spec.lidar_yaw is not None else None
    yaw_q = spec.heading + spec.yaw_error
    quat = (0.0, 0.0, math.sin(yaw_q / 2), math.cos(yaw_q / 2))
    events = ticks(spec.t0_s, spec.duration_s, 20.0, "odom") + ticks(spec.t0_s, spec.duration_s, spec.imu_hz, "imu")
    events += ticks(spec.t0_s, spec.duration_s, 10.0, "cam")
    if pts_sensor is not None:
        events += ticks(spec.t0_s, spec.duration_s, 10.0, "lidar", offset=0.02, closed=False)
    events.sort()
    with BagWriter(path, fmt, chunk_bytes=spec.chunk_bytes) as bw:  # type: ignore[arg-type]
        if spec.tf_static and spec.lidar_yaw is not None:
            q = (0.0, 0.0, math.sin(spec.lidar_yaw / 2), math.cos(spec.lidar_yaw / 2))
            bw.write_tf_static(round(spec.t0_s * 1e9), [("base_link", "os_sensor", LIDAR_MOUNT, q)])
        for ts, kind in events:
            ns = round(ts * 1e9)
            rel = ts - spec.t0_s
            if kind == "odom":
                pos = write_straight_odometry(bw, t["odom"], ns, rel, spec.heading, spec.speed, quat)
                if spec.tf_dynamic:
                    tr = bw.make("geometry_msgs/msg/TransformStamped", header=bw.header("/tf", ns, "odom"),
                                 child_frame_id="base_link",
                                 transform=bw.make("geometry_msgs/msg/Transform", translation=bw._vec3(pos),
                                                   rotation=bw._quat(quat)))
                    bw.write_message("/tf", "tf2_msgs/msg/TFMessage",
                                     bw.make("tf2_msgs/msg/TFMessage", transforms=[tr]), ns)
            elif kind == "imu":
                vertical = G + spec.vib_amp * math.sin(2 * math.pi * spec.vib_hz * rel)
                bw.write_imu(t["imu"], ns, _imu_vector(spec.imu_up, vertical, float(rng.normal(0, 0.05))),
                             (0.0, 0.0, 0.0))
            elif kind == "cam":
                img = np.full((24, 32, 3), int(rel * 10) % 256, np.uint8)
                img[:, :, 1] = 90
                if spec.rgb == "jpeg":
                    bw.write_compressed_image(t["rgb"], ns, img, "jpeg")
                else:
                    bw.write_image(t["rgb"], ns, img, spec.rgb)
                if spec.thermal:
                    bw.write_image(t["thermal"], ns + 5_000_000, np.full((24, 32), 29815, np.uint16), "mono16")
                if spec.depth:
                    depth = np.tile(np.linspace(0.5, 8.0, 32, dtype=np.float32), (24, 1))
                    depth[0, 0] = 0.0  # no return
                    if spec.depth == "16UC1":
                        bw.write_compressed_depth(t["depth"], ns, (depth * 1000).astype(np.uint16), "16UC1")
                    else:
                        bw.write_compressed_depth(t["depth"], ns, depth, "32FC1", depth_max=10.0)
            elif kind == "lidar":
                assert pts_sensor is not None
                bw.write_pointcloud(t["lidar"], ns, pts_sensor, frame_id="os_sensor")
    return path


def robot_source(**overrides: object) -> dict:
    """A topic map for the robot bag (as a mapping for parse_source), no axis or extrinsic given."""
    data: dict = {"name": "fieldbot", "topics": dict(ROBOT_TOPICS), "yaw_offset": 0.0,
                  "thermal": {"min_kelvin": 273.15, "max_kelvin": 313.15}}
    data.update(overrides)
    return data
