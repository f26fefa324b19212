"""Procedural, seeded off-road worlds: heightfield terrain, trails, rough patches, ditches, obstacles.

Grid convention: every map is an ``(n, n)`` array indexed ``[iy, ix]`` on the heightfield vertices,
``x = -L + ix * res`` and ``y = -L + iy * res``; this is MuJoCo's hfield layout (row index along +y).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf
from scipy import ndimage

from mammoth.sim.config import load_config

GROUND_MATERIALS = ("grass", "trail", "leaves", "gravel", "mud")
GRASS, TRAIL, LEAVES, GRAVEL, MUD = range(5)
OBSTACLE_KINDS = ("trunk", "rock", "log", "bush")


@dataclass
class Obstacle:
    """One obstacle. ``size`` is (radius, half-height) for trunks, ellipsoid radii for rocks/bushes and
    (radius, half-length) for logs. ``footprint`` lists (x, y, r) discs used for clearance maps."""

    kind: str
    pos: np.ndarray
    size: tuple[float, ...]
    yaw: float = 0.0
    fromto: np.ndarray | None = None
    footprint: list[tuple[float, float, float]] = field(default_factory=list)


@dataclass
class World:
    """A generated world: terrain maps, obstacles and the start pose (privileged simulator state)."""

    cfg: DictConfig
    seed: int
    biome: str
    L: float
    res: float
    height: np.ndarray          # (n, n) metres
    roughness: np.ndarray       # (n, n) 0..1 rough-patch membership
    ditch: np.ndarray           # (n, n) bool
    trail_dist: np.ndarray | None  # (n, n) distance to the trail centreline (m) or None
    trail_path: np.ndarray | None  # (K, 2) centreline
    material: np.ndarray        # (n, n) int ground material label (GROUND_MATERIALS)
    ground_temp: np.ndarray     # (n, n) kelvin
    obstacles: list[Obstacle]
    start: np.ndarray           # (x, y, yaw)
    clearance: np.ndarray       # (n, n) distance to the nearest obstacle footprint (m)

    @property
    def n(self) -> int:
        return self.height.shape[0]

    @property
    def has_trail(self) -> bool:
        return self.trail_dist is not None

    def to_index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest grid indices (iy, ix) of world points ``xy`` (..., 2), clipped to the grid."""
        xy = np.asarray(xy, dtype=float)
        ix = np.clip(np.rint((xy[..., 0] + self.L) / self.res).astype(int), 0, self.n - 1)
        iy = np.clip(np.rint((xy[..., 1] + self.L) / self.res).astype(int), 0, self.n - 1)
        return iy, ix

    def sample(self, grid: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Nearest-cell lookup of a map at world points."""
        iy, ix = self.to_index(xy)
        return grid[iy, ix]

    def height_at(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Bilinear terrain height (same triangulation-free interpolation as used by the LiDAR)."""
        return bilinear(self.height, self.L, self.res, np.asarray(x, float), np.asarray(y, float))

    def on_trail(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray | bool:
        """Whether points lie on the trail (within half width + margin)."""
        if self.trail_dist is None:
            return np.zeros(np.shape(xy)[:-1], bool) if np.ndim(xy) > 1 else False
        return self.sample(self.trail_dist, xy) <= self.cfg.world.trail.width / 2 + margin

    def rough_mask(self) -> np.ndarray:
        return self.roughness > self.cfg.world.rough.threshold

    def inside(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        xy = np.asarray(xy)
        return np.all(np.abs(xy) <= self.L - margin, axis=-1)

    def summary(self) -> dict[str, Any]:
        kinds = {k: sum(o.kind == k for o in self.obstacles) for k in OBSTACLE_KINDS}
        return {"seed": self.seed, "biome": self.biome, "size_m": 2 * self.L, "trail": self.has_trail,
                "obstacles": kinds, "rough_share": float(self.rough_mask().mean()),
                "ditch_share": float(self.ditch.mean())}


def bilinear(grid: np.ndarray, L: float, res: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of a vertex grid at world coordinates (clamped at the border)."""
    n = grid.shape[0]
    fx = np.clip((x + L) / res, 0, n - 1 - 1e-9)
    fy = np.clip((y + L) / res, 0, n - 1 - 1e-9)
    ix = fx.astype(np.int64)
    iy = fy.astype(np.int64)
    tx = fx - ix
    ty = fy - iy
    g00 = grid[iy, ix]
    g01 = grid[iy, ix + 1]
    g10 = grid[iy + 1, ix]
    g11 = grid[iy + 1, ix + 1]
    return (g00 * (1 - tx) + g01 * tx) * (1 - ty) + (g10 * (1 - tx) + g11 * tx) * ty


def _smooth_noise(rng: np.random.Generator, n: int, sigma_cells: float) -> np.ndarray:
    """Unit-std Gaussian-filtered white noise (wrap mode avoids border artefacts)."""
    f = ndimage.gaussian_filter(rng.standard_normal((n, n)), sigma_cells, mode="wrap")
    return f / (f.std() + 1e-12)


def _disc_mask(xx: np.ndarray, yy: np.ndarray, cx: float, cy: float, rx: float, ry: float, ang: float) -> np.ndarray:
    c, s = np.cos(ang), np.sin(ang)
    u = (xx - cx) * c + (yy - cy) * s
    v = -(xx - cx) * s + (yy - cy) * c
    return (u / rx) ** 2 + (v / ry) ** 2


def generate_world(seed: int, biome: str | None = None, cfg: DictConfig | None = None) -> World:
    """Generate a world deterministically from ``seed`` (and the biome preset / config)."""
    cfg = cfg if cfg is not None else load_config(biome)
    if biome is not None and cfg.world.biome != biome:
        # Another biome than the config's: take that preset's world section, keep the rest of ``cfg``.
        keep = OmegaConf.create({k: v for k, v in cfg.items() if k != "world"})
        cfg = load_config(biome, overrides=keep)
    wc = cfg.world
    rng = np.random.default_rng(int(seed))
    L, res = float(wc.half_extent), float(wc.resolution)
    n = round(2 * L / res) + 1
    coords = -L + np.arange(n) * res
    xx, yy = np.meshgrid(coords, coords)  # [iy, ix]

    # Gentle relief: a few octaves of smooth noise.
    h = np.zeros((n, n))
    for wl, w in zip(wc.relief.wavelengths, wc.relief.weights):
        h += w * _smooth_noise(rng, n, wl / (2.5 * res))
    h *= wc.relief.amplitude / (np.abs(h).max() + 1e-9)
    h += wc.micro_relief * _smooth_noise(rng, n, 0.6)

    material = np.full((n, n), GRASS, dtype=np.int8)
    litter = _smooth_noise(rng, n, 1.2 / res)
    material[litter > np.quantile(litter, 1.0 - float(wc.leaf_litter))] = LEAVES

    # Start pose and trail.
    trail_dist = None
    trail_path = None
    if wc.trail.enabled:
        m = wc.trail.margin
        k = int(wc.trail.control_points)
        cx = np.linspace(-L + m, L - m, k)
        cy = np.cumsum(rng.normal(0, wc.trail.lateral_wander / np.sqrt(k), k))
        cy = np.clip(cy - cy.mean() + rng.uniform(-L / 4, L / 4), -L + m + 2, L - m - 2)
        t = np.linspace(0, 1, k)
        ts = np.linspace(0, 1, 400)
        from scipy.interpolate import CubicSpline

        spx, spy = CubicSpline(t, cx), CubicSpline(t, cy)
        trail_path = np.stack([spx(ts), spy(ts)], axis=1)
        if rng.random() < 0.5:  # either direction, and either axis orientation
            trail_path = trail_path[::-1].copy()
        if rng.random() < 0.5:
            trail_path = trail_path[:, ::-1].copy()
        centre = np.zeros((n, n), bool)
        iy = np.clip(np.rint((trail_path[:, 1] + L) / res).astype(int), 0, n - 1)
        ix = np.clip(np.rint((trail_path[:, 0] + L) / res).astype(int), 0, n - 1)
        centre[iy, ix] = True
        trail_dist = ndimage.distance_transform_edt(~centre) * res
        on = trail_dist <= wc.trail.width / 2
        # The trail surface is smoother than the surrounding ground: blend towards a smoothed copy.
        hs = ndimage.gaussian_filter(h, wc.trail.smooth_sigma / res)
        blend = np.clip(1.0 - (trail_dist - wc.trail.width / 2) / 0.6, 0, 1)
        h = blend * hs + (1 - blend) * h
        material[on] = TRAIL
        d0 = trail_path[1] - trail_path[0]
        start = np.array([trail_path[0, 0], trail_path[0, 1], np.arctan2(d0[1], d0[0])])
    else:
        r = L - 3.0
        ang = rng.uniform(-np.pi, np.pi)
        sx, sy = 0.8 * r * np.cos(ang), 0.8 * r * np.sin(ang)
        start = np.array([sx, sy, np.arctan2(-sy, -sx) + rng.normal(0, 0.3)])

    # Rough patches: bumpy gravel that shakes the vehicle.
    roughness = np.zeros((n, n))
    bumps = _smooth_noise(rng, n, wc.rough.correlation / res)
    for _ in range(int(wc.rough.count)):
        if trail_path is not None:
            i = rng.integers(len(trail_path) // 6, 5 * len(trail_path) // 6)
            p = trail_path[i]
            tang = trail_path[min(i + 1, len(trail_path) - 1)] - trail_path[max(i - 1, 0)]
            nrm = np.array([-tang[1], tang[0]]) / (np.linalg.norm(tang) + 1e-9)
            rad = rng.uniform(*wc.rough.radius)
            off = wc.trail.width / 2 + rad * 0.9 + wc.rough.near_trail_offset * rng.uniform(0, 0.3)
            c = p + nrm * off * rng.choice([-1, 1])
        else:
            c = rng.uniform(-L + 3, L - 3, 2)
            rad = rng.uniform(*wc.rough.radius)
        if np.hypot(*(c - start[:2])) < rad + 2.0:
            continue
        q = _disc_mask(xx, yy, c[0], c[1], rad, rad * rng.uniform(0.6, 1.0), rng.uniform(0, np.pi))
        roughness = np.maximum(roughness, np.clip(1.5 * (1 - q), 0, 1))
    if trail_dist is not None:  # rough ground never covers the trail itself
        roughness[trail_dist <= wc.trail.width / 2 + 0.1] = 0.0
    h += roughness * wc.rough.amplitude * bumps
    material[roughness > wc.rough.threshold] = GRAVEL

    # Ditches: Gaussian grooves across the ground, off the trail.
    ditch_depth = np.zeros((n, n))
    for _ in range(int(wc.ditch.count)):
        for _try in range(20):
            c = rng.uniform(-L + 4, L - 4, 2)
            if np.hypot(*(c - start[:2])) > 5.0 and (trail_dist is None or trail_dist[
                    int((c[1] + L) / res), int((c[0] + L) / res)] > wc.ditch.length[1] / 2 + 1.5):
                break
        ln = rng.uniform(*wc.ditch.length)
        a = rng.uniform(0, np.pi)
        u = (xx - c[0]) * np.cos(a) + (yy - c[1]) * np.sin(a)
        v = -(xx - c[0]) * np.sin(a) + (yy - c[1]) * np.cos(a)
        along = np.clip(1.0 - np.maximum(np.abs(u) - ln / 2, 0) / 0.8, 0, 1)
        prof = wc.ditch.depth * np.exp(-0.5 * (v / (wc.ditch.width / 3)) ** 2) * along
        if trail_dist is not None:
            prof *= np.clip((trail_dist - wc.trail.width / 2 - 0.5) / 1.0, 0, 1)
        ditch_depth = np.maximum(ditch_depth, prof)
    h -= ditch_depth
    ditch = ditch_depth > wc.ditch.threshold
    material[ditch] = MUD

    obstacles = _place_obstacles(cfg, rng, h, L, res, start, trail_dist)

    clearance = clearance_map(obstacles, n, L, res)

    temps = np.array([cfg.materials[m].temperature for m in GROUND_MATERIALS])
    ground_temp = temps[material] + cfg.materials.thermal_noise * _smooth_noise(rng, n, 0.5 / res)
    return World(cfg=cfg, seed=int(seed), biome=str(wc.biome), L=L, res=res, height=h, roughness=roughness,
                 ditch=ditch, trail_dist=trail_dist, trail_path=trail_path, material=material,
                 ground_temp=ground_temp, obstacles=obstacles, start=start, clearance=clearance)


def clearance_map(obstacles: list[Obstacle], n: int, L: float, res: float) -> np.ndarray:
    """Distance (m) from every grid vertex to the nearest obstacle footprint disc."""
    occ = np.zeros((n, n), bool)
    disc_r = np.zeros((n, n))
    for o in obstacles:
        for (fx, fy, fr) in o.footprint:
            iy, ix = round((fy + L) / res), round((fx + L) / res)
            if 0 <= iy < n and 0 <= ix < n:
                occ[iy, ix] = True
                disc_r[iy, ix] = max(disc_r[iy, ix], fr)
    if not occ.any():
        return np.full((n, n), 1e6)
    dist, (iiy, iix) = ndimage.distance_transform_edt(~occ, return_indices=True)
    return np.maximum(dist * res - disc_r[iiy, iix], 0.0)


def custom_world(cfg: DictConfig | None = None, start: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 trunks: list[tuple[float, float, float]] = (), rough_patches: list[tuple[float, float, float]] = (),
                 trail: np.ndarray | None = None, seed: int = 0, half_extent: float | None = None) -> World:
    """A flat, hand-made world for tests and demos: trunks (x, y, radius), round rough patches
    (x, y, radius) and an optional trail centreline (K, 2)."""
    cfg = cfg if cfg is not None else load_config("clear_trail" if trail is not None else "cluttered_forest")
    wc = cfg.world
    rng = np.random.default_rng(seed)
    L = float(half_extent or wc.half_extent)
    res = float(wc.resolution)
    n = round(2 * L / res) + 1
    coords = -L + np.arange(n) * res
    xx, yy = np.meshgrid(coords, coords)
    h = np.zeros((n, n))
    material = np.full((n, n), GRASS, dtype=np.int8)
    trail_dist = None
    if trail is not None:
        centre = np.zeros((n, n), bool)
        tp = np.asarray(trail, float)
        seg = np.concatenate([np.linspace(tp[i], tp[i + 1], 50) for i in range(len(tp) - 1)])
        iy = np.clip(np.rint((seg[:, 1] + L) / res).astype(int), 0, n - 1)
        ix = np.clip(np.rint((seg[:, 0] + L) / res).astype(int), 0, n - 1)
        centre[iy, ix] = True
        trail_dist = ndimage.distance_transform_edt(~centre) * res
        material[trail_dist <= wc.trail.width / 2] = TRAIL
        trail = seg
    roughness = np.zeros((n, n))
    bumps = _smooth_noise(rng, n, wc.rough.correlation / res)
    for (cx, cy, r) in rough_patches:
        q = ((xx - cx) ** 2 + (yy - cy) ** 2) / r**2
        roughness = np.maximum(roughness, np.clip(1.5 * (1 - q), 0, 1))
    h += roughness * wc.rough.amplitude * bumps
    material[roughness > wc.rough.threshold] = GRAVEL
    obstacles = []
    for (x, y, r) in trunks:
        hh = 3.0
        obstacles.append(Obstacle("trunk", np.array([x, y, hh - 0.1]), (r, hh), footprint=[(x, y, r)]))
    temps = np.array([cfg.materials[m].temperature for m in GROUND_MATERIALS])
    return World(cfg=cfg, seed=int(seed), biome=str(wc.biome), L=L, res=res, height=h, roughness=roughness,
                 ditch=np.zeros((n, n), bool), trail_dist=trail_dist, trail_path=trail, material=material,
                 ground_temp=temps[material].astype(float), obstacles=obstacles, start=np.asarray(start, float),
                 clearance=clearance_map(obstacles, n, L, res))


def _place_obstacles(cfg: DictConfig, rng: np.random.Generator, h: np.ndarray, L: float, res: float,
                     start: np.ndarray, trail_dist: np.ndarray | None) -> list[Obstacle]:
    oc = cfg.world.obstacles
    area = (2 * L) ** 2
    placed: list[Obstacle] = []
    discs: list[tuple[float, float, float]] = []

    def hz(x: float, y: float) -> float:
        return float(bilinear(h, L, res, np.array(x), np.array(y)))

    def ok(fp: list[tuple[float, float, float]]) -> bool:
        for (x, y, r) in fp:
            if abs(x) > L - oc.border or abs(y) > L - oc.border:
                return False
            if np.hypot(x - start[0], y - start[1]) < oc.keepout_start + r:
                return False
            if trail_dist is not None:
                iy, ix = round((y + L) / res), round((x + L) / res)
                if trail_dist[iy, ix] < cfg.world.trail.width / 2 + oc.trail_clearance + r:
                    return False
            for (px, py, pr) in discs:
                if np.hypot(x - px, y - py) < r + pr + oc.min_gap:
                    return False
        return True

    order = [("trunk", oc.trunks), ("log", oc.logs), ("rock", oc.rocks), ("bush", oc.bushes)]
    for kind, kc in order:
        count = int(rng.poisson(kc.density * area))
        for _ in range(count):
            for _try in range(30):
                x, y = rng.uniform(-L, L, 2)
                if kind == "trunk":
                    r = rng.uniform(*kc.radius)
                    hh = rng.uniform(*kc.height) / 2
                    fp = [(x, y, r)]
                    if ok(fp):
                        z = hz(x, y) + hh - 0.1
                        placed.append(Obstacle("trunk", np.array([x, y, z]), (r, hh), footprint=fp))
                        break
                elif kind == "rock":
                    r = rng.uniform(*kc.radius)
                    rr = (r, r * rng.uniform(0.6, 1.0), r * rng.uniform(0.4, 0.8))
                    fp = [(x, y, max(rr[:2]))]
                    if ok(fp):
                        z = hz(x, y) + 0.3 * rr[2]
                        placed.append(Obstacle("rock", np.array([x, y, z]), rr, yaw=rng.uniform(0, np.pi),
                                               footprint=fp))
                        break
                elif kind == "bush":
                    r = rng.uniform(*kc.radius)
                    rr = (r, r * rng.uniform(0.7, 1.0), r * rng.uniform(0.6, 0.9))
                    fp = [(x, y, max(rr[:2]))]
                    if ok(fp):
                        z = hz(x, y) + 0.6 * rr[2]
                        placed.append(Obstacle("bush", np.array([x, y, z]), rr, yaw=rng.uniform(0, np.pi),
                                               footprint=fp))
                        break
                else:  # log
                    r = rng.uniform(*kc.radius)
                    hl = rng.uniform(*kc.length) / 2
                    a = rng.uniform(0, np.pi)
                    d = np.array([np.cos(a), np.sin(a)])
                    m = max(2, int(np.ceil(2 * hl / r / 2)))
                    fp = [(x + d[0] * s, y + d[1] * s, r) for s in np.linspace(-hl, hl, m)]
                    if ok(fp):
                        p0 = np.array([x - d[0] * hl, y - d[1] * hl])
                        p1 = np.array([x + d[0] * hl, y + d[1] * hl])
                        ft = np.array([*p0, hz(*p0) + 0.8 * r, *p1, hz(*p1) + 0.8 * r])
                        placed.append(Obstacle("log", np.array([x, y, (ft[2] + ft[5]) / 2]), (r, hl), yaw=a,
                                               fromto=ft, footprint=fp))
                        break
            else:
                continue
            discs.extend(placed[-1].footprint)
    return placed


def split_seed(split: str, index: int, cfg: DictConfig | None = None) -> tuple[int, str]:
    """World seed and biome for the ``index``-th world of a split (``train``, ``val``, ``test``, ``gnm``).

    The splits' seeds come from disjoint ranges in ``conf/sim/default.yaml`` (``splits``), so held-out
    test worlds are never seen in training data, nor in closed-loop model selection (``val``). Biomes cycle
    through the split's list.
    """
    cfg = cfg if cfg is not None else load_config()
    if split not in cfg.splits:
        raise ValueError(f"unknown world split {split!r}; the simulator config has {sorted(cfg.splits)}")
    sc = cfg.splits[split]
    seed = int(sc.seed_start) + int(index)
    if seed > int(sc.seed_end):
        raise ValueError(f"index {index} outside the {split} seed range")
    return seed, str(sc.biomes[index % len(sc.biomes)])
