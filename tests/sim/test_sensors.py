import numpy as np
import pytest
from scipy.signal import welch

from mammoth.sim.sim import Simulator
from mammoth.sim.world import custom_world, generate_world


@pytest.fixture
def sim(fast_cfg):
    s = Simulator(generate_world(4, cfg=fast_cfg("cluttered_forest")),
                  sensors=["rgb", "thermal", "lidar", "imu", "odom", "depth"])
    yield s
    s.close()


def test_shapes_and_types(sim):
    rgb, th, depth = sim.read("rgb"), sim.read("thermal"), sim.read("depth")
    assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8 and rgb.std() > 5
    assert th.shape == (48, 64) and th.dtype == np.uint16
    kelvin = th / 100.0
    assert 240 < kelvin.min() and kelvin.max() < 320 and kelvin.std() > 0.5
    assert depth.shape == (48, 64) and depth.dtype == np.float32 and depth.max() > 0
    acc, gyr, q = sim.read("imu")
    assert acc.shape == gyr.shape == (3,) and q.shape == (4,)
    odo = sim.read("odom")
    assert set(odo) == {"position", "orientation_xyzw", "linear_velocity", "angular_velocity"}


def test_rates(sim):
    counts: dict[str, int] = {}
    sim.advance(2.0, callback=lambda m, t, d: counts.__setitem__(m, counts.get(m, 0) + 1),
                sample=["rgb", "thermal", "lidar", "imu", "odom"])
    c = sim.cfg.sensors
    for m in ("rgb", "thermal", "lidar", "imu", "odom"):
        assert abs(counts[m] - 2.0 * c[m].rate) <= 1, (m, counts[m])
    assert 100 <= c.imu.rate <= 200


def test_lidar_fov_range_and_count(sim):
    lc = sim.cfg.sensors.lidar
    pc = sim.read("lidar")
    assert pc.dtype == np.float32 and pc.ndim == 2 and pc.shape[1] == 4
    assert 0.5 * lc.points_per_scan < len(pc) <= min(lc.points_per_scan, 48000)
    r = np.linalg.norm(pc[:, :3], axis=1)
    assert r.max() <= lc.max_range + 0.1 and r.min() >= lc.min_range - 0.1
    az = np.degrees(np.arctan2(pc[:, 1], pc[:, 0]))
    el = np.degrees(np.arcsin(pc[:, 2] / r))
    assert np.abs(az).max() <= lc.fov_h / 2 + 0.5
    assert np.abs(el).max() <= lc.fov_v / 2 + 0.5
    assert np.abs(az).max() > lc.fov_h / 2 - 3 and np.abs(el).max() > lc.fov_v / 2 - 3  # fills the FOV
    assert 0 <= pc[:, 3].min() and pc[:, 3].max() <= 255 and pc[:, 3].std() > 1
    # non-repetitive: the next scan samples other directions
    d1 = sim.lidar.pattern(500)
    d2 = sim.lidar.pattern(500)
    assert not np.allclose(d1, d2)


def test_lidar_point_limit(fast_cfg):
    cfg = fast_cfg()
    with pytest.raises(ValueError):
        Simulator(generate_world(1, cfg=cfg), sensors=["lidar"], lidar_points=48001)


def test_imu_at_rest_sees_gravity(fast_cfg):
    w = custom_world(fast_cfg(), start=(0, 0, 0), half_extent=6.0)
    with Simulator(w, sensors=["imu", "odom"]) as s:
        s.advance(0.5)
        acc = np.mean([s.read("imu")[0] for _ in range(20)], axis=0)
    assert abs(acc[2] - 9.81) < 0.3 and np.abs(acc[:2]).max() < 0.3


def _band_power(acc_z: np.ndarray, fs: float) -> float:
    f, p = welch(acc_z - acc_z.mean(), fs=fs, nperseg=256)
    band = (f >= 1) & (f <= 30)
    return float(np.trapezoid(p[band], f[band]))


def test_rough_patch_shakes_more_than_trail(fast_cfg):
    cfg = fast_cfg("clear_trail")
    w = custom_world(cfg, start=(-7, 0, 0), trail=np.array([(-9, 0), (9, 0)]), rough_patches=[(0, 5, 3.5)],
                     half_extent=10.0)
    powers = {}
    for name, y in (("trail", 0.0), ("rough", 5.0)):
        with Simulator(w, sensors=["imu", "odom"]) as s:
            s.reset(np.array([-3.0, y, 0.0]))
            s.set_command(0.8, 0.0)
            s.advance(0.5)
            az = []
            s.advance(4.0, callback=lambda m, t, d, az=az: az.append(d[0][2]), sample=["imu"])
            powers[name] = _band_power(np.array(az), float(cfg.sensors.imu.rate))
    assert powers["rough"] > 5 * powers["trail"], powers


def test_thinnest_trunk_at_ten_metres_gets_many_returns(fast_cfg):
    """The rosette's returns are densest at the FOV centre, so even the thinnest trunk straight ahead at
    10 m takes a few percent of the scan (measured in world 3 of the test split: 250-310 of ~5,000 returns
    of a 6,000-ray scan at 10 m, 340-410 at 7.5 m). Day collisions with small trunks are therefore not a
    LiDAR blind spot."""
    cfg = fast_cfg()
    r_min = float(cfg.world.obstacles.trunks.radius[0])
    w = custom_world(cfg, trunks=[(10.0, 0.0, r_min)])
    s = Simulator(w, cfg=cfg, sensors=["lidar"], lidar_points=6000)
    try:
        pc = s.read("lidar")
        R = s.data.site_xmat[s.lidar.site].reshape(3, 3)
        world_xyz = s.data.site_xpos[s.lidar.site] + pc[:, :3] @ R.T
    finally:
        s.close()
    on_trunk = np.hypot(world_xyz[:, 0] - 10.0, world_xyz[:, 1]) < r_min + 0.08
    assert on_trunk.sum() >= 0.02 * len(pc), (int(on_trunk.sum()), len(pc))
