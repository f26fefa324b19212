"""The recording expert's ``ahead`` goal mode: goals straight ahead, turned only where ahead is blocked."""

import numpy as np

from mammoth.sim.expert import Expert
from mammoth.sim.sim import Simulator
from mammoth.sim.world import generate_world


def _ahead_expert(fast_cfg):
    cfg = fast_cfg("leafy_no_trail", **{"expert.goal_mode": "ahead"})
    world = generate_world(3, cfg=cfg)
    assert not world.has_trail
    sim = Simulator(world, cfg=cfg, sensors=["odom"])
    return sim, Expert(sim, seed=0)


def _bearing(sim, goal):
    x, y, yaw = sim.pose()
    return (np.arctan2(goal[1] - y, goal[0] - x) - yaw + np.pi) % (2 * np.pi) - np.pi, np.hypot(goal[0] - x, goal[1] - y)


def test_ahead_goal_lies_along_the_heading_when_free(fast_cfg):
    sim, expert = _ahead_expert(fast_cfg)
    with sim:
        expert.planner.blocked[:] = False
        goal = expert.ahead_goal()
        bearing, dist = _bearing(sim, goal)
        assert abs(bearing) < 1e-6
        assert abs(dist - float(sim.cfg.expert.ahead_distance)) < 1e-9
        bearing, _ = _bearing(sim, expert.next_goal())  # next_goal picks by the same mode, not a random goal
        assert abs(bearing) < 1e-6


def test_ahead_goal_turns_by_the_smallest_free_angle(fast_cfg):
    sim, expert = _ahead_expert(fast_cfg)
    with sim:
        planner = expert.planner
        x, y, yaw = sim.pose()
        d = float(sim.cfg.expert.ahead_distance)
        step = np.deg2rad(float(sim.cfg.expert.ahead_turn_step_deg))
        planner.blocked[:] = True
        for turn in (3 * step, -5 * step):  # free only 45 deg left and 75 deg right: the smaller turn wins
            g = np.array([x + d * np.cos(yaw + turn), y + d * np.sin(yaw + turn)])
            planner.blocked.ravel()[planner.cell(g)] = False
        bearing, _ = _bearing(sim, expert.ahead_goal())
        assert abs(bearing - 3 * step) < 1e-6


def test_ahead_expert_moves_its_goal_on_half_way(fast_cfg):
    sim, expert = _ahead_expert(fast_cfg)
    with sim:
        expert.act()
        first = expert.goal.copy()
        half = float(sim.cfg.expert.ahead_distance) / 2
        for _ in range(400):  # 40 s at 10 Hz
            sim.set_command(*expert.act())
            sim.advance(0.1)
            if not np.allclose(expert.goal, first):
                break
        else:
            raise AssertionError("the ahead goal never moved on")
        assert half - 0.5 < np.hypot(*(sim.pose()[:2] - first)) < half  # not at goal_radius


def test_a_given_goal_is_driven_to_not_moved_on_half_way(fast_cfg):
    cfg = fast_cfg("leafy_no_trail", **{"expert.goal_mode": "ahead"})
    sim = Simulator(generate_world(3, cfg=cfg), cfg=cfg, sensors=["odom"])
    with sim:
        x, y, yaw = sim.pose()
        given = np.array([x + 3.0 * np.cos(yaw), y + 3.0 * np.sin(yaw)])  # nearer than ahead_distance / 2
        expert = Expert(sim, seed=0, goals=[given])
        expert.act()
        sim.set_command(*expert.act())
        sim.advance(0.1)
        expert.act()
        np.testing.assert_allclose(expert.goal, given)  # a navigation goal counts only within goal_radius


def _turn(sim, yaw_offset):
    """Rotate the robot in place by ``yaw_offset`` (what a DART burst's yaw-rate offset does)."""
    x, y, yaw = sim.pose()
    sim.reset(np.array([x, y, yaw + yaw_offset]), settle=0.0)


