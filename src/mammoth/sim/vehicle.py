"""Skid-steer vehicle (MJCF), wheel mapping and the waypoint-tracking controller."""

from __future__ import annotations

import numpy as np
from omegaconf import DictConfig

WHEELS = ("fl", "fr", "rl", "rr")


def vehicle_xml(cfg: DictConfig) -> str:
    """MJCF of the vehicle body tree (inserted in the worldbody). Vehicle geoms are in group 3 so the
    on-board cameras and the LiDAR do not see the robot itself. Wheels collide as spheres (smooth,
    cheap contact with the heightfield; cylinder-hfield contacts chatter) and are drawn as cylinders."""
    v = cfg.vehicle
    c, w = v.chassis, v.wheel
    rgba = " ".join(str(x) for x in cfg.materials.vehicle.rgb) + " 1"
    zc = c.clearance + c.height / 2 - w.radius  # chassis centre above the wheel axles
    wheels = []
    for name in WHEELS:
        sx = v.wheelbase / 2 * (1 if name[0] == "f" else -1)
        sy = v.track / 2 * (1 if name[1] == "l" else -1)
        wheels.append(
            f"""<body name="wheel_{name}" pos="{sx} {sy} {-zc}">
          <joint name="j_{name}" type="hinge" axis="0 1 0" damping="0.05" armature="0.01"/>
          <geom name="g_wheel_{name}" type="sphere" size="{w.radius}" mass="{w.mass}"
                friction="{' '.join(map(str, w.friction))}" group="3" rgba="0.1 0.1 0.1 1"
                condim="6" priority="1" solref="{v.wheel_solref[0]} {v.wheel_solref[1]}"/>
          <geom name="v_wheel_{name}" type="cylinder" size="{w.radius} {w.width / 2}" zaxis="0 1 0"
                contype="0" conaffinity="0" mass="0" group="3" rgba="0.1 0.1 0.1 1"/>
        </body>""")
    s = cfg.sensors
    hl = cfg.lighting.night
    return f"""
    <body name="base" pos="0 0 1">
      <freejoint name="base_free"/>
      <geom name="g_chassis" type="box" size="{c.length / 2} {c.width / 2} {c.height / 2}" mass="{c.mass}"
            group="3" rgba="{rgba}"/>
      <geom name="g_mast" type="box" size="0.04 0.06 0.12" pos="{s.lidar.pos[0]} 0 {c.height / 2 + 0.12}"
            mass="0.5" group="3" rgba="0.15 0.15 0.15 1"/>
      <site name="imu" pos="{' '.join(map(str, s.imu.pos))}" size="0.01"/>
      <site name="lidar" pos="{' '.join(map(str, s.lidar.pos))}" size="0.01"/>
      <camera name="rgb" pos="{' '.join(map(str, s.rgb.pos))}" xyaxes="0 -1 0 0 0 1" fovy="{s.rgb.fovy}"/>
      <camera name="thermal" pos="{' '.join(map(str, s.thermal.pos))}" xyaxes="0 -1 0 0 0 1"
              fovy="{s.thermal.fovy}"/>
      <camera name="chase" pos="-2.2 0 1.3" xyaxes="0 -1 0 0.45 0 0.9" fovy="60"/>
      <light name="headlamp" pos="{c.length / 2} 0 {c.height}" dir="1 0 -0.15" directional="false"
             cutoff="{hl.headlight_cutoff}" exponent="8" diffuse="0 0 0" specular="0 0 0" ambient="0 0 0"
             attenuation="{' '.join(map(str, hl.headlight_attenuation))}" castshadow="false"/>
      {''.join(wheels)}
    </body>"""


def actuator_xml(cfg: DictConfig) -> str:
    a = cfg.vehicle.actuator
    return "".join(
        f'<velocity name="m_{n}" joint="j_{n}" kv="{a.kv}" forcerange="{-a.max_torque} {a.max_torque}" '
        f'forcelimited="true" ctrlrange="{-a.max_wheel_speed} {a.max_wheel_speed}" ctrllimited="true"/>'
        for n in WHEELS)


