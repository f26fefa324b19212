"""The simulator core: one world + vehicle + sensors + lighting + metric bookkeeping."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
from omegaconf import DictConfig

from mammoth.sim.lighting import Lighting
from mammoth.sim.metrics import INTERVENTIONS, Event, MetricTracker
from mammoth.sim.relocate import relocation_pose
from mammoth.sim.scene import build_model
from mammoth.sim.sensors import Cameras, Imu, Lidar, odometry
from mammoth.sim.vehicle import TwistController
from mammoth.sim.world import World, generate_world

MODALITIES = ("rgb", "thermal", "lidar", "imu", "odom", "depth")
SampleCallback = Callable[[str, float, Any], None]


@dataclass
class Sample:
    """One sensor reading (``stamp`` in simulated seconds)."""

    modality: str
    stamp: float
    data: Any


class Simulator:
    """MuJoCo simulation of one world with the skid-steer vehicle and its sensors.

    Args:
        world: a generated world (or an int seed, generated with ``biome``).
        night: night lighting for the RGB camera.
        sensors: modalities to build (subset of :data:`MODALITIES`; default: those enabled in config).
        lidar_points: override of ``sensors.lidar.points_per_scan``.
        seed: seeds sensor noise (the world has its own seed).
    """

    def __init__(self, world: World | int, biome: str | None = None, cfg: DictConfig | None = None,
                 night: bool = False, sensors: Iterable[str] | None = None, lidar_points: int | None = None,
                 seed: int = 0) -> None:
        if not isinstance(world, World):
            world = generate_world(int(world), biome=biome, cfg=cfg)
        self.world = world
        self.cfg = cfg = world.cfg
        self.model, self.info = build_model(world)
        self.data = mujoco.MjData(self.model)
        s = cfg.sensors
        if sensors is None:
            sensors = [m for m in MODALITIES if bool(s[m].enabled)]
        self.enabled = set(sensors)
        unknown = self.enabled - set(MODALITIES)
        if unknown:
            raise ValueError(f"unknown sensors {sorted(unknown)}")
        self.cameras = Cameras(self.model, world, self.info, cfg, rgb="rgb" in self.enabled,
                               thermal="thermal" in self.enabled, depth="depth" in self.enabled, seed=seed)
        self.lidar = Lidar(self.model, world, self.info, cfg, lidar_points, seed=seed) if "lidar" in self.enabled else None
        self.imu = Imu(self.model, cfg, seed=seed)
        self.lighting = Lighting(self.model, cfg, night=night, seed=seed)
        self.lighting.apply(self.cameras.renderers())
        self.controller = TwistController(cfg)
        self.tracker = MetricTracker(world, cfg)
        self.dt = float(self.model.opt.timestep)
        #: depth read back with the last RGB frame, for a depth read at the same state (:meth:`read`)
        self._depth_cache: tuple[tuple[float, bytes], np.ndarray] | None = None
        self._obstacle = np.zeros(self.model.ngeom, bool)
        self._obstacle[self.info.obstacle_geoms] = True
        self._vehicle = np.zeros(self.model.ngeom, bool)
        self._vehicle[self.info.vehicle_geoms] = True
        self._debounce = float(cfg.sensors.contact_debounce)
        self._last_reset: tuple[float, np.ndarray] | None = None
        self._repeat = 0
        #: world (x, y) of the last collision's contact, what the next relocation moves away from
        self._last_hit: np.ndarray | None = None
        self._metric_every = max(1, round(1.0 / (float(cfg.metrics.get("rate", 20.0)) * self.dt)))
        self.reset()

    # ------------------------------------------------------------------ state
    @property
    def t(self) -> float:
        return float(self.data.time)

    @property
    def night(self) -> bool:
        return self.lighting.night

    def set_night(self, night: bool) -> None:
        self.lighting.set_night(night, self.cameras.renderers())

    def pose(self) -> np.ndarray:
        """(x, y, yaw) of the chassis."""
        b = self.info.base_body
        q = self.data.xquat[b]
        yaw = np.arctan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
        return np.array([self.data.xpos[b, 0], self.data.xpos[b, 1], yaw])

    def up_z(self) -> float:
        return float(self.data.xmat[self.info.base_body].reshape(3, 3)[2, 2])

    def twist(self) -> tuple[float, float]:
        """(forward speed, yaw rate) in the vehicle frame."""
        R = self.data.xmat[self.info.base_body]
        qv = self.data.qvel
        # Free joint: world-frame linear velocity, body-frame angular velocity.
        return float(R[0] * qv[0] + R[3] * qv[1] + R[6] * qv[2]), float(qv[5])

    def in_obstacle_contact(self) -> tuple[bool, int]:
        """Whether any vehicle geom touches a solid obstacle now (and that obstacle's geom id)."""
        n = self.data.ncon
        if n == 0:
            return False, -1
        g = self.data.contact.geom[:n]
        hit = (self._vehicle[g[:, 0]] & self._obstacle[g[:, 1]]) | (self._vehicle[g[:, 1]] & self._obstacle[g[:, 0]])
        if not hit.any():
            return False, -1
        i = int(np.argmax(hit))
        return True, int(g[i, 1] if self._obstacle[g[i, 1]] else g[i, 0])

    def _contact_point(self, obstacle_geom: int) -> np.ndarray:
        """World (x, y) of the current contact with ``obstacle_geom`` (the vehicle centre if none)."""
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if obstacle_geom in (int(c.geom1), int(c.geom2)):
                return np.array(c.pos[:2], float)
        return self.pose()[:2]

    def contacts(self) -> list[dict[str, Any]]:
        """Current vehicle-obstacle contacts (the collision-contact sensor): vehicle geom, obstacle geom and
        kind, world position and normal force (N)."""
        out = []
        f6 = np.zeros(6)
        m = self.model
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if self._vehicle[g1] and self._obstacle[g2]:
                veh, obs = g1, g2
            elif self._vehicle[g2] and self._obstacle[g1]:
                veh, obs = g2, g1
            else:
                continue
            mujoco.mj_contactForce(m, self.data, i, f6)
            out.append({"vehicle_geom": m.geom(veh).name, "obstacle_geom": m.geom(obs).name,
                        "kind": self.info.geom_kind.get(obs, "obstacle"), "pos": c.pos.copy(),
                        "normal_force": float(f6[0])})
        return out

    # ------------------------------------------------------------------ control
    def reseed(self, seed: int) -> None:
        """Restart every sensor-noise stream and the LiDAR pattern from ``seed`` (for reproducible runs)."""
        self.cameras._rng = np.random.default_rng(seed + 101)
        if self.lidar is not None:
            self.lidar._rng = np.random.default_rng(seed + 202)
            self.lidar._k = 0
        self.imu._rng = np.random.default_rng(seed + 303)
        self.lighting._rng = np.random.default_rng(seed + 404)

    def new_run(self, seed: int | None = None, pose: np.ndarray | None = None) -> None:
        """Start a fresh run: time 0, empty metric tracker, optional reseed, vehicle at ``pose``."""
        if seed is not None:
            self.reseed(seed)
        self.tracker = MetricTracker(self.world, self.cfg)
        self._last_reset, self._repeat, self._last_hit = None, 0, None
        self.data.time = 0.0
        self.reset(pose, keep_time=False)

    def reset(self, pose: np.ndarray | None = None, settle: float = 0.3, keep_time: bool = True) -> None:
        """Place the vehicle at ``pose`` (x, y, yaw; default the world's start) on the terrain, at rest,
        and let it settle for ``settle`` s (excluded from the metrics as recovery)."""
        p = self.world.start if pose is None else np.asarray(pose, float)
        d = self.data
        keep_t = d.time if keep_time else 0.0
        mujoco.mj_resetData(self.model, d)
        d.time = keep_t
        c = self.cfg.vehicle
        z = float(self.world.height_at(p[0], p[1]))
        # Lift above the highest terrain under the footprint so no wheel starts inside the ground.
        fx = np.array([-1, 1, -1, 1, 0]) * c.chassis.length / 2
        fy = np.array([-1, -1, 1, 1, 0]) * c.chassis.width / 2
        cy, sy = np.cos(p[2]), np.sin(p[2])
        zs = self.world.height_at(p[0] + cy * fx - sy * fy, p[1] + sy * fx + cy * fy)
        z = max(z, float(np.max(zs)))
        d.qpos[0:3] = [p[0], p[1], z + c.chassis.clearance + c.chassis.height / 2 + c.start_height * 0.2]
        d.qpos[3:7] = [np.cos(p[2] / 2), 0, 0, np.sin(p[2] / 2)]
        d.ctrl[:] = 0
        self.controller.reset()
        self.cmd = (0.0, 0.0)
        self._contact = False
        self._last_contact_t = -np.inf
        mujoco.mj_forward(self.model, d)
        self._step_i = 0
        self._next = {m: self.t for m in MODALITIES}
        # Tell the tracker even without settling: the jump to ``pose`` is not driving, and an intervention's
        # takeover ends here.
        self.tracker.pause(settle)
        if settle > 0:
            for _ in range(round(settle / self.dt)):
                self._physics_step(record_collisions=False)

    def set_command(self, v: float, w: float) -> None:
        """Hold a body twist command (forward m/s, yaw rad/s) until changed."""
        self.cmd = (float(v), float(w))

    def _physics_step(self, record_collisions: bool = True) -> Event | None:
        v_meas, w_meas = self.twist()
        self.data.ctrl[:] = self.controller(self.cmd[0], self.cmd[1], v_meas, w_meas, self.dt)
        mujoco.mj_step(self.model, self.data)
        self._step_i += 1
        ev = None
        touching, gid = self.in_obstacle_contact()
        if touching:
            if record_collisions and not self._contact and self.t - self._last_contact_t > self._debounce:
                ev = self.tracker.add_collision(self.t, self.pose()[:2], self.info.geom_kind.get(gid, "obstacle"))
                self._last_hit = self._contact_point(gid)
            self._last_contact_t = self.t
        self._contact = touching
        return ev

    def advance(self, duration: float, callback: SampleCallback | None = None,
                sample: Iterable[str] = ()) -> list[Event]:
        """Simulate ``duration`` seconds under the held command.

        Sensors in ``sample`` are read at their configured rates and handed to ``callback(modality,
        stamp, data)``. Returns the metric events of this interval (collisions, terrain, interventions).
        Interventions are returned, not acted upon: callers decide whether to :meth:`reset_to_safe_pose`.
        """
        sample = [m for m in sample if m in self.enabled or m in ("imu", "odom")]
        rates = {m: float(self.cfg.sensors[m].rate) for m in sample}
        events: list[Event] = []
        n = round(duration / self.dt)
        for _ in range(n):
            ev = self._physics_step()
            if ev is not None:
                events.append(ev)
            if self._step_i % self._metric_every == 0:
                v, _ = self.twist()
                events.extend(self.tracker.update(self.t, self._metric_every * self.dt, self.pose()[:2], self.up_z(),
                                                  abs(v), abs(self.cmd[0])))
            for m in sample:
                if self.t + 1e-9 >= self._next[m]:
                    self._next[m] += 1.0 / rates[m]
                    if self._next[m] < self.t:
                        self._next[m] = self.t + 1.0 / rates[m]
                    if callback is not None:
                        callback(m, self.t, self.read(m))
        return events

    def read(self, modality: str) -> Any:
        """Read one sensor now: rgb (H,W,3 uint8), thermal (H,W uint16 centikelvin), depth (H,W float32 m),
        lidar ((N,4) float32, LiDAR frame), imu (acc, gyro, quat_xyzw), odom (dict)."""
        if modality == "rgb":
            if "depth" in self.enabled:  # one render gives both; depth is kept for a read at the same state
                rgb, depth = self.cameras.rgb_depth(self.data)
                self._depth_cache = (self._render_key(), depth)
                return self.lighting.process_rgb(rgb)
            return self.lighting.process_rgb(self.cameras.rgb(self.data))
        if modality == "thermal":
            return self.cameras.thermal(self.data)
        if modality == "depth":
            cached, self._depth_cache = self._depth_cache, None
            if cached is not None and cached[0] == self._render_key():
                return cached[1]
            return self.cameras.depth(self.data)
        if modality == "lidar":
            assert self.lidar is not None, "lidar disabled"
            return self.lidar.scan(self.data)
        if modality == "imu":
            return self.imu.sample(self.data)
        if modality == "odom":
            return odometry(self.model, self.data, self.info.base_body)
        raise ValueError(modality)

    def _render_key(self) -> tuple[float, bytes]:
        """What a camera image depends on that changes (time and the vehicle's configuration); obstacles are static."""
        return float(self.data.time), self.data.qpos.tobytes()

    def reset_to_safe_pose(self, reason: str = "collision") -> np.ndarray:
        """Reset after a collision or intervention, as an operator would (:mod:`mammoth.sim.relocate`): to
        free ground at least ``metrics.relocate_distance`` m from the obstacle just hit (from the robot's
        own position after stuck / flipped / out of bounds), heading into free space away from it. Repeated
        resets at one spot within ``metrics.repeat_window`` s move it further each time. After a collision
        the relocation is logged as an operator intervention (``collision_relocation``, part of UB)."""
        mc = self.cfg.metrics
        here = self.pose()[:2]
        away = self._last_hit if reason == "collision" and self._last_hit is not None else here
        lr = self._last_reset
        if lr is not None and np.hypot(*(here - lr[1])) < float(mc.relocate_distance) * 2 and \
                self.tracker.autonomous_time - lr[0] < mc.repeat_window:
            self._repeat += 1
        else:
            self._repeat = 0
        self._last_reset = (self.tracker.autonomous_time, here.copy())
        p = relocation_pose(self.world, self.cfg, here, away, repeat=self._repeat)
        if reason == "collision":
            self.tracker.add_relocation(self.t, here, p)
        self._last_hit = None
        self.reset(p, settle=float(mc.recovery_settle))
        return p

    def privileged(self) -> dict[str, Any]:
        """Ground truth for metrics and evaluation (never an observation)."""
        w = self.world
        p = self.pose()
        xy = p[:2]
        v, yr = self.twist()
        return {"t": self.t, "pose": p, "position": self.data.xpos[self.info.base_body].copy(),
                "speed": v, "yaw_rate": yr, "up_z": self.up_z(), "flipped": self.up_z() < self.cfg.metrics.flip_cos,
                "on_trail": bool(w.on_trail(xy)) if w.has_trail else None,
                "terrain_roughness": float(w.sample(w.roughness, xy)), "in_ditch": bool(w.sample(w.ditch, xy)),
                "clearance": float(w.sample(w.clearance, xy)), "in_contact": self._contact,
                "collisions": self.tracker.count("collision"), "recovering": self.tracker.recovering,
                "stuck_timer": self.tracker._stuck_t}

    def close(self) -> None:
        self.cameras.close()

    def __enter__(self) -> Simulator:  # noqa: PYI034
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def is_intervention(ev: Event) -> bool:
    return ev.kind in INTERVENTIONS


def reset_reason(events: list[Event], reset_on_collision: bool = True) -> str | None:
    """The event kind that requires a reset to a safe pose (interventions first), or None."""
    for e in events:
        if e.kind in INTERVENTIONS:
            return e.kind
    if reset_on_collision and any(e.kind == "collision" for e in events):
        return "collision"
    return None
