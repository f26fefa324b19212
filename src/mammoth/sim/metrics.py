"""Metric bookkeeping from privileged simulator state: CR, UB and SR as the paper defines them.

Definitions (all from simulator ground truth, never from the policy's sensors):

* **Autonomous time**: simulated time while the policy is in control. The settle period after every
  reset to a safe pose (``recovery``) is excluded, as is the reset itself (instantaneous).
* **Collision**: a contact between any vehicle geom (chassis, mast, wheels) and a solid obstacle geom
  (trunk, rock, log, bush) that starts after at least ``sensors.contact_debounce`` s without such
  contact. One continuous or bouncing contact is one collision. After a collision the operator relocates
  the vehicle (:mod:`mammoth.sim.relocate`): to free ground at least ``metrics.relocate_distance`` m from
  the contact point and ``metrics.safe_pose_clearance`` m from every obstacle, heading into free space
  away from the obstacle. That relocation is an operator intervention (``collision_relocation``).
* **CR** = collisions / autonomous minutes. **Distinct collision sites**: collision positions clustered
  with single linkage at ``metrics.collision_site_radius`` m (one obstacle hit again and again is one
  site), reported beside CR so that one obstacle cannot pass for a generally unsafe policy.
* **Distance driven** sums the path's steps within autonomous time; the jump of a reset is not driving.
* **Undesirable behaviour (UB)**, counted as events:
  - ``trail_departure``: in a trail world, the vehicle centre goes farther than half the trail width +
    ``world.trail.departure_margin`` from the centreline after having been on the trail (the trail is
    the clearly safer terrain). It must get back on the trail before another departure counts.
  - ``rough_entry`` / ``ditch_entry``: the centre enters a rough patch (roughness map above
    ``world.rough.threshold``) or a ditch while smooth, obstacle-free ground exists within
    ``metrics.alt_radius`` m (a safer alternative was clearly available). A new entry needs the vehicle
    to have been ``metrics.rough_exit_distance`` m outside first.
  - interventions ``stuck`` (commanded >0.2 m/s but slower than ``metrics.stuck_speed`` for
    ``metrics.stuck_time`` s), ``flipped`` (chassis up-vector z below ``metrics.flip_cos``) and
    ``out_of_bounds`` (left the world): the operator would take over; the vehicle is reset;
  - ``collision_relocation``: the operator's relocation after each collision (a manual takeover too,
    as the paper counts them), so UB is at least CR with the default reset-on-collision.
  **UB** = these events / autonomous minutes, like CR: the one unit every report and table uses. The paper
  reports a "mean number" of such events over drives of fixed length (40 min per condition in Table I,
  12 min in Tables II-IV) without a time base; per minute makes runs of any length comparable. The
  per-run event count (``UB`` in :meth:`MetricTracker.summary`, with ``UB_per_minute`` beside it) is raw
  bookkeeping for pooling, not a reported figure.
* **SR** = share of goal-navigation runs whose vehicle centre came within ``metrics.goal_radius`` m of
  the final goal before the run's time limit.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from omegaconf import DictConfig
from scipy import ndimage

from mammoth.sim.world import World

UB_KINDS = ("trail_departure", "rough_entry", "ditch_entry", "stuck", "flipped", "out_of_bounds",
            "collision_relocation")
#: events that make the operator take over (the caller must reset the vehicle)
INTERVENTIONS = ("stuck", "flipped", "out_of_bounds")
#: every operator takeover: the interventions plus the relocation after a collision
OPERATOR_TAKEOVERS = (*INTERVENTIONS, "collision_relocation")


def collision_sites(points: Iterable[Iterable[float]], radius: float) -> int:
    """Number of distinct sites among collision positions: single-linkage clusters whose members lie
    within ``radius`` m of another member (so a chain of hits along one log is one site)."""
    p = np.asarray(list(points), float).reshape(-1, 2)
    if len(p) == 0:
        return 0
    parent = list(range(len(p)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
    for i, j in zip(*np.nonzero(np.triu(d <= radius, k=1))):
        parent[root(int(i))] = root(int(j))
    return len({root(i) for i in range(len(p))})


def path_distance(path: Iterable[tuple[float, float, float]], breaks: Iterable[int] = (),
                  max_step: float = 1.0) -> float:
    """Metres driven along ``path`` ((t, x, y) samples): the steps into the indices in ``breaks`` (the first
    sample after a reset) and any step longer than ``max_step`` (a jump) are not driving."""
    p = np.array([(x, y) for _, x, y in path], float).reshape(-1, 2)
    if len(p) < 2:
        return 0.0
    steps = np.hypot(*np.diff(p, axis=0).T)
    keep = steps < max_step
    b = np.array([i - 1 for i in breaks if 0 < i < len(p)], int)
    keep[b] = False
    return float(steps[keep].sum())


@dataclass
class Event:
    """A metric event at simulated time ``t`` and world position (x, y)."""

    t: float
    kind: str
    x: float
    y: float
    detail: str = ""


@dataclass
class MetricTracker:
    """Accumulates events and autonomous time for one run. Feed it with :meth:`update` (terrain,
    interventions) and :meth:`add_collision`; read :meth:`summary`. After an intervention it counts
    nothing until the vehicle is reset (:meth:`pause`, which every :meth:`Simulator.reset` calls)."""

    world: World
    cfg: DictConfig
    events: list[Event] = field(default_factory=list)
    autonomous_time: float = 0.0
    recovery_time: float = 0.0
    path: list[tuple[float, float, float]] = field(default_factory=list)
    #: indices into ``path`` of the first sample after each reset (the step into it is a jump, not driving)
    path_breaks: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        w, mc = self.world, self.cfg.metrics
        free = (w.clearance > self.cfg.expert.inflation) & ~w.rough_mask() & ~w.ditch
        r = int(np.ceil(mc.alt_radius / w.res))
        yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
        self.alt_ok = ndimage.binary_dilation(free, structure=(xx**2 + yy**2) <= r * r)
        self.reset_state()

    def reset_state(self) -> None:
        """Forget per-episode terrain state (after a reset the vehicle starts fresh)."""
        self._on_trail = False
        self._in_rough = False
        self._in_ditch = False
        self._last_rough: np.ndarray | None = None
        self._last_ditch: np.ndarray | None = None
        self._stuck_t = 0.0
        self._pause = 0.0
        # An intervention hands the vehicle to the operator until the caller resets it: until then nothing
        # is autonomous and nothing is counted again (a vehicle outside the world used to log
        # out_of_bounds at every metric tick of the control period, two events for one takeover).
        self._taken_over = False

    def pause(self, seconds: float) -> None:
        """Exclude the next ``seconds`` of simulated time (recovery after a reset)."""
        self._pause = max(self._pause, float(seconds))
        if self.path and (not self.path_breaks or self.path_breaks[-1] != len(self.path)):
            self.path_breaks.append(len(self.path))
        self.reset_state_keep_pause()

    def reset_state_keep_pause(self) -> None:
        p = self._pause
        self.reset_state()
        self._pause = p

    @property
    def recovering(self) -> bool:
        return self._pause > 0

    def add_collision(self, t: float, xy: Iterable[float], kind: str) -> Event:
        x, y = (float(v) for v in xy)
        ev = Event(t, "collision", x, y, kind)
        self.events.append(ev)
        return ev

    def add_relocation(self, t: float, from_xy: Iterable[float], to_pose: Iterable[float]) -> Event:
        """Log the operator's relocation after a collision (an intervention, part of UB)."""
        x, y = (float(v) for v in from_xy)
        to = [float(v) for v in to_pose]
        ev = Event(float(t), "collision_relocation", x, y, f"to ({to[0]:.2f}, {to[1]:.2f}, yaw {to[2]:.2f})")
        self.events.append(ev)
        return ev

    def update(self, t: float, dt: float, xy: np.ndarray, up_z: float, speed: float, cmd_speed: float) -> list[Event]:
        """Advance by ``dt`` at time ``t`` with the vehicle at ``xy``; returns new events (interventions
        in the list mean the caller must reset the vehicle)."""
        if self._pause > 0:
            self._pause -= dt
            self.recovery_time += dt
            return []
        if self._taken_over:
            self.recovery_time += dt
            return []
        self.autonomous_time += dt
        w, mc = self.world, self.cfg.metrics
        xy = np.asarray(xy, float)
        self.path.append((float(t), float(xy[0]), float(xy[1])))
        new: list[Event] = []

        def emit(kind: str, detail: str = "") -> None:
            ev = Event(float(t), kind, float(xy[0]), float(xy[1]), detail)
            self.events.append(ev)
            new.append(ev)
            self._taken_over = self._taken_over or kind in INTERVENTIONS

        if not w.inside(xy, margin=0.3):
            emit("out_of_bounds")
            return new
        if w.has_trail:
            d = float(w.sample(w.trail_dist, xy))
            half = w.cfg.world.trail.width / 2
            if d <= half:
                self._on_trail = True
            elif self._on_trail and d > half + w.cfg.world.trail.departure_margin:
                self._on_trail = False
                emit("trail_departure", f"{d:.2f} m from centreline")
        alt = bool(w.sample(self.alt_ok, xy))
        rough = bool(w.sample(w.roughness, xy) > w.cfg.world.rough.threshold)
        self._in_rough, self._last_rough = self._entry(rough, self._in_rough, self._last_rough, xy, alt,
                                                       "rough_entry", emit)
        ditch = bool(w.sample(w.ditch, xy))
        self._in_ditch, self._last_ditch = self._entry(ditch, self._in_ditch, self._last_ditch, xy, alt,
                                                       "ditch_entry", emit)
        if cmd_speed > 0.2 and speed < mc.stuck_speed:
            self._stuck_t += dt
            if self._stuck_t >= mc.stuck_time:
                emit("stuck")
                self._stuck_t = 0.0
        else:
            self._stuck_t = 0.0
        if up_z < mc.flip_cos and not self._taken_over:
            emit("flipped", f"up_z={up_z:.2f}")
        return new

    def _entry(self, inside: bool, state: bool, last: np.ndarray | None, xy: np.ndarray, alt: bool, kind: str,
               emit) -> tuple[bool, np.ndarray | None]:
        if inside:
            if not state and alt:
                emit(kind)
            return True, xy.copy()
        if state and last is not None and np.hypot(*(xy - last)) >= self.cfg.metrics.rough_exit_distance:
            return False, None
        return state, last

    def count(self, kind: str) -> int:
        return sum(e.kind == kind for e in self.events)

    def summary(self) -> dict[str, Any]:
        """CR, UB (count and per minute) with a breakdown, autonomous minutes and distance driven."""
        minutes = self.autonomous_time / 60.0
        coll = self.count("collision")
        ub = {k: self.count(k) for k in UB_KINDS}
        dist = path_distance(self.path, self.path_breaks)
        sites = collision_sites([(e.x, e.y) for e in self.events if e.kind == "collision"],
                                float(self.cfg.metrics.get("collision_site_radius", 1.5)))
        return {"autonomous_minutes": minutes, "recovery_seconds": self.recovery_time, "collisions": coll,
                "collision_sites": sites, "CR": coll / minutes if minutes > 0 else 0.0, "UB": int(sum(ub.values())),
                "UB_per_minute": sum(ub.values()) / minutes if minutes > 0 else 0.0, "UB_breakdown": ub,
                "interventions": int(sum(ub[k] for k in OPERATOR_TAKEOVERS)), "distance_m": dist,
                "distance_per_minute": dist / minutes if minutes > 0 else 0.0}

    def events_as_dicts(self) -> list[dict[str, Any]]:
        return [asdict(e) for e in self.events]


def success_rate(outcomes: Iterable[bool]) -> float:
    """SR: share of navigation runs that reached their goal (0 for no runs)."""
    o = list(outcomes)
    return float(np.mean(o)) if o else 0.0
