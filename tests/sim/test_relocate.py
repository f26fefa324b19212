"""The operator's relocation after a collision: away from the hit obstacle, heading into free space."""

import numpy as np

from mammoth.sim.metrics import collision_sites, path_distance
from mammoth.sim.relocate import free_ray_length, relocation_pose
from mammoth.sim.sim import Simulator
from mammoth.sim.world import custom_world


def test_relocation_moves_away_from_the_hit_obstacle_with_a_free_heading(fast_cfg):
    cfg = fast_cfg()
    # a trunk just ahead of the robot and a wall of trunks behind it: backing straight off is not free
    trunks = [(1.0, 0.0, 0.25)] + [(-2.0, y, 0.2) for y in np.arange(-4.0, 4.1, 1.0)]
    w = custom_world(cfg, start=(0.4, 0, 0), trunks=trunks, half_extent=8)
    hit = np.array([0.75, 0.0])
    p = relocation_pose(w, cfg, np.array([0.4, 0.0]), hit)
    assert np.hypot(*(p[:2] - hit)) >= cfg.metrics.relocate_distance - 1e-6
    assert w.sample(w.clearance, p[:2]) > cfg.metrics.safe_pose_clearance
    to_hit = hit - p[:2]
    assert np.cos(p[2]) * to_hit[0] + np.sin(p[2]) * to_hit[1] <= 0  # not facing the obstacle it hit
    assert free_ray_length(w, cfg, p[:2], p[2], cfg.metrics.relocate_ray) >= 3.0  # into free space
    # a repeated reset at the same spot goes further
    p2 = relocation_pose(w, cfg, np.array([0.4, 0.0]), hit, repeat=1)
    assert np.hypot(*(p2[:2] - hit)) >= 2 * cfg.metrics.relocate_distance - 1e-6


def test_collision_relocation_in_the_simulator_is_an_intervention(fast_cfg):
    cfg = fast_cfg()
    w = custom_world(cfg, start=(-3, 0, 0), trunks=[(1.0, 0.0, 0.25)], half_extent=6.0)
    with Simulator(w, sensors=["odom"]) as s:
        s.set_command(0.8, 0.0)
        coll = []
        while not coll and s.t < 9.0:
            coll = [e for e in s.advance(0.1) if e.kind == "collision"]
        assert coll, "never hit the trunk"
        p = s.reset_to_safe_pose("collision")
        assert np.hypot(p[0] - 1.0, p[1]) - 0.25 >= cfg.metrics.relocate_distance - 0.5
        assert np.cos(p[2]) * (1.0 - p[0]) + np.sin(p[2]) * (0.0 - p[1]) <= 0
        s.set_command(0.8, 0.0)
        s.advance(2.0)
        summ = s.tracker.summary()
        assert summ["collisions"] == 1 and summ["UB_breakdown"]["collision_relocation"] == 1
        assert summ["interventions"] == 1 and summ["collision_sites"] == 1
        # the reset jump is not driving: about 2 s of driving at <= 0.8 m/s after it, plus the approach
        assert 0.5 < summ["distance_m"] < 0.8 * (s.tracker.autonomous_time + 0.5)
        assert s.tracker.path_breaks


def test_collision_sites_and_path_distance():
    assert collision_sites([], 1.5) == 0
    # three hits along one log (chained within 1.5 m) and one elsewhere
    assert collision_sites([(0, 0), (1.2, 0), (2.4, 0), (10, 10)], 1.5) == 2
    assert collision_sites([(0, 0), (2, 0)], 1.5) == 2
    path = [(0.0, 0.0, 0.0), (0.1, 0.5, 0.0), (0.2, 1.0, 0.0), (0.3, 1.3, 0.0), (0.4, 1.8, 0.0)]
    assert np.isclose(path_distance(path), 1.8)
    assert np.isclose(path_distance(path, breaks=[3]), 1.5)  # the step into index 3 was a (short) reset
