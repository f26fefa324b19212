import numpy as np

from mammoth.sim.sim import Simulator
from mammoth.sim.world import custom_world, generate_world


def test_straight_drive_into_trunk_is_one_collision(fast_cfg):
    w = custom_world(fast_cfg(), start=(-3, 0, 0), trunks=[(1.0, 0.0, 0.25)], half_extent=6.0)
    with Simulator(w, sensors=["imu", "odom"]) as s:
        s.set_command(0.8, 0.0)
        events = s.advance(9.0)  # keeps pushing against the trunk for several seconds
        coll = [e for e in events if e.kind == "collision"]
        assert len(coll) == 1, events
        assert coll[0].detail == "trunk"
        assert 3.0 < coll[0].t < 7.0
        assert s.tracker.count("collision") == 1
        touching = s.contacts()
        assert touching and touching[0]["kind"] == "trunk" and touching[0]["normal_force"] > 0
        # the reset goes back to a safe pose, away from the trunk
        p = s.reset_to_safe_pose()
        assert w.sample(w.clearance, p[:2]) > 0.7
        assert not s.in_obstacle_contact()[0]


def test_no_collision_when_driving_past(fast_cfg):
    w = custom_world(fast_cfg(), start=(-3, 0, 0), trunks=[(1.0, 1.5, 0.25)], half_extent=6.0)
    with Simulator(w, sensors=["odom"]) as s:
        s.set_command(0.8, 0.0)
        assert not [e for e in s.advance(6.0) if e.kind == "collision"]


def test_night_rgb_darker_thermal_unchanged(fast_cfg):
    cfg = fast_cfg("clear_trail")
    w = generate_world(2, cfg=cfg)
    imgs = {}
    for night in (False, True):
        with Simulator(w, night=night, sensors=["rgb", "thermal", "odom"], seed=1) as s:
            s.advance(0.3)
            imgs[night] = (s.read("rgb").astype(float), s.read("thermal"))
    day_rgb, day_th = imgs[False]
    night_rgb, night_th = imgs[True]
    assert night_rgb.mean() < 0.35 * day_rgb.mean()
    assert np.array_equal(day_th, night_th)


def test_day_night_switch_mid_run(fast_cfg):
    with Simulator(generate_world(2, cfg=fast_cfg()), sensors=["rgb", "odom"]) as s:
        day = s.read("rgb").mean()
        s.set_night(True)
        night = s.read("rgb").mean()
        s.set_night(False)
        assert night < 0.35 * day and abs(s.read("rgb").mean() - day) < 1.0
