"""The recording expert's ``reactive`` driver: steering from free rays inside the LiDAR's field of view."""

import numpy as np
import pytest

import mammoth.sim.expert as expert_module
from mammoth.sim.embedded import expert_goal_overrides
from mammoth.sim.expert import Expert
from mammoth.sim.sim import Simulator, reset_reason
from mammoth.sim.world import generate_world


def _reactive(fast_cfg, biome="leafy_no_trail", seed=3):
    cfg = fast_cfg(biome, **expert_goal_overrides("reactive"))
    sim = Simulator(generate_world(seed, cfg=cfg), cfg=cfg, sensors=["odom"])
    return sim, Expert(sim, seed=0)


def _rays(monkeypatch, sim, free_of_angle):
    """Replace the ray test with ``free_of_angle(angle to the robot's heading, degrees) -> free length``;
    returns the angles it was asked about."""
    seen = []

    def fake(world, cfg, xy, yaw, max_len, step=None, border=True):
        rel = float(np.rad2deg((yaw - sim.pose()[2] + np.pi) % (2 * np.pi) - np.pi))
        seen.append(rel)
        return min(float(free_of_angle(rel)), float(max_len))

    monkeypatch.setattr(expert_module, "free_ray_length", fake)
    return seen


def test_keeps_straight_while_straight_ahead_is_free(fast_cfg, monkeypatch):
    sim, expert = _reactive(fast_cfg)
    with sim:
        seen = _rays(monkeypatch, sim, lambda a: 100.0)
        assert expert.reactive_heading() == 0.0
        half = float(sim.cfg.sensors.lidar.fov_h) / 2
        assert max(abs(a) for a in seen) <= half + 1e-6  # it never looks outside the scanner's field of view
        assert min(seen) < -half + float(sim.cfg.expert.reactive.step_deg)  # and looks across all of it


def test_turns_by_the_smallest_free_angle_and_keeps_its_side(fast_cfg, monkeypatch):
    sim, expert = _reactive(fast_cfg)
    with sim:
        _rays(monkeypatch, sim, lambda a: 2.0 if abs(a) < 9.0 else 100.0)  # a trunk dead ahead
        first = np.rad2deg(expert.reactive_heading())
        assert abs(abs(first) - 10.0) < 1e-6  # the nearest free ray, on either side
        for _ in range(3):  # both sides are as free: it stays on the side it chose (no flip-flopping)
            assert np.rad2deg(expert.reactive_heading()) == pytest.approx(first)
        # only the other side is free now: it goes there, and that becomes its side
        _rays(monkeypatch, sim, lambda a: 100.0 if np.sign(a) == -np.sign(first) and abs(a) > 9.0 else 2.0)
        second = np.rad2deg(expert.reactive_heading())
        assert np.sign(second) == -np.sign(first)


@pytest.mark.parametrize("rule, sign", [("left", 1.0), ("right", -1.0)])
def test_a_fixed_side_rule_turns_to_that_side_whatever_it_did_before(fast_cfg, monkeypatch, rule, sign):
    cfg = fast_cfg("leafy_no_trail", **expert_goal_overrides("reactive"), **{"expert.reactive.side": rule})
    with Simulator(generate_world(3, cfg=cfg), cfg=cfg, sensors=["odom"]) as sim:
        expert = Expert(sim, seed=0)
        expert._side = -sign  # its last turn went the other way
        _rays(monkeypatch, sim, lambda a: 2.0 if abs(a) < 9.0 else 100.0)  # a trunk dead ahead, both sides free
        assert np.rad2deg(expert.reactive_heading()) == pytest.approx(10.0 * sign)
        # the other side much freer than the preferred one (by more than side_bonus): it goes there, and
        # its next tie still goes to the preferred side
        _rays(monkeypatch, sim, lambda a: 100.0 if np.sign(a) == -sign and abs(a) > 9.0 else 2.0)
        assert np.sign(expert.reactive_heading()) == -sign
        _rays(monkeypatch, sim, lambda a: 2.0 if abs(a) < 9.0 else 100.0)
        assert np.sign(expert.reactive_heading()) == sign
        _rays(monkeypatch, sim, lambda a: 0.3)  # nothing free: it turns on the spot to the preferred side
        assert expert.reactive_heading() == pytest.approx(sign * np.pi / 2)


