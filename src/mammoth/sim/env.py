"""Gymnasium environment over the simulator (``mammoth/OffRoad-v0`` and friends).

Observation (``gymnasium.spaces.Dict``):

* ``rgb``: (H, W, 3) uint8 front camera (``sensors.rgb``), lit for day or night.
* ``thermal``: (H, W) uint16 radiometric LWIR, kelvin x 100 (centikelvin); see
  :func:`mammoth.sim.sensors.thermal_to_uint8` for a fixed-window 8-bit view. Independent of lighting.
* ``lidar``: (N, 4) float32 x, y, z, intensity in the vehicle frame (x forward, y left, z up),
  N = ``env.lidar_points``; rows without a return are all zeros (filter on ``norm(xyz) > 0``).
* ``imu``: (K, 6) float32 the last K = ``env.imu_window`` IMU samples [ax, ay, az, gx, gy, gz] (specific
  force incl. gravity, m/s^2; rad/s), oldest first.
* ``velocity``: (1,) float32 forward ego speed (m/s) from odometry.
* ``pose``: (3,) float32 odometry x, y, yaw in the world frame.
* ``goal_rgb``: (H, W, 3) uint8 image of the navigation goal (zeros in exploration).
* ``depth`` (only with ``depth=True``): (H, W) float32 metres from the RGB camera, 0 beyond range.
* ``mask``: (6,) int8 availability of [rgb, thermal, lidar, imu, velocity, pose] this step (0 when the
  modality is missing or dropped by fault injection).

Actions: ``env.action = "velocity"``: Box (2,) [v (m/s), yaw rate (rad/s)] held for one control period;
``"waypoint"``: Box (K, 2) waypoints (m) in the vehicle frame tracked with pure pursuit during the period.

Info: privileged state (pose, collisions, terrain roughness, on-trail flag, stuck timer, flipped), the
step's metric ``events`` and the running ``metrics`` summary (see :mod:`mammoth.sim.metrics`).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from mammoth.sim.config import load_config
from mammoth.sim.expert import Expert
from mammoth.sim.faults import Fault, apply_fault, parse_faults
from mammoth.sim.sim import Simulator, reset_reason
from mammoth.sim.vehicle import pure_pursuit
from mammoth.sim.world import generate_world, split_seed

OBS_MODALITIES = ("rgb", "thermal", "lidar", "imu", "velocity", "pose")


@dataclass
class Route:
    """A route driven by the expert: nodes at fixed spacing with their poses and camera images
    (a topological map for visual-goal navigation). The last node is the goal."""

    world_seed: int
    biome: str
    poses: np.ndarray                      # (K, 3) x, y, yaw
    rgb: np.ndarray                        # (K, H, W, 3) uint8
    thermal: np.ndarray | None = None      # (K, H, W) uint16
    night: bool = False
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def goal(self) -> np.ndarray:
        return self.poses[-1]

    def save(self, path: str) -> None:
        np.savez_compressed(path, world_seed=self.world_seed, biome=self.biome, poses=self.poses, rgb=self.rgb,
                            thermal=self.thermal if self.thermal is not None else np.zeros(0), night=self.night)

    @classmethod
    def load(cls, path: str) -> Route:
        z = np.load(path, allow_pickle=False)
        th = z["thermal"]
        return cls(int(z["world_seed"]), str(z["biome"]), z["poses"], z["rgb"], th if th.size else None,
                   bool(z["night"]))


class OffRoadEnv(gym.Env):
    """Off-road driving in procedural MuJoCo worlds with multi-modal observations.

    Args:
        biome: fixed biome, or None to cycle through the split's biomes.
        split: ``train``, ``val`` or ``test`` world seeds (disjoint ranges; ``conf/sim/default.yaml`` splits).
        world_seed: fixed world seed (overrides the split draw).
        night: night lighting.
        task: ``explore`` (undirected, drive without collisions) or ``nav`` (reach the goal of a route).
        action: ``velocity`` or ``waypoint`` (default from ``conf/sim/default.yaml`` ``env.action``).
        faults: per-modality fault spec, e.g. ``{"rgb": "missing", "lidar": {"mode": "noise", "std": 0.1}}``.
        overrides: config overrides (nested dict or dotted keys).
        render_mode: ``rgb_array`` renders a chase view.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}  # noqa: RUF012 (gymnasium convention)

    def __init__(self, biome: str | None = None, split: str = "train", world_seed: int | None = None,
                 night: bool = False, task: str = "explore", action: str | None = None,
                 faults: dict[str, Any] | None = None, overrides: dict[str, Any] | None = None,
                 render_mode: str | None = None, episode_seconds: float | None = None,
                 depth: bool = False) -> None:
        super().__init__()
        self._overrides = dict(overrides or {})
        self.cfg = load_config(biome, self._overrides)
        ec = self.cfg.env
        self.biome, self.split, self.world_seed, self.task = biome, split, world_seed, task
        self._night = bool(night)
        self.action_mode = action or str(ec.action)
        self.render_mode = render_mode
        self.episode_seconds = float(episode_seconds or ec.episode_seconds)
        self.faults: dict[str, Fault] = parse_faults(faults)
        s = self.cfg.sensors
        self.n_lidar = int(ec.lidar_points)
        rmax = float(s.lidar.max_range) + 1.0
        lo = np.array([-rmax, -rmax, -rmax, 0.0], np.float32)
        hi = np.array([rmax, rmax, rmax, 255.0], np.float32)
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (s.rgb.height, s.rgb.width, 3), np.uint8),
            "thermal": spaces.Box(0, 65535, (s.thermal.height, s.thermal.width), np.uint16),
            "lidar": spaces.Box(np.tile(lo, (self.n_lidar, 1)), np.tile(hi, (self.n_lidar, 1)), dtype=np.float32),
            "imu": spaces.Box(-np.inf, np.inf, (int(ec.imu_window), 6), np.float32),
            "velocity": spaces.Box(-10.0, 10.0, (1,), np.float32),
            "pose": spaces.Box(-np.inf, np.inf, (3,), np.float32),
            "goal_rgb": spaces.Box(0, 255, (s.rgb.height, s.rgb.width, 3), np.uint8),
            "mask": spaces.MultiBinary(len(OBS_MODALITIES)),
        })
        self.depth = bool(depth)
        if self.depth:  # optional depth from the RGB camera (metres, 0 = beyond range), e.g. for FlowNav
            self.observation_space["depth"] = spaces.Box(0.0, float(s.depth.max_range), (s.rgb.height, s.rgb.width),
                                                         np.float32)
        if self.action_mode == "velocity":
            self.action_space = spaces.Box(np.array([-0.5, -ec.max_yaw_rate], np.float32),
                                           np.array([ec.max_speed, ec.max_yaw_rate], np.float32), dtype=np.float32)
        elif self.action_mode == "waypoint":
            k, d = int(ec.n_waypoints), float(ec.waypoint_spacing_max)
            self.action_space = spaces.Box(-k * d, k * d, (k, 2), np.float32)
        else:
            raise ValueError(f"unknown action mode {self.action_mode!r}")
        self.sim: Simulator | None = None
        self._sim_key: tuple | None = None
        self.route: Route | None = None
        self.goal: np.ndarray | None = None
        self._imu_buf = np.zeros((int(ec.imu_window), 6), np.float32)
        self._fault_rng = np.random.default_rng(0)
        self._episode = 0
        self._chase: mujoco.Renderer | None = None
        self._last_goal_dist = 0.0
        #: optional recording of the driving (DAgger, :mod:`mammoth.sim.dagger`): an object with ``modalities``
        #: (sensors to sample at their own rates), ``write(modality, stamp, data)`` (each sample) and
        #: ``tick()`` (each control tick, before the command is applied)
        self.recording: Any | None = None

    # ------------------------------------------------------------------ helpers
    def _ensure_sim(self, world_seed: int, biome: str) -> Simulator:
        key = (world_seed, biome)
        if self.sim is None or self._sim_key != key:
            if self.sim is not None:
                self.sim.close()
                self._chase = None
            cfg = load_config(biome, self._overrides)  # the biome preset, then the user's overrides
            world = generate_world(world_seed, cfg=cfg)
            mods = ["rgb", "thermal", "lidar", "imu", "odom"] + (["depth"] if self.depth else [])
            self.sim = Simulator(world, night=self._night, sensors=mods,
                                 lidar_points=self.n_lidar)  # scan exactly the observed point count
            self._sim_key = key
        return self.sim

    def set_fault(self, modality: str, mode: str = "none", **params: float) -> None:
        """Inject (or clear, ``mode="none"``) a fault on one modality, also mid-run."""
        if modality not in OBS_MODALITIES:
            raise ValueError(f"unknown modality {modality!r}")
        self.faults[modality] = Fault(mode=mode, **params)

    def set_night(self, night: bool) -> None:
        """Switch day/night lighting (also mid-run)."""
        self._night = bool(night)
        if self.sim is not None:
            self.sim.set_night(night)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        opts = dict(options or {})
        if "faults" in opts:
            self.faults = parse_faults(opts["faults"])
        for f in self.faults.values():
            f.frozen_value = None
        if "night" in opts:
            self._night = bool(opts["night"])
        route: Route | None = opts.get("route")
        if route is not None:
            wseed, biome = route.world_seed, route.biome
        elif opts.get("world_seed") is not None or self.world_seed is not None:
            wseed = int(opts.get("world_seed", self.world_seed))
            biome = opts.get("biome", self.biome) or self.cfg.world.biome
        else:
            idx = int(self.np_random.integers(0, 10_000))
            wseed, biome = split_seed(self.split, idx, self.cfg)
            biome = opts.get("biome", self.biome) or biome
        sim = self._ensure_sim(wseed, biome)
        sim.set_night(self._night)
        run_seed = int(self.np_random.integers(0, 2**31 - 1))
        self._fault_rng = np.random.default_rng(run_seed)
        start = None
        self.route = route
        self.goal = None
        if route is not None:
            start = route.poses[0]
            self.goal = np.asarray(route.goal[:2], float)
        elif opts.get("start") is not None:
            start = np.asarray(opts["start"], float)
        if opts.get("goal") is not None:
            self.goal = np.asarray(opts["goal"], float)[:2]
        if self.task == "nav" and self.goal is None:
            # Visual-goal navigation needs a route: let the expert drive one (goal images every
            # env.route_spacing m) from the start to a goal, then start the run at its beginning.
            sim.new_run(seed=run_seed, pose=start)
            route = record_route(self, seed=run_seed, max_seconds=float(self.cfg.env.route_max_seconds))
            self.route = route
            self.goal = np.asarray(route.goal[:2], float)
            start = route.poses[0]
        sim.new_run(seed=run_seed, pose=start)
        self._imu_buf[:] = 0
        self._episode += 1
        self._last_goal_dist = self._goal_dist()
        obs = self._observe()
        return obs, self._info([])

    def _goal_dist(self) -> float:
        if self.goal is None or self.sim is None:
            return 0.0
        return float(np.hypot(*(self.sim.pose()[:2] - self.goal)))

    def step(self, action: np.ndarray):
        assert self.sim is not None, "call reset() first"
        sim, ec = self.sim, self.cfg.env
        a = np.asarray(action, np.float32)
        period = float(ec.control_period)
        tick = 1.0 / float(self.cfg.recorder.control_rate)
        events = []
        imu: list[np.ndarray] = []

        rec = self.recording
        sample = tuple(dict.fromkeys(("imu", *(rec.modalities if rec is not None else ()))))

        def on_sample(m: str, stamp: float, data: Any) -> None:
            if m == "imu":
                imu.append(np.concatenate([data[0], data[1]]).astype(np.float32))
            if rec is not None:
                rec.write(m, stamp, data)

        path_w = None
        if self.action_mode == "waypoint":
            p = sim.pose()
            c, s_ = np.cos(p[2]), np.sin(p[2])
            wp = a.reshape(-1, 2)
            path_w = np.concatenate([p[None, :2], p[:2] + wp @ np.array([[c, s_], [-s_, c]])], axis=0)
        t_end = sim.t + period - 1e-9
        reset_happened = False
        while sim.t < t_end:
            if rec is not None:
                rec.tick()
            if path_w is not None:
                v, w, _ = pure_pursuit(self.cfg, sim.pose(), path_w, speed=float(self.cfg.controller.speed))
            else:
                v, w = float(np.clip(a[0], -0.5, ec.max_speed)), float(np.clip(a[1], -ec.max_yaw_rate, ec.max_yaw_rate))
            sim.set_command(v, w)
            evs = sim.advance(min(tick, t_end - sim.t + 1e-9), callback=on_sample, sample=sample)
            events.extend(evs)
            reason = reset_reason(evs, bool(ec.reset_on_collision))
            if reason is not None:
                sim.reset_to_safe_pose(reason)
                reset_happened = True
                break
        if imu:
            arr = np.stack(imu)[-len(self._imu_buf):]
            self._imu_buf = np.concatenate([self._imu_buf[len(arr):], arr], axis=0)
        obs = self._observe()
        gd = self._goal_dist()
        reached = self.goal is not None and gd < float(self.cfg.metrics.goal_radius)
        rw = self.cfg.env.reward
        if self.goal is not None:
            reward = rw.progress * (self._last_goal_dist - gd) + (rw.success if reached else 0.0)
        else:
            v, _ = sim.twist()
            reward = rw.speed * max(v, 0.0) * period
        reward += rw.collision * sum(e.kind == "collision" for e in events)
        reward += rw.ub * sum(e.kind != "collision" for e in events)
        self._last_goal_dist = gd
        terminated = bool(reached)
        truncated = sim.tracker.autonomous_time + sim.tracker.recovery_time >= self.episode_seconds
        info = self._info(events)
        info["reset_to_safe_pose"] = reset_happened
        info["goal_reached"] = bool(reached)
        return obs, float(reward), terminated, bool(truncated), info

    def _info(self, events: list) -> dict[str, Any]:
        assert self.sim is not None
        info = self.sim.privileged()
        info.update({"events": [asdict(e) for e in events], "metrics": self.sim.tracker.summary(),
                     "world_seed": self.sim.world.seed, "biome": self.sim.world.biome, "night": self._night,
                     "goal": None if self.goal is None else self.goal.copy(), "goal_distance": self._goal_dist()})
        return info

    def _observe(self) -> dict[str, np.ndarray]:
        sim = self.sim
        assert sim is not None
        sp = self.observation_space
        obs: dict[str, np.ndarray] = {}
        mask = np.ones(len(OBS_MODALITIES), np.int8)
        odo = sim.read("odom")
        yaw = float(sim.pose()[2])
        raw_fn = {
            "rgb": lambda: sim.read("rgb"),
            "thermal": lambda: sim.read("thermal"),
            "lidar": lambda: self._lidar_obs(sim.read("lidar")),
            "imu": lambda: self._imu_buf.copy(),
            "velocity": lambda: np.array([odo["linear_velocity"][0]], np.float32),
            "pose": lambda: np.array([odo["position"][0], odo["position"][1], yaw], np.float32),
        }
        for i, m in enumerate(OBS_MODALITIES):
            f = self.faults.get(m)
            box = sp[m]
            if f is not None and f.mode == "missing":  # skip the sensor work entirely
                obs[m] = np.zeros(box.shape, box.dtype)
                mask[i] = 0
                continue
            val = raw_fn[m]()
            if m == "lidar" and f is not None and f.mode == "noise":
                valid = np.abs(val[:, :3]).sum(1) > 0
                val = val.copy()
                val[valid, :3] += self._fault_rng.normal(0, f.std, (int(valid.sum()), 3)).astype(np.float32)
                ok = True
            else:
                lo = box.low if np.all(np.isfinite(box.low)) else None
                hi = box.high if np.all(np.isfinite(box.high)) else None
                val, ok = apply_fault(f, val, self._fault_rng, lo, hi)
            obs[m] = val.astype(box.dtype)
            mask[i] = int(ok)
        if self.route is not None:
            obs["goal_rgb"] = self.route.rgb[-1].copy()
        else:
            obs["goal_rgb"] = np.zeros(sp["goal_rgb"].shape, np.uint8)
        obs["mask"] = mask
        if self.depth:
            f = self.faults.get("rgb")
            obs["depth"] = np.zeros(sp["depth"].shape, np.float32) if (f is not None and f.mode == "missing") \
                else sim.read("depth")
        return obs

    def _lidar_obs(self, pc: np.ndarray) -> np.ndarray:
        """Fixed-size (N, 4) vehicle-frame cloud: subsample or zero-pad the scan."""
        out = np.zeros((self.n_lidar, 4), np.float32)
        pc = pc.copy()
        pc[:, :3] += np.asarray(self.cfg.sensors.lidar.pos, np.float32)  # lidar frame -> vehicle frame
        if len(pc) > self.n_lidar:
            idx = np.linspace(0, len(pc) - 1, self.n_lidar).astype(int)
            pc = pc[idx]
        out[: len(pc)] = pc
        return out

    # ------------------------------------------------------------------ rendering helpers
    def render_camera(self, camera: str = "rgb", width: int | None = None, height: int | None = None,
                      night: bool | None = None) -> np.ndarray:
        """Image from a named camera: ``rgb``/``thermal`` (sensor images; thermal returned as uint8 via a
        fixed window), ``chase`` (behind the vehicle, vehicle visible) or ``top`` (whole world)."""
        from mammoth.sim.sensors import thermal_to_uint8

        sim = self.sim
        assert sim is not None, "call reset() first"
        if camera == "thermal":
            return thermal_to_uint8(sim.read("thermal"), float(self.cfg.sensors.thermal.scale))
        prev = sim.night
        if night is not None and night != prev:
            sim.set_night(night)
        try:
            if camera == "rgb":
                return sim.read("rgb")
            return render_view(sim, camera, width or 320, height or 240)
        finally:
            if night is not None and night != prev:
                sim.set_night(prev)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self.sim is None:
            return None
        return render_view(self.sim, "chase", 320, 240)

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None


