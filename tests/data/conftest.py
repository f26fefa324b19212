"""Shared fixtures: synthetic bags written with mammoth's BagWriter (real ROS message types)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from drive_schedule import ticks, write_straight_odometry

from mammoth.data.bags.writer import BagWriter
from mammoth.data.sources import SourceConfig, parse_source

TOPICS = {
    "rgb": "/camera/rgb/image_raw",
    "thermal": "/thermal/image_raw",
    "lidar": "/livox/lidar",
    "imu": "/imu/data",
    "odom": "/odom",
    "depth": None,
}


@dataclass
class BagSpec:
    """What a synthetic bag contains. The robot drives straight along its heading at ``speed``."""

    duration_s: float = 6.0
    t0_s: float = 1000.0
    speed: float = 1.0
    heading: float = 0.0           # world yaw of the motion direction
    odom_yaw: float | None = None  # yaw written into the odometry quaternion (default: heading)
    odom_hz: float = 20.0
    imu_hz: float = 200.0
    cam_hz: float = 10.0
    lidar_hz: float = 10.0
    image_hw: tuple[int, int] = (24, 32)
    n_points: int = 200
    rgb: str | None = "rgb8"       # Image encoding, "jpeg"/"png" for CompressedImage, None = no topic
    thermal: str | None = "mono16"
    lidar: str | None = "xyzi"     # "xyzi", "livox_xyzrtl", "custom" (Livox CustomMsg), None
    imu: bool = True
    vib_hz: float = 10.0           # vertical vibration frequency and amplitude (m/s^2)
    vib_amp: float = 1.0
    extra: Callable[[BagWriter, float], None] | None = None  # hook per odometry tick
    topics: dict = field(default_factory=lambda: dict(TOPICS))


def write_bag(path: Path, fmt: str = "ros1", compression: str | None = None, spec: BagSpec | None = None) -> Path:
    """Write a synthetic drive into ``path`` and return it."""
    spec = spec or BagSpec()
    rng = np.random.default_rng(0)
    t = spec.topics
    h, w = spec.image_hw
    yaw_q = spec.heading if spec.odom_yaw is None else spec.odom_yaw
    quat = (0.0, 0.0, math.sin(yaw_q / 2), math.cos(yaw_q / 2))
    t0, dur = spec.t0_s, spec.duration_s
    events = ticks(t0, dur, spec.odom_hz, "odom")
    if spec.imu:
        events += ticks(t0, dur, spec.imu_hz, "imu")
    if spec.rgb:
        events += ticks(t0, dur, spec.cam_hz, "rgb")
    if spec.thermal:
        events += ticks(t0, dur, spec.cam_hz, "thermal", offset=0.01, closed=False)
    if spec.lidar:
        events += ticks(t0, dur, spec.lidar_hz, "lidar", offset=0.02, closed=False)
    events.sort()
    pts = np.column_stack([rng.uniform(0.5, 20, spec.n_points), rng.uniform(-10, 10, spec.n_points),
                           rng.uniform(-1, 2, spec.n_points), rng.uniform(0, 100, spec.n_points)]).astype(np.float32)
    with BagWriter(path, fmt, compression) as bw:
        for ts, kind in events:
            ns = round(ts * 1e9)
            rel = ts - spec.t0_s
            if kind == "odom":
                write_straight_odometry(bw, t["odom"], ns, rel, spec.heading, spec.speed, quat)
                if spec.extra:
                    spec.extra(bw, ts)
            elif kind == "imu":
                az = 9.81 + spec.vib_amp * math.sin(2 * math.pi * spec.vib_hz * rel)
                bw.write_imu(t["imu"], ns, (0.0, 0.0, az), (0.0, 0.0, 0.0))
            elif kind == "rgb":
                img = np.full((h, w, 3), int(rel * 10) % 256, np.uint8)
                img[:, :, 1] = 100
                if spec.rgb in ("jpeg", "png"):
                    bw.write_compressed_image(t["rgb"], ns, img, spec.rgb)
                else:
                    arr = img if spec.rgb in ("rgb8", "bgr8") else img[:, :, 0]
                    bw.write_image(t["rgb"], ns, arr, spec.rgb)
            elif kind == "thermal":
                if spec.thermal == "png16":  # 16-bit PNG CompressedImage (radiometric LWIR)
                    bw.write_compressed_image(t["thermal"], ns, np.full((h, w), 29315, np.uint16), "png")
                elif spec.thermal == "mono16":
                    bw.write_image(t["thermal"], ns, np.full((h, w), 29315, np.uint16), "mono16")  # 293.15 K
                else:
                    bw.write_image(t["thermal"], ns, np.full((h, w), 128, np.uint8), "mono8")
            elif kind == "lidar":
                if spec.lidar == "custom":
                    bw.write_livox_custom(t["lidar"], ns, pts)
                else:
                    bw.write_pointcloud(t["lidar"], ns, pts, layout=spec.lidar)
    return path


@pytest.fixture(scope="session")
def test_source() -> SourceConfig:
    """Topic map matching the synthetic bags."""
    return parse_source({"name": "testbot", "topics": dict(TOPICS), "yaw_offset": 0.0, "imu_vertical_axis": "z",
                         "thermal": {"min_kelvin": 273.15, "max_kelvin": 313.15}}, where="<test source>")


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory: pytest.TempPathFactory, test_source: SourceConfig) -> Path:
    """A small preprocessed dataset of two bags (ROS1 and MCAP), shared by loader tests."""
    from mammoth.data.preprocess import preprocess_bags

    root = tmp_path_factory.mktemp("ds")
    b1 = write_bag(root / "a.bag", "ros1", spec=BagSpec(duration_s=12.0))
    b2 = write_bag(root / "b.mcap", "mcap", spec=BagSpec(duration_s=12.0, heading=1.0, vib_amp=3.0))
    return preprocess_bags([b1, b2], test_source, root / "dataset", workers=1, progress=False)