def test_an_unknown_side_rule_is_refused(fast_cfg):
    cfg = fast_cfg("leafy_no_trail", **expert_goal_overrides("reactive"), **{"expert.reactive.side": "centre"})
    with Simulator(generate_world(3, cfg=cfg), cfg=cfg, sensors=["odom"]) as sim:
        with pytest.raises(ValueError, match="expert.reactive.side"):
            Expert(sim, seed=0).reactive_heading()


def test_the_left_driver_is_its_own_data_option():
    from mammoth.sim.embedded import embedded_key

    assert expert_goal_overrides("reactive_left")["expert.reactive.side"] == "left"
    assert embedded_key(2.0, 2, expert_goals="reactive_left") != embedded_key(2.0, 2, expert_goals="reactive")


def test_turns_on_the_spot_when_nothing_in_view_is_free(fast_cfg, monkeypatch):
    sim, expert = _reactive(fast_cfg)
    with sim:
        _rays(monkeypatch, sim, lambda a: 0.3)
        assert abs(expert.reactive_heading()) == pytest.approx(np.pi / 2)
        v, w = expert.act()
        assert v < 0.1 and abs(w) > 0.5  # the pure-pursuit controller turns in place


def test_the_reactive_driver_avoids_obstacles_in_a_forest(fast_cfg):
    """One simulated minute in a cluttered forest: it keeps driving, and it hits far less than driving
    straight through the same forest does."""
    def drive(driver_overrides, steer):
        cfg = fast_cfg("cluttered_forest", **driver_overrides)
        with Simulator(generate_world(7, cfg=cfg), cfg=cfg, sensors=["odom"]) as sim:
            expert = Expert(sim, seed=0)
            for _ in range(600):
                v, w = steer(expert)
                sim.set_command(v, w)
                if (r := reset_reason(sim.advance(0.1))) is not None:
                    sim.reset_to_safe_pose(r)
                    expert.replan()
            return sim.tracker.summary()

    reactive = drive(expert_goal_overrides("reactive"), lambda e: e.act())
    straight = drive({}, lambda e: (float(e.cfg.controller.speed), 0.0))
    assert reactive["distance_per_minute"] > 0.5 * straight["distance_per_minute"]
    assert reactive["collisions"] < straight["collisions"]
    assert reactive["collisions"] <= 1


def test_a_given_goal_is_still_driven_to_by_the_planner(fast_cfg):
    sim, _ = _reactive(fast_cfg)
    with sim:
        x, y, yaw = sim.pose()
        goal = np.array([x + 3.0 * np.cos(yaw), y + 3.0 * np.sin(yaw)])
        expert = Expert(sim, seed=0, goals=[goal])
        expert.act()
        np.testing.assert_allclose(expert.goal, goal)  # navigation to a goal is not the reactive driver's job


def test_unknown_driver_is_refused(fast_cfg):
    cfg = fast_cfg("leafy_no_trail", **{"expert.driver": "psychic"})
    with Simulator(generate_world(3, cfg=cfg), cfg=cfg, sensors=["odom"]) as sim, \
            pytest.raises(ValueError, match="expert.driver"):
        Expert(sim, seed=0)


def test_the_world_edge_blocks_a_ray_only_when_asked(fast_cfg):
    from mammoth.sim.relocate import free_ray_length

    cfg = fast_cfg("leafy_no_trail")
    world = generate_world(3, cfg=cfg)
    world.clearance[:] = 10.0
    world.ditch[:] = False
    near_edge = np.array([world.L - 2.0, 0.0])
    assert free_ray_length(world, cfg, near_edge, 0.0, 6.0) < 2.0  # stops 0.5 m inside the edge
    assert free_ray_length(world, cfg, near_edge, 0.0, 6.0, border=False) == 6.0
    assert free_ray_length(world, cfg, near_edge, np.pi, 6.0) == 6.0  # inwards nothing changes
