"""Topological navigation in a simulator test world: a route recorded by the expert becomes a TopoMap; a
robot localising with (pose-based) distances and steering to the planner's subgoal reaches the goal; the
Navigator consumes the simulator's observations on the way."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from mammoth.navigation.navigator import Navigator
from mammoth.navigation.topomap import TopoMap, TopoPlanner

FAST = {"world.half_extent": 10.0, "sensors.rgb.width": 64, "sensors.rgb.height": 48, "sensors.thermal.width": 64,
        "sensors.thermal.height": 48, "sensors.lidar.points_per_scan": 3000, "env.lidar_points": 1500,
        "env.imu_window": 50, "env.route_max_seconds": 25.0}


@pytest.mark.parametrize("localiser", ["argmin", "filter"])
def test_follow_recorded_route_in_sim(policy, nav_cfg, localiser):
    from mammoth.sim.env import OffRoadEnv

    env = OffRoadEnv(biome="clear_trail", world_seed=3, task="nav", overrides=FAST)
    try:
        obs, info = env.reset(seed=0)
        topo = TopoMap.from_route(env.route)
        assert len(topo) >= 3
        planner = TopoPlanner.from_config(topo, {**dict(nav_cfg["topomap"]), "localiser": localiser})
        assert (planner.node_filter is not None) == (localiser == "filter")
        spacing = float(np.median(np.linalg.norm(np.diff(topo.poses[:, :2], axis=0), axis=1)))
        nav = Navigator(policy, nav_cfg)
        plan = None
        for k in range(400):
            pose = obs["pose"]
            # distance "in samples" from the current pose to every node (a stand-in for the trained head)
            plan = planner.step(lambda w, pose=pose: 4.0 * np.linalg.norm(topo.poses[w, :2] - pose[:2], axis=1) / spacing)
            if plan.reached:
                break
            if k % 10 == 0:  # the runtime accepts the simulator's observations as they are
                t = 0.25 * k
                for m in ("rgb", "thermal", "lidar"):
                    nav.observe(m, t, obs[m])
                nav.observe("velocity", t, float(obs["velocity"][0]))
                out = nav.step(t)
                assert not out.safe_stop and np.isfinite(out.trajectories).all()
            target = topo.poses[min(plan.subgoal + 1, topo.goal_index), :2]
            heading = np.arctan2(*(target - pose[:2])[::-1]) - pose[2]
            heading = (heading + np.pi) % (2 * np.pi) - np.pi
            obs, _r, term, trunc, _info = env.step(np.array([0.8, 1.5 * heading], np.float32))
            if term or trunc:  # the env ends the episode at its goal: localise once more from there
                pose = obs["pose"]
                plan = planner.step(lambda w, pose=pose: 4.0 * np.linalg.norm(topo.poses[w, :2] - pose[:2], axis=1) / spacing)
                break
        assert plan is not None and plan.reached, f"stopped at node {plan.closest if plan else None} of {topo.goal_index}"
        assert np.linalg.norm(obs["pose"][:2] - topo.poses[-1, :2]) < 3.0 * spacing
    finally:
        env.close()


def test_localisation_figures_of_a_known_trace():
    from mammoth.evaluation.localisation import nearest_node, pooled, summarise

    # localised on the true node, then three nodes ahead of it, then two behind
    trace = [[0.0, 2, 3, 2, 1.0, 0.5], [0.5, 5, 5, 2, 0.5, 4.0], [1.0, 1, 2, 3, 2.0, 1.0], [1.5, 4, 5, 4, 0.1, 0.2]]
    s = summarise(trace, goal_index=10)
    assert s["error_nodes_mean"] == pytest.approx(5 / 4)
    assert (s["on_map_share"], s["ahead_share"], s["behind_share"]) == (0.5, 0.25, 0.25)
    assert (s["true_progress"], s["localised_progress"]) == (0.4, 0.5)
    assert (s["off_route_m_median"], s["off_route_m_max"]) == (0.75, 4.0)
    both = pooled([{"localisation": s}, {"localisation": summarise(trace[:1], 10)}, {"success": True}])
    assert both["runs"] == 2 and both["steps"] == 5 and both["on_map_share"] == pytest.approx(3 / 5)
    assert pooled([{"success": False}]) is None
    node, metres = nearest_node(np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.0, 1.0, 0.0]]), [3.4, 0.9])
    assert node == 2 and metres == pytest.approx(np.hypot(0.6, 0.1))


def test_navigation_run_records_where_the_planner_localised_it(policy, nav_cfg, tmp_path):
    """A policy's nav run through the closed loop keeps the planner's localisation beside the true nearest
    route node at every step, with its figures in run.json and a picture of both."""
    import json

    from mammoth.evaluation.closed_loop import Condition, drive

    rec = drive(policy, dict(nav_cfg), Condition(task="nav"), 0, tmp_path, minutes=0.0, nav_max_seconds=3.0, strip_frames=0,
                video=False, sim_overrides=FAST)
    trace = np.asarray(rec["localisation_trace"])
    assert trace.shape == (rec["steps"], 6)
    goal_index = rec["localisation"]["goal_index"]
    assert goal_index >= 2 and ((trace[:, 1:4] >= 0) & (trace[:, 1:4] <= goal_index)).all()
    assert trace[0, 3] == 0 and trace[0, 5] < 0.5  # the run starts on the route's first node
    assert np.isfinite(trace[:, 4]).all() and 0.0 <= rec["localisation"]["on_map_share"] <= 1.0
    assert json.loads((tmp_path / "run.json").read_text())["localisation"] == rec["localisation"]
    # the closest approach to the goal, from the whole path (no closer than any sampled point of it)
    path = np.asarray(rec["path"])
    assert 0.0 <= rec["goal_approach_m"] <= np.linalg.norm(path - np.asarray(rec["goal"][:2]), axis=1).min() + 1e-9
    assert (tmp_path / "localisation.png").stat().st_size > 5000