def render_view(sim: Simulator, camera: str, width: int, height: int) -> np.ndarray:
    """Render a non-sensor camera (``chase``/``top``) with the vehicle visible (geom group 3)."""
    cache = sim.__dict__.setdefault("_view_renderers", {})
    r = cache.get((width, height))
    if r is None:
        r = mujoco.Renderer(sim.model, height, width)
        cache[(width, height)] = r
        sim.cameras._by_size[("view", width, height)] = r  # closed with the simulator, re-lit with it
        sim.lighting.apply([r])
    opt = mujoco.MjvOption()
    opt.geomgroup[3] = 1
    r.update_scene(sim.data, camera=camera, scene_option=opt)
    img = r.render().copy()
    return sim.lighting.process_rgb(img)


def record_route(env: OffRoadEnv, goal: np.ndarray | None = None, spacing: float | None = None,
                 max_seconds: float = 120.0, seed: int = 0) -> Route:
    """Drive the expert from the env's current start to ``goal`` (default: the expert's next goal),
    capturing RGB and thermal images every ``spacing`` m (``env.route_spacing``). The env must have
    been reset; the vehicle is reset to the route start afterwards. Returns the route (nodes incl. the
    start and the goal), ready for ``env.reset(options={"route": route})``."""
    sim = env.sim
    assert sim is not None, "call env.reset() first"
    spacing = float(spacing or env.cfg.env.route_spacing)
    start = sim.pose()
    sim.new_run(seed=seed, pose=start)
    expert = Expert(sim, seed=seed)
    g = expert.next_goal() if goal is None else np.asarray(goal, float)[:2]
    expert.goals = [g]
    poses, rgb, th = [sim.pose()], [sim.read("rgb")], [sim.read("thermal")]
    last = sim.pose()[:2]
    tick = 1.0 / float(env.cfg.recorder.control_rate)
    reached = False
    while sim.t < max_seconds:
        v, w = expert.act()
        if expert.goals_reached > 0:
            reached = True
            break
        sim.set_command(v, w)
        sim.advance(tick)
        p = sim.pose()
        if np.hypot(*(p[:2] - last)) >= spacing:
            poses.append(p)
            rgb.append(sim.read("rgb"))
            th.append(sim.read("thermal"))
            last = p[:2]
    p = sim.pose()
    poses.append(p)
    rgb.append(sim.read("rgb"))
    th.append(sim.read("thermal"))
    route = Route(sim.world.seed, sim.world.biome, np.array(poses), np.stack(rgb), np.stack(th), sim.night,
                  {"reached": reached, "seconds": sim.t, "spacing": spacing})
    sim.new_run(seed=seed, pose=start)
    return route
