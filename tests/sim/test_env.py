import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mammoth.sim  # noqa: F401  (registers the ids)
from mammoth.sim.env import OBS_MODALITIES, OffRoadEnv, Route, record_route

from .conftest import FAST


@pytest.fixture
def env():
    e = OffRoadEnv(biome="clear_trail", world_seed=3, overrides=FAST, action="velocity")
    yield e
    e.close()


def test_registered_ids():
    for i in ("mammoth/OffRoad-v0", "mammoth/OffRoadTest-v0", "mammoth/OffRoadNight-v0", "mammoth/OffRoadNav-v0"):
        assert i in gym.registry
    e = gym.make("mammoth/OffRoadTest-v0", overrides=FAST)
    obs, info = e.reset(seed=1)
    assert e.observation_space.contains(obs)
    assert info["world_seed"] >= 1_000_000  # held-out test seeds
    biomes = set()
    for seed in range(6):  # biomes cycle over episodes and each world follows its own preset
        _, info = e.reset(seed=seed)
        biomes.add(info["biome"])
        assert e.unwrapped.sim.world.has_trail == (info["biome"] == "clear_trail")
    assert len(biomes) >= 2
    e.close()


@pytest.mark.parametrize("action", ["velocity", "waypoint"])
def test_check_env(action):
    e = OffRoadEnv(biome="cluttered_forest", world_seed=2, overrides=FAST, action=action)
    check_env(e, skip_render_check=True)
    e.close()


def test_observation_contents(env):
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (48, 64, 3) and obs["thermal"].dtype == np.uint16
    valid = np.linalg.norm(obs["lidar"][:, :3], axis=1) > 0
    assert valid.sum() > 500
    obs, _r, _term, _trunc, info = env.step(np.array([0.8, 0.0], np.float32))
    assert obs["mask"].tolist() == [1] * len(OBS_MODALITIES)
    assert abs(obs["imu"][-1, 2] - 9.81) < 3.0  # gravity on z
    assert obs["velocity"][0] > 0.2
    for k in ("pose", "collisions", "terrain_roughness", "on_trail", "stuck_timer", "flipped", "events", "metrics"):
        assert k in info
    assert info["on_trail"] is True


def test_fault_injection(env):
    env.reset(seed=0, options={"faults": {"rgb": "missing", "lidar": {"mode": "noise", "std": 0.2}}})
    obs, *_ = env.step(np.array([0.6, 0.0], np.float32))
    assert obs["mask"][OBS_MODALITIES.index("rgb")] == 0 and not obs["rgb"].any()
    assert obs["mask"][OBS_MODALITIES.index("lidar")] == 1
    # mid-run: freeze thermal, drop IMU always, clear rgb
    env.set_fault("thermal", "frozen")
    env.set_fault("imu", "dropout", p=1.0)
    env.set_fault("rgb", "none")
    o1, *_ = env.step(np.array([0.6, 0.2], np.float32))
    o2, *_ = env.step(np.array([0.6, 0.2], np.float32))
    assert np.array_equal(o1["thermal"], o2["thermal"])
    assert o2["mask"][OBS_MODALITIES.index("imu")] == 0 and not o2["imu"].any()
    assert o2["rgb"].any() and o2["mask"][OBS_MODALITIES.index("rgb")] == 1
    env.set_fault("velocity", "noise", std=5.0)
    o3, *_ = env.step(np.array([0.6, 0.0], np.float32))
    assert abs(o3["velocity"][0] - o2["velocity"][0]) > 1e-3
    with pytest.raises(ValueError):
        env.set_fault("rgb", "melted")


def test_night_mid_run(env):
    obs, _ = env.reset(seed=0)
    env.set_night(True)
    o, *_ = env.step(np.array([0.0, 0.0], np.float32))
    assert o["rgb"].mean() < 0.35 * obs["rgb"].mean()


def test_collision_resets_to_safe_pose():
    from mammoth.sim.config import load_config
    from mammoth.sim.sim import Simulator
    from mammoth.sim.world import custom_world

    e = OffRoadEnv(biome="cluttered_forest", overrides=FAST, action="velocity")
    e.reset(seed=0)
    w = custom_world(load_config("cluttered_forest", FAST), start=(-3, 0, 0), trunks=[(0.5, 0, 0.25)], half_extent=6)
    e.sim = Simulator(w, sensors=["rgb", "thermal", "lidar", "imu", "odom"], lidar_points=3000)
    e._sim_key = ("custom", 0)
    e.sim.new_run(seed=0)
    resets = 0
    for _ in range(12):
        _obs, r, _term, _trunc, info = e.step(np.array([0.8, 0.0], np.float32))
        resets += info["reset_to_safe_pose"]
        if resets:
            break
    assert resets == 1 and info["collisions"] == 1 and r < 0
    assert info["clearance"] > 0.5
    assert info["metrics"]["CR"] > 0
    e.close()


def test_route_and_goal(tmp_path, env):
    env.task = "nav"
    env.reset(seed=0)
    p0 = env.sim.pose()
    goal = p0[:2] + 6.0 * np.array([np.cos(p0[2]), np.sin(p0[2])])
    route = record_route(env, goal=goal, spacing=2.0, max_seconds=25.0)
    assert route.meta["reached"] and len(route.poses) >= 3 and route.rgb.shape[1:] == (48, 64, 3)
    route.save(str(tmp_path / "r.npz"))
    route = Route.load(str(tmp_path / "r.npz"))
    obs, info = env.reset(seed=0, options={"route": route})
    assert np.array_equal(obs["goal_rgb"], route.rgb[-1])
    assert info["goal_distance"] > 4.0


def test_nav_task_records_a_route_and_depth_obs():
    e = OffRoadEnv(biome="leafy_no_trail", world_seed=5, task="nav", overrides={**FAST, "env.route_max_seconds": 20.0},
                   depth=True)
    obs, info = e.reset(seed=0)
    assert e.route is not None and len(e.route.poses) >= 2
    assert np.array_equal(obs["goal_rgb"], e.route.rgb[-1]) and info["goal"] is not None
    assert obs["depth"].shape == (48, 64) and obs["depth"].max() > 0
    assert e.observation_space.contains(obs)
    e.close()
