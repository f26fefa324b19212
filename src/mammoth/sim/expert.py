"""Map-aware expert driver: Dijkstra on a traversability cost grid built from privileged maps.

It avoids obstacles (inflated by the robot's half width), prefers smooth ground, avoids ditches,
follows the trail when there is one, and adds a smooth random cost field and speed jitter so that
runs differ."""

from __future__ import annotations

import numpy as np
from omegaconf import DictConfig
from scipy import ndimage, sparse
from scipy.sparse.csgraph import dijkstra

from mammoth.sim.relocate import free_ray_length
from mammoth.sim.vehicle import pure_pursuit
from mammoth.sim.world import World, _smooth_noise

#: ``expert.reactive.side``: the reactive driver's preferred turning side (+1 left, -1 right; None: the side it
#: turned last)
REACTIVE_SIDES: dict[str, float | None] = {"last": None, "left": 1.0, "right": -1.0}


class Planner:
    """Shortest paths on an 8-connected grid whose edge weights are length x mean cell cost."""

    def __init__(self, world: World, cfg: DictConfig | None = None, seed: int = 0) -> None:
        self.world = w = world
        self.cfg = cfg = cfg if cfg is not None else world.cfg
        ec = cfg.expert
        rng = np.random.default_rng(seed + 505)
        step = max(1, round(ec.grid_res / w.res))
        self.step = step
        self.res = w.res * step
        sl = (slice(None, None, step), slice(None, None, step))
        clear = w.clearance[sl]
        rough = ndimage.maximum_filter(w.roughness, size=3)[sl]
        ditch = ndimage.maximum_filter(w.ditch.astype(float), size=3)[sl]
        gy, gx = np.gradient(w.height, w.res)
        slope = np.hypot(gx, gy)[sl]
        n = clear.shape[0]
        self.n = n
        cost = 1.0 + ec.clearance_cost * np.exp(-np.maximum(clear - ec.inflation, 0) / ec.clearance_scale)
        cost += ec.rough_cost * rough + ec.ditch_cost * ditch + ec.slope_cost * slope
        if w.has_trail:
            off = w.trail_dist[sl] > w.cfg.world.trail.width / 2 - 0.3
            cost += ec.offtrail_cost * off
        cost += ec.noise_cost * np.abs(_smooth_noise(rng, n, ec.noise_scale / self.res))
        coords = -w.L + np.arange(n) * self.res
        xx, yy = np.meshgrid(coords, coords)
        blocked = (clear < ec.inflation) | (np.abs(xx) > w.L - 1.0) | (np.abs(yy) > w.L - 1.0)
        self.cost = np.where(blocked, np.inf, cost)
        self.blocked = blocked
        self.graph = self._graph()
        self._goal_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _graph(self) -> sparse.csr_matrix:
        n = self.n
        idx = np.arange(n * n).reshape(n, n)
        rows, cols, wts = [], [], []
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = idx[0:n - dy, max(0, -dx):n - max(0, dx)]
            b = idx[dy:n, max(0, dx):n + min(0, dx)]
            ca, cb = self.cost.ravel()[a.ravel()], self.cost.ravel()[b.ravel()]
            ok = np.isfinite(ca) & np.isfinite(cb)
            length = self.res * np.hypot(dx, dy)
            wt = length * 0.5 * (ca + cb)
            rows += [a.ravel()[ok], b.ravel()[ok]]
            cols += [b.ravel()[ok], a.ravel()[ok]]
            wts += [wt[ok], wt[ok]]
        return sparse.csr_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))),
                                 shape=(n * n, n * n))

    def indices(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest planner-grid indices (iy, ix) of world points ``xy`` (..., 2), clipped to the grid."""
        xy = np.asarray(xy, dtype=float)
        ix = np.clip(np.rint((xy[..., 0] + self.world.L) / self.res).astype(int), 0, self.n - 1)
        iy = np.clip(np.rint((xy[..., 1] + self.world.L) / self.res).astype(int), 0, self.n - 1)
        return iy, ix

    def cell(self, xy: np.ndarray) -> int:
        iy, ix = self.indices(xy)
        return int(iy) * self.n + int(ix)

    def nearest_free(self, xy: np.ndarray) -> int:
        c = self.cell(xy)
        if np.isfinite(self.cost.ravel()[c]):
            return c
        free = np.argwhere(np.isfinite(self.cost))
        iy, ix = divmod(c, self.n)
        j = np.argmin((free[:, 0] - iy) ** 2 + (free[:, 1] - ix) ** 2)
        return int(free[j, 0] * self.n + free[j, 1])

    def cost_to_go(self, goal_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = self.nearest_free(goal_xy)
        if g not in self._goal_cache:
            dist, pred = dijkstra(self.graph, directed=True, indices=g, return_predecessors=True)
            self._goal_cache = {g: (dist, pred)}
        return self._goal_cache[g]

    def plan(self, start_xy: np.ndarray, goal_xy: np.ndarray) -> np.ndarray | None:
        """World-frame path (K, 2) from start to goal, or None if the goal is unreachable."""
        dist, pred = self.cost_to_go(goal_xy)
        s = self.nearest_free(start_xy)
        if not np.isfinite(dist[s]):
            return None
        out = [s]
        while pred[out[-1]] >= 0:
            out.append(int(pred[out[-1]]))
        iy, ix = np.divmod(np.array(out), self.n)
        pts = np.stack([-self.world.L + ix * self.res, -self.world.L + iy * self.res], axis=1)
        pts[0] = start_xy
        if bool(self.cfg.expert.get("shortcut", False)):
            pts = self.shortcut(pts)
        return smooth_path(pts, float(self.cfg.expert.waypoint_spacing))

    def segment_cost(self, a: np.ndarray, b: np.ndarray) -> float:
        """Length x mean cell cost of the straight segment a -> b (inf when it crosses a blocked cell)."""
        length = float(np.hypot(*(b - a)))
        k = max(2, int(np.ceil(length / (0.5 * self.res))) + 1)
        u = np.linspace(0.0, 1.0, k)[:, None]
        return length * float(np.mean(self.cost[self.indices(a[None] + u * (b - a)[None])]))

    def shortcut(self, pts: np.ndarray) -> np.ndarray:
        """Any-angle version of a grid path: from each kept point, jump to the farthest later point whose
        straight segment costs no more than the grid path between them. An 8-connected grid has many
        equally short paths to a goal off its axes (diagonal first or straight first, chosen by tie-breaks),
        which bend the robot sideways for nothing it could see; straight segments bend only for the costs."""
        out, i = [pts[0]], 0
        seg = np.hypot(*np.diff(pts, axis=0).T)
        cell_cost = self.cost[self.indices(pts)]
        along = np.concatenate([[0.0], np.cumsum(seg * 0.5 * (cell_cost[:-1] + cell_cost[1:]))])
        while i < len(pts) - 1:
            j = len(pts) - 1
            with np.errstate(invalid="ignore"):  # inf - inf from a blocked start: no shortcut
                while j > i + 1 and not self._cheaper(self.segment_cost(pts[i], pts[j]), along[j] - along[i]):
                    j -= 1
            out.append(pts[j])
            i = j
        return np.asarray(out)

    @staticmethod
    def _cheaper(straight: float, grid: float) -> bool:
        # a segment through a blocked cell is never taken, nor one from a blocked start (grid is NaN then)
        return bool(np.isfinite(straight) and straight <= grid + 1e-9)

    def path_cost(self, start_xy: np.ndarray, goal_xy: np.ndarray) -> float:
        return float(self.cost_to_go(goal_xy)[0][self.nearest_free(start_xy)])


def smooth_path(pts: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a polyline at ``spacing`` and smooth it lightly (keeps the end points)."""
    if len(pts) < 3:
        return pts
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate([[0], np.cumsum(seg)])
    if s[-1] < spacing:
        return pts[[0, -1]]
    u = np.arange(0, s[-1], spacing)
    u = np.append(u, s[-1])
    res = np.stack([np.interp(u, s, pts[:, 0]), np.interp(u, s, pts[:, 1])], axis=1)
    if len(res) > 4:
        sm = ndimage.uniform_filter1d(res, size=3, axis=0, mode="nearest")
        sm[0], sm[-1] = res[0], res[-1]
        res = sm
    return res


class Expert:
    """Drives a :class:`~mammoth.sim.sim.Simulator` towards a sequence of goals with the planner and the
    pure-pursuit controller. Call :meth:`act` at the control rate; it returns the twist command."""

    def __init__(self, sim, seed: int = 0, goals: list[np.ndarray] | None = None, driver: str | None = None) -> None:
        """``driver`` (``planner`` or ``reactive``) overrides the config's ``expert.driver``."""
        self.driver = str(driver if driver is not None else sim.cfg.expert.get("driver", "planner"))
        if self.driver not in ("planner", "reactive"):
            raise ValueError(f"expert.driver={self.driver!r}; allowed 'planner', 'reactive'")
        self.sim = sim
        self.world = sim.world
        self.cfg = sim.cfg
        self.rng = np.random.default_rng(seed + 606)
        self.planner = Planner(self.world, self.cfg, seed=seed)
        self.goals = list(goals) if goals is not None else []
        self.goal: np.ndarray | None = None
        self.path: np.ndarray | None = None
        self._t_plan = -np.inf
        self._trail_dir = 1
        self._speed_f = 1.0
        self.goals_reached = 0
        self._goal_ahead = False  # the current goal is an ahead_goal (moved on half-way, not reached)
        self._side = 1.0  # expert.driver=reactive: the side (+1 left, -1 right) it turned last

    def next_goal(self) -> np.ndarray:
        """Pick the next goal: the given list first, then the trail's far end (trail worlds), else by
        ``expert.goal_mode``: a random reachable free point at ``expert.goal_distance`` (``random``) or a
        free point straight ahead (``ahead``, see :meth:`ahead_goal`)."""
        self._goal_ahead = False
        if self.goals:
            return np.asarray(self.goals.pop(0), float)
        w, ec = self.world, self.cfg.expert
        here = self.sim.pose()[:2]
        if self._drives_ahead():
            self._goal_ahead = True
            return self.ahead_goal()
        if w.has_trail:
            ends = w.trail_path[[0, -1]]
            far = ends[np.argmax(np.hypot(*(ends - here).T))]
            back = 2.0 * (w.trail_path[-2] - w.trail_path[-1]) if np.allclose(far, ends[-1]) else \
                2.0 * (w.trail_path[1] - w.trail_path[0])
            return far + back / max(np.linalg.norm(back), 1e-6) * 1.0
        free = np.argwhere(~self.planner.blocked)
        for _ in range(50):
            iy, ix = free[self.rng.integers(len(free))]
            g = np.array([-w.L + ix * self.planner.res, -w.L + iy * self.planner.res])
            dd = np.hypot(*(g - here))
            if ec.goal_distance[0] <= dd <= ec.goal_distance[1] and np.isfinite(self.planner.path_cost(here, g)):
                return g
        return w.start[:2].copy()

    def _drives_ahead(self) -> bool:
        return str(self.cfg.expert.goal_mode) == "ahead" and not self.world.has_trail

    def ahead_goal(self) -> np.ndarray:
        """A free point ``expert.ahead_distance`` along the current heading; where that is blocked or off
        the map, the same distance along the smallest turn (steps of ``expert.ahead_turn_step_deg``; the side
        tried first at random, or with ``expert.ahead_side=clearance`` the side whose ray runs free the longer
        (:func:`~mammoth.sim.relocate.free_ray_length`), so that the choice in front of a trunk is one the scan
        shows). Moved on half-way there, so the expert drives through free space and turns
        only for what lies ahead: in exploration mode its labels then depend on what the sensors can see, not
        on a goal they cannot (the ``random`` mode's far goals and detours)."""
        ec = self.cfg.expert
        x, y, yaw = self.sim.pose()
        step = np.deg2rad(float(ec.ahead_turn_step_deg))
        d = float(ec.ahead_distance)
        side = str(ec.get("ahead_side", "random"))
        if side not in ("random", "clearance"):
            raise ValueError(f"expert.ahead_side={side!r}; allowed 'random', 'clearance'")
        turns = [0.0]
        for k in range(1, int(np.pi / step) + 1):
            if side == "clearance":  # the side whose ray runs free the longer: what the LiDAR shows
                left, right = (free_ray_length(self.world, self.cfg, np.array([x, y]), yaw + sgn * k * step, d)
                               for sgn in (1.0, -1.0))
                first = 1.0 if left >= right else -1.0
            else:
                first = 1.0 if self.rng.random() < 0.5 else -1.0
            turns += [first * k * step, -first * k * step]
        for t in turns:
            g = np.array([x + d * np.cos(yaw + t), y + d * np.sin(yaw + t)])
            if np.all(np.abs(g) <= self.world.L - 1.0) and not self.planner.blocked.ravel()[self.planner.cell(g)]:
                return g
        return self.world.start[:2].copy()

    def reactive_heading(self) -> float:
        """The reactive driver's steering choice (rad, relative to the heading; + = left).

        It looks only where the LiDAR looks: rays every ``expert.reactive.step_deg`` across the scanner's
        horizontal field of view (``sensors.lidar.fov_h``), each as long as it runs free
        (:func:`~mammoth.sim.relocate.free_ray_length`) up to ``expert.reactive.range`` m, well inside the
        scanner's range. It keeps straight while straight ahead is free, else takes the ray that scores best
        on free length minus ``turn_cost`` m per radian of turn, a bonus of ``side_bonus`` m on its preferred
        side (no flip-flopping in front of a trunk). When no ray runs ``stop_range`` m it turns on the spot
        (+-90 degrees) to that side. The preferred side (``expert.reactive.side``) is the side it turned last
        (``last``) or a fixed convention (``left`` / ``right``, like keeping to one side of the road). With
        ``last`` the side of a turn for an obstacle dead ahead depends on the driver's history, which no input
        of the policy shows (velocity is the speed alone): a regression of the turn's side from the scan then
        did not generalise to new worlds (held-out r 0.10, ``mammoth-scan-ceiling``) while its magnitude did
        (0.45). With ``border`` false the world's edge, which no sensor shows, does not count as blocked: the
        robot drives out and the operator puts it back (an out-of-bounds intervention), instead of turning
        there for no visible reason. So with a fixed side what it does is a function of what the current scan
        shows, unlike the planner, whose plans use the whole privileged map."""
        rc = self.cfg.expert.reactive
        rule = str(rc.get("side", "last"))
        if rule not in REACTIVE_SIDES:
            raise ValueError(f"expert.reactive.side={rule!r}; allowed {list(REACTIVE_SIDES)}")
        side = REACTIVE_SIDES[rule] or self._side
        x, y, yaw = self.sim.pose()
        half = np.deg2rad(float(self.cfg.sensors.lidar.fov_h) / 2)
        step = np.deg2rad(float(rc.step_deg))
        k = int(np.floor(half / step + 1e-9))
        angles = np.arange(-k, k + 1) * step
        rng_m = float(rc.range)
        border = bool(rc.border)
        free = np.array([free_ray_length(self.world, self.cfg, np.array([x, y]), yaw + a, rng_m, border=border)
                         for a in angles])
        if free[k] >= rng_m:  # straight ahead is free
            choice = 0.0
        elif free.max() < float(rc.stop_range):
            choice = side * np.pi / 2
        else:
            score = np.minimum(free, rng_m) - float(rc.turn_cost) * np.abs(angles)
            score += float(rc.side_bonus) * (np.sign(angles) == side)
            choice = float(angles[int(np.argmax(score))])
        if choice != 0.0:
            self._side = float(np.sign(choice))
        return choice

    def _reactive_path(self) -> np.ndarray:
        """A straight path along :meth:`reactive_heading`, sampled at ``expert.waypoint_spacing``."""
        x, y, yaw = self.sim.pose()
        heading = yaw + self.reactive_heading()
        sp = float(self.cfg.expert.waypoint_spacing)
        s = sp * np.arange(0, int(np.ceil(float(self.cfg.expert.reactive.range) / sp)) + 1)
        return np.stack([x + s * np.cos(heading), y + s * np.sin(heading)], axis=1)

    def intended_path(self, horizon_s: float, dt: float) -> np.ndarray:
        """What the expert means to drive next: ``[K+1, 4]`` rows of (time offset s, x, y, yaw), from the
        current pose (row 0) for ``horizon_s`` in steps of ``dt``.

        A kinematic rollout of the pure-pursuit controller along the current :attr:`path` at the current
        speed, with no new sensing or replanning: the plan behind the command :meth:`act` just returned.
        Recorded as the ``plan`` topic (``recorder.plan``), it is the label of ``preprocess labels.source:
        plan``: unlike the odometry that follows, it holds none of the decisions taken later from scans the
        robot has not yet seen, and it is the expert's label of the state reached even during a DART burst."""
        x, y, yaw = (float(v) for v in self.sim.pose())
        steps = int(round(float(horizon_s) / float(dt)))
        out = np.zeros((steps + 1, 4))
        out[0] = (0.0, x, y, yaw)
        speed = self.cfg.controller.speed * self._speed_f
        for k in range(1, steps + 1):
            v, w = (0.0, 0.0) if self.path is None else pure_pursuit(self.cfg, np.array([x, y, yaw]), self.path,
                                                                     speed=speed)[:2]
            # midpoint rule: exact on straight lines, second-order on arcs
            mid = yaw + 0.5 * w * dt
            x, y, yaw = x + v * dt * np.cos(mid), y + v * dt * np.sin(mid), yaw + w * dt
            out[k] = (k * dt, x, y, yaw)
        return out

    def replan(self) -> None:
        self._t_plan = -np.inf

    def perturbed(self) -> None:
        """The executed command was just perturbed (a DART burst ended). In ``ahead`` mode with
        ``expert.ahead_reaim`` the goal is re-aimed along the heading the robot now has: the recovery then
        steers around what lies ahead of the robot as it stands, instead of back to the heading it had before
        the burst, which no sensor shows."""
        if self._goal_ahead and bool(self.cfg.expert.get("ahead_reaim", False)):
            self.goal = self.ahead_goal()
            self.replan()

    def act(self) -> tuple[float, float]:
        ec = self.cfg.expert
        pose = self.sim.pose()
        if self.driver == "reactive" and not self.goals and self.goal is None:
            # no goal to reach (exploration): steer by the scan at every call, with the planner's speed jitter
            if self.sim.t - self._t_plan >= ec.replan_period:
                self._t_plan = self.sim.t
                self._speed_f = float(np.clip(1.0 + ec.speed_jitter * self.rng.standard_normal(), 0.7, 1.3))
            self.path = self._reactive_path()
            v, w, _ = pure_pursuit(self.cfg, pose, self.path, speed=self.cfg.controller.speed * self._speed_f)
            return v, w
        # ahead mode moves its goal on half-way there (a fixed goal per stretch keeps the detour around an
        # obstacle on one side; re-aiming at every replan made the plan flip sides in front of a trunk)
        reach = float(ec.ahead_distance) / 2 if self._goal_ahead else ec.goal_radius
        if self.goal is None or np.hypot(*(pose[:2] - self.goal)) < reach:
            if self.goal is not None:
                self.goals_reached += 1
            self.goal = self.next_goal()
            self._t_plan = -np.inf
        if self.sim.t - self._t_plan >= ec.replan_period or self.path is None:
            self.path = self.planner.plan(pose[:2], self.goal)
            self._t_plan = self.sim.t
            self._speed_f = float(np.clip(1.0 + ec.speed_jitter * self.rng.standard_normal(), 0.7, 1.3))
            if self.path is None:  # unreachable from here: choose another goal
                self.goal = None
                return 0.0, 0.0
        v, w, _ = pure_pursuit(self.cfg, pose, self.path, speed=self.cfg.controller.speed * self._speed_f)
        return v, w