def test_ahead_expert_re_aims_after_a_perturbation_only_when_asked(fast_cfg):
    for reaim in (True, False):
        cfg = fast_cfg("leafy_no_trail", **{"expert.goal_mode": "ahead", "expert.ahead_reaim": reaim})
        sim = Simulator(generate_world(3, cfg=cfg), cfg=cfg, sensors=["odom"])
        with sim:
            expert = Expert(sim, seed=0)
            expert.planner.blocked[:] = False
            expert.act()
            before = expert.goal.copy()
            _turn(sim, np.deg2rad(60.0))
            expert.perturbed()
            bearing, _ = _bearing(sim, expert.goal)
            if reaim:  # the new goal lies along the heading the burst left, not back towards the old one
                assert abs(bearing) < 1e-6
            else:
                np.testing.assert_allclose(expert.goal, before)
                assert abs(bearing + np.deg2rad(60.0)) < 0.05


def test_clearance_side_turns_towards_the_longer_free_ray(fast_cfg):
    for free_side in (1.0, -1.0):
        cfg = fast_cfg("leafy_no_trail", **{"expert.goal_mode": "ahead", "expert.ahead_side": "clearance"})
        world = generate_world(3, cfg=cfg)
        sim = Simulator(world, cfg=cfg, sensors=["odom"])
        with sim:
            x, y, yaw = sim.pose()
            d = float(cfg.expert.ahead_distance)
            step = np.deg2rad(float(cfg.expert.ahead_turn_step_deg))
            # open ground, except the goal straight ahead and the other side's ray beyond 2 m
            world.clearance[:] = 10.0
            world.ditch[:] = False
            ahead = np.array([x + d * np.cos(yaw), y + d * np.sin(yaw)])
            h = yaw - free_side * step
            ray = np.array([[x + s * np.cos(h), y + s * np.sin(h)] for s in np.arange(2.0, d + 0.01, world.res)])
            for xy in np.vstack([ahead[None], ray]):
                world.clearance[world.to_index(xy)] = 0.0
            expert = Expert(sim, seed=0)  # its planner's blocked grid comes from this clearance map
            for _ in range(5):  # not a coin flip: the same side every time
                bearing, _ = _bearing(sim, expert.ahead_goal())
                assert abs(bearing - free_side * step) < 1e-6


def test_unknown_ahead_side_is_refused(fast_cfg):
    import pytest

    cfg = fast_cfg("leafy_no_trail", **{"expert.goal_mode": "ahead", "expert.ahead_side": "lucky"})
    sim = Simulator(generate_world(3, cfg=cfg), cfg=cfg, sensors=["odom"])
    with sim, pytest.raises(ValueError, match="ahead_side"):
        Expert(sim, seed=0).ahead_goal()


def test_shortcut_straightens_grid_paths_in_the_open_but_not_through_obstacles(fast_cfg):
    cfg = fast_cfg("leafy_no_trail", **{"expert.shortcut": True})
    sim = Simulator(generate_world(3, cfg=cfg), cfg=cfg, sensors=["odom"])
    with sim:
        planner = Expert(sim, seed=0).planner
        # open ground at a bearing no 8-connected grid path follows: the shortcut is one straight segment
        planner.cost[:] = 1.0
        planner.graph = planner._graph()
        planner._goal_cache.clear()
        start, goal = np.array([0.0, 0.0]), np.array([6.0, 2.4])
        path = planner.plan(start, goal)
        line = np.cross(goal - start, path - start) / np.linalg.norm(goal - start)
        assert np.abs(line).max() < 0.25          # within a grid cell of the straight line
        # a wall across the straight line: the shortcut may not cut through it
        wall = (np.abs(np.arange(planner.n) * planner.res - planner.world.L - 3.0) < 0.3)
        rows = np.abs(np.arange(planner.n) * planner.res - planner.world.L - 1.0) < 2.0
        planner.cost[np.ix_(rows, wall)] = np.inf
        around = np.array([[0.0, 0.0], [1.5, 0.0], [2.5, 3.5], [3.5, 3.5], [4.5, 2.4], [6.0, 2.4]])
        assert np.isfinite([planner.segment_cost(a, b) for a, b in zip(around[:-1], around[1:])]).all()
        dense = np.concatenate([np.linspace(a, b, 8, endpoint=False) for a, b in zip(around[:-1], around[1:])]
                               + [around[-1:]])
        cut = planner.shortcut(dense)
        assert len(cut) < len(dense)               # it did straighten something
        assert np.isfinite([planner.segment_cost(a, b) for a, b in zip(cut[:-1], cut[1:])]).all()
        np.testing.assert_allclose(cut[[0, -1]], dense[[0, -1]])
