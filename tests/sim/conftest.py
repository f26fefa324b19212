"""Shared fixtures for the simulator tests: small, fast settings."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from mammoth.sim.config import load_config

#: small images / scans / worlds so every test runs in seconds on 2 CPU cores
FAST = {
    "world.half_extent": 10.0,
    "sensors.rgb.width": 64, "sensors.rgb.height": 48,
    "sensors.thermal.width": 64, "sensors.thermal.height": 48,
    "sensors.lidar.points_per_scan": 3000,
    "env.lidar_points": 1500,
    "env.imu_window": 50,
}


@pytest.fixture
def fast_cfg():
    def make(biome: str = "cluttered_forest", **extra):
        return load_config(biome, {**FAST, **extra})
    return make
