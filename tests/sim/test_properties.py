"""Property tests (hypothesis) for the LiDAR pattern and the metric tracker."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mammoth.sim.config import load_config
from mammoth.sim.metrics import MetricTracker
from mammoth.sim.sensors import Lidar
from mammoth.sim.world import custom_world

from .conftest import FAST

CFG = load_config("cluttered_forest", FAST)
WORLD = custom_world(CFG, half_extent=8.0)



@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 48000), skip=st.integers(0, 10**6))
def test_rosette_stays_inside_the_fov(n, skip):
    lid = Lidar.__new__(Lidar)
    lid.cfg, lid.n, lid._k = CFG, 24000, skip
    d = lid.pattern(n)
    assert d.shape == (n, 3) and np.allclose(np.linalg.norm(d, axis=1), 1.0)
    az = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    el = np.degrees(np.arcsin(d[:, 2]))
    assert np.all(np.abs(az) <= CFG.sensors.lidar.fov_h / 2 + 1e-6)
    assert np.all(np.abs(el) <= CFG.sensors.lidar.fov_v / 2 + 1e-6)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(-7, 7), st.floats(-7, 7)), min_size=2, max_size=60))
def test_smooth_ground_never_counts_ub(points):
    tr = MetricTracker(WORLD, CFG)
    for i, (x, y) in enumerate(points):
        assert tr.update(0.05 * i, 0.05, np.array([x, y]), 1.0, 0.8, 0.8) == []
    s = tr.summary()
    assert s["UB"] == 0 and s["collisions"] == 0 and np.isclose(s["autonomous_minutes"], 0.05 * len(points) / 60)