def wheel_speeds(cfg: DictConfig, v: float, w: float) -> np.ndarray:
    """Wheel angular speeds (fl, fr, rl, rr) for a body twist (v forward, w yaw rate).

    Skid steering scrubs the wheels sideways, so the effective track is larger than the geometric one
    (``controller.slip_gain``)."""
    track = cfg.vehicle.track * cfg.controller.slip_gain
    r = cfg.vehicle.wheel.radius
    left = (v - w * track / 2) / r
    right = (v + w * track / 2) / r
    lim = cfg.vehicle.actuator.max_wheel_speed
    return np.clip(np.array([left, right, left, right]), -lim, lim)


class TwistController:
    """Inner loop: track a commanded twist using measured speed and yaw rate (PI on yaw rate)."""

    def __init__(self, cfg: DictConfig) -> None:
        c = cfg.controller
        self.kp, self.ki, self.kv = float(c.yaw_rate_kp), float(c.yaw_rate_ki), float(c.speed_kp)
        self.track = float(cfg.vehicle.track * c.slip_gain)
        self.r = float(cfg.vehicle.wheel.radius)
        self.lim = float(cfg.vehicle.actuator.max_wheel_speed)
        self._i_yaw = 0.0

    def reset(self) -> None:
        self._i_yaw = 0.0

    def __call__(self, v_cmd: float, w_cmd: float, v_meas: float, w_meas: float, dt: float) -> np.ndarray:
        e = w_cmd - w_meas
        self._i_yaw = min(max(self._i_yaw + e * dt, -1.0), 1.0)
        w = w_cmd + self.kp * e + self.ki * self._i_yaw
        v = v_cmd + self.kv * (v_cmd - v_meas)
        left = (v - w * self.track / 2) / self.r
        right = (v + w * self.track / 2) / self.r
        return np.clip(np.array([left, right, left, right]), -self.lim, self.lim)


def pure_pursuit(cfg: DictConfig, pose: np.ndarray, path: np.ndarray, speed: float | None = None,
                 lookahead: float | None = None) -> tuple[float, float, int]:
    """Pure-pursuit twist towards ``path`` ((K, 2) world xy) from ``pose`` (x, y, yaw).

    Returns (v, w, index of the lookahead point). The speed drops with the heading error so sharp
    turns are taken slowly, and to zero at the path's end."""
    c = cfg.controller
    speed = c.speed if speed is None else speed
    ld = c.lookahead if lookahead is None else lookahead
    if len(path) == 0:
        return 0.0, 0.0, 0
    d = np.hypot(path[:, 0] - pose[0], path[:, 1] - pose[1])
    i0 = int(np.argmin(d))
    ahead = np.nonzero(d[i0:] >= ld)[0]
    i = i0 + int(ahead[0]) if len(ahead) else len(path) - 1
    dx, dy = path[i, 0] - pose[0], path[i, 1] - pose[1]
    cy, sy = np.cos(pose[2]), np.sin(pose[2])
    xl, yl = cy * dx + sy * dy, -sy * dx + cy * dy
    dist = max(np.hypot(xl, yl), 1e-6)
    alpha = np.arctan2(yl, xl)
    kappa = 2.0 * yl / dist**2
    scale = np.clip(1.0 - max(abs(alpha) - 0.0, 0.0) / max(c.slow_heading_error, 1e-6) * 0.8, 0.15, 1.0)
    v = speed * scale
    if i == len(path) - 1:
        v = min(v, speed * np.clip(dist / ld, 0.0, 1.0))
    w = float(np.clip(v * kappa, -c.max_yaw_rate, c.max_yaw_rate))
    if abs(alpha) > 1.2:  # far off: turn on the spot
        v, w = 0.05, float(np.sign(alpha) * c.max_yaw_rate * 0.8)
    return float(v), w, i
