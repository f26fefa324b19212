"""Where the operator puts the robot back after a collision or an intervention (from privileged maps).

The protocol, identical for every driver (policies, references, the data-recording expert):

* the pose is at least ``metrics.relocate_distance`` m from the point to move away from (the obstacle
  contact point after a collision; the robot's own position after stuck / flipped / out of bounds),
  further after repeated resets at one spot;
* it lies on free ground: at least ``metrics.safe_pose_clearance`` m from every obstacle surface, not in a
  ditch or rough patch, well inside the world; on the trail when the world has one and the trail is free
  there;
* among those, the closest to where the robot was (the operator carries it the shortest way);
* the heading points into free space: of ``metrics.relocate_headings`` directions that do not face the
  point moved away from, the one with the longest free ray (clearance above ``expert.inflation``, no ditch,
  on the trail in trail worlds) up to ``metrics.relocate_ray`` m.

So a policy that drives into a bush is not put back facing the same bush, and one obstacle cannot make a
run's collision count on its own.
"""

from __future__ import annotations

import numpy as np
from omegaconf import DictConfig

from mammoth.sim.world import World


def _grid_xy(world: World) -> tuple[np.ndarray, np.ndarray]:
    coords = -world.L + np.arange(world.n) * world.res
    return np.meshgrid(coords, coords)  # xx[iy, ix], yy[iy, ix]


def free_ground(world: World, cfg: DictConfig) -> np.ndarray:
    """(n, n) bool: cells where the robot may be placed."""
    mc = cfg.metrics
    xx, yy = _grid_xy(world)
    inside = (np.abs(xx) <= world.L - 1.0) & (np.abs(yy) <= world.L - 1.0)
    return (inside & (world.clearance > float(mc.safe_pose_clearance)) & ~world.ditch
            & (world.roughness <= float(world.cfg.world.rough.threshold)))


def _on_trail(world: World) -> np.ndarray | None:
    if not world.has_trail:
        return None
    return world.trail_dist <= float(world.cfg.world.trail.width) / 2


def relocation_position(world: World, cfg: DictConfig, here: np.ndarray, away_from: np.ndarray,
                        distance: float) -> np.ndarray | None:
    """The free cell at least ``distance`` m from ``away_from`` nearest to ``here`` (None if none)."""
    xx, yy = _grid_xy(world)
    ok = free_ground(world, cfg) & (np.hypot(xx - away_from[0], yy - away_from[1]) >= distance)
    trail = _on_trail(world)
    if trail is not None and (ok & trail).any():
        ok &= trail  # an operator puts a trail-following robot back on the trail
    if not ok.any():
        return None
    d = np.where(ok, np.hypot(xx - here[0], yy - here[1]), np.inf)
    iy, ix = np.unravel_index(int(np.argmin(d)), d.shape)
    return np.array([xx[iy, ix], yy[iy, ix]])


def free_ray_length(world: World, cfg: DictConfig, xy: np.ndarray, yaw: float, max_len: float,
                    step: float | None = None, border: bool = True) -> float:
    """How far (m, up to ``max_len``) the robot can go straight from ``xy`` along ``yaw`` on drivable
    ground (clearance above ``expert.inflation``, no ditch, inside the world unless ``border`` is False,
    on the trail in trail worlds when it starts there)."""
    step = float(step or world.res)
    s = np.arange(step, max_len + 1e-9, step)
    pts = np.stack([xy[0] + s * np.cos(yaw), xy[1] + s * np.sin(yaw)], axis=1)
    ok = ((world.sample(world.clearance, pts) > float(cfg.expert.inflation))
          & ~world.sample(world.ditch, pts).astype(bool))
    if border:
        ok &= world.inside(pts, 0.5)
    trail = _on_trail(world)
    if trail is not None and world.sample(trail, np.asarray(xy)[None])[0]:
        half = float(world.cfg.world.trail.width) / 2 + float(world.cfg.world.trail.departure_margin)
        ok &= world.sample(world.trail_dist, pts) <= half
    bad = np.nonzero(~ok)[0]
    return float(s[bad[0]] - step) if len(bad) else float(max_len)


def free_heading(world: World, cfg: DictConfig, xy: np.ndarray, away_from: np.ndarray) -> float:
    """Heading (rad) at ``xy`` with the longest free ray among those not facing ``away_from``."""
    mc = cfg.metrics
    n = int(mc.relocate_headings)
    yaws = np.arange(n) * (2 * np.pi / n) - np.pi
    to_hit = np.asarray(away_from, float) - np.asarray(xy, float)
    facing = np.cos(yaws) * to_hit[0] + np.sin(yaws) * to_hit[1]  # > 0: heading towards the point
    if np.hypot(*to_hit) < 1e-6:
        facing = np.zeros(n)
    lengths = np.array([free_ray_length(world, cfg, xy, float(y), float(mc.relocate_ray)) for y in yaws])
    # never towards the point; then the longest ray, ties to the heading most directly away
    score = np.where(facing > 0, -np.inf, lengths - 1e-3 * facing / max(np.hypot(*to_hit), 1e-6))
    return float(yaws[int(np.argmax(score))])


def relocation_pose(world: World, cfg: DictConfig, here: np.ndarray, away_from: np.ndarray,
                    repeat: int = 0) -> np.ndarray:
    """The operator's reset pose (x, y, yaw); falls back to the world start when nothing is free."""
    base = float(cfg.metrics.relocate_distance)
    xy = None
    for k in range(int(repeat), -1, -1):  # the escalated distance first, shorter ones if nothing fits
        xy = relocation_position(world, cfg, np.asarray(here, float)[:2], np.asarray(away_from, float)[:2],
                                 base * (1 + k))
        if xy is not None:
            break
    if xy is None:
        return np.asarray(world.start, float).copy()
    return np.array([xy[0], xy[1], free_heading(world, cfg, xy, np.asarray(away_from, float)[:2])])
