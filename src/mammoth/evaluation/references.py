"""Drivers for closed-loop evaluation: a trained policy and the reference drivers every report shows.

Every driver has the interface of a trained policy in :func:`mammoth.evaluation.closed_loop.drive`: at each
control step (``env.control_period``, 2 Hz) it gets the observation and returns waypoints in the vehicle
frame, which the env tracks with the same pure-pursuit controller at the same speed. So a reference
differs from a policy only in how it chooses its waypoints:

* :class:`PolicyDriver`: a (trained or untrained) :class:`~mammoth.models.policy.MammothPolicy` through the
  Navigator runtime (the deployed code path).
* :class:`ExpertDriver` (``expert``): the simulator's map-aware expert (:class:`~mammoth.sim.expert.Expert`,
  privileged obstacle / terrain maps); its planned path from the current pose, sampled as the next waypoints
  at the same 2 Hz. An upper reference: what "knows the map" achieves under this protocol.
* ``untrained``: the policy architecture of the experiment, randomly initialised with a fixed seed
  (:func:`untrained_policy`), no checkpoint. A lower reference: what "knows nothing" achieves.
* :class:`StraightDriver` (``straight``): waypoints straight ahead at every step, whatever it sees.
* ``reactive`` (optional, by name only): the expert's reactive driver (``expert.driver=reactive``: free rays
  inside the LiDAR's field of view and range, no map beyond them) through :class:`ExpertDriver`. It is the
  recording driver of ``data.prepare.expert_goals=reactive``, so at the policies' 2 Hz it is the ceiling of
  imitating that data.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

#: names of the reference rows in results and reports
REFERENCES = ("expert", "untrained", "straight")
REFERENCE_LABELS = {"expert": "expert (privileged map, reference)", "untrained": "untrained policy (reference)",
                    "straight": "straight-ahead (reference)",
                    "reactive": "reactive driver (LiDAR field of view only, reference)"}
#: references that are driven only when asked for by name (``run_references(names=...)``; reports show them
#: where their results exist). ``reactive``: the recording driver of ``data.prepare.expert_goals=reactive``, at
#: the policies' 2 Hz waypoint rate: what imitating that data can reach
OPTIONAL_REFERENCES = ("reactive",)


@dataclass
class DriverStep:
    """One decision: the waypoints to track (vehicle frame) and what to draw in the strip."""

    waypoints: np.ndarray                  # (K, 2) metres, vehicle frame
    trajectories: np.ndarray               # (N, K, 2) candidates (the chosen one included)
    chosen_index: int = 0
    costs: np.ndarray | None = None
    safe_stop: bool = False
    masked: bool = False                   # some modality of the driver was unavailable this step
    localisation: tuple[int, int, float] | None = None  # topological navigation: (closest node, subgoal node,
    #                                                     predicted temporal distance to the closest)


class Driver(Protocol):
    """What :func:`~mammoth.evaluation.closed_loop.drive` needs from whatever drives."""

    name: str
    modalities: tuple[str, ...]            # observation modalities it reads (``depth`` turns the depth camera on)
    uses_sensors: bool                     # False: its runs do not depend on missing or degraded sensors

    def begin(self, env: Any, task: str, seed: int) -> None:
        """Start a run in the freshly reset ``env``."""

    def act(self, obs: Mapping[str, np.ndarray], now: float, info: Mapping[str, Any]) -> DriverStep:
        """Decide at simulated time ``now`` (``info`` is the env's last step info, e.g. whether it reset)."""

    def end(self) -> None:
        """Release what the run held (threads, the simulator)."""


def observation_mask(obs: Mapping[str, np.ndarray]) -> dict[str, int]:
    """Which sensors produced something this step: ``{modality: 0 | 1}`` from the env's ``mask``."""
    from mammoth.sim.env import OBS_MODALITIES  # the env's order of the flags (imported with the simulator)

    return dict(zip(OBS_MODALITIES, obs["mask"].tolist()))


def _feed(navigator: Any, obs: Mapping[str, np.ndarray], now: float) -> None:
    """Hand the env's observation to the Navigator; a sensor that produced nothing is simply not fed."""
    mask = observation_mask(obs)
    for m in navigator.modalities:
        if m == "depth":  # rendered from the RGB camera; it has no availability flag of its own
            if mask["rgb"] and "depth" in obs:
                navigator.observe(m, now, obs["depth"].astype(np.float32))
            continue
        if not mask.get(m, 0):
            continue
        # the Navigator drops the all-zero rows that mark LiDAR rays without a return
        navigator.observe(m, now, float(obs[m][0]) if m == "velocity" else obs[m])


class _RunState:
    """Drivers are reused across runs and sent to worker processes: the state of a run (its simulator,
    Navigator, planner) is not part of what gets pickled."""

    _run_state: tuple[str, ...] = ()

    def __getstate__(self) -> dict[str, Any]:
        return {k: (None if k in self._run_state else v) for k, v in self.__dict__.items()}

    def end(self) -> None:
        for k in self._run_state:
            closer = getattr(getattr(self, k, None), "close", None) if k == "navigator" else None
            if closer is not None:
                closer()  # the Navigator's encoder threads
            setattr(self, k, None)


class PolicyDriver(_RunState):
    """A :class:`~mammoth.models.policy.MammothPolicy` driving through the Navigator runtime."""

    uses_sensors = True
    _run_state = ("navigator", "planner")

    def __init__(self, policy: Any, nav_cfg: Mapping[str, Any], name: str = "policy") -> None:
        self.policy, self.nav_cfg, self.name = policy, nav_cfg, name
        self.modalities = tuple(policy.modalities)
        self.navigator: Any = None
        self.planner: Any = None

    def begin(self, env: Any, task: str, seed: int) -> None:
        from mammoth.navigation.navigator import Navigator
        from mammoth.navigation.topomap import TopoMap, TopoPlanner

        self.navigator = Navigator(self.policy, self.nav_cfg, seed=seed)
        self.planner = None
        if task == "nav":
            if not self.navigator.backend.has_goal_encoder:
                raise ValueError("visual-goal navigation needs a policy with a goal encoder")
            self.planner = TopoPlanner.from_config(TopoMap.from_route(env.route), self.nav_cfg["topomap"])

    def act(self, obs: Mapping[str, np.ndarray], now: float, info: Mapping[str, Any]) -> DriverStep:
        _feed(self.navigator, obs, now)
        localisation = None
        if self.planner is not None:
            r, plan = self.navigator.step_topological(now, self.planner)
            if plan is not None:
                d = plan.distances[plan.window.index(plan.closest)] if plan.closest in plan.window else np.nan
                localisation = (int(plan.closest), int(plan.subgoal), float(d))
        else:
            r = self.navigator.step(now)
        return DriverStep(np.asarray(r.chosen), np.asarray(r.trajectories), int(r.chosen_index), r.costs,
                          bool(r.safe_stop), not all(r.mask.values()), localisation)


class ExpertDriver(_RunState):
    """The simulator's expert (``driver``: the map-aware ``planner``, named ``expert``, or the ``reactive``
    driver), giving waypoints at the policies' rate instead of its own twist commands."""

    _run_state = ("expert", "sim")
    modalities: tuple[str, ...] = ()
    uses_sensors = False

    def __init__(self, n_waypoints: int = 8, driver: str = "planner") -> None:
        self.n = int(n_waypoints)
        self.driver = str(driver)
        self.name = "expert" if self.driver == "planner" else self.driver
        self.expert: Any = None
        self.sim: Any = None

    def begin(self, env: Any, task: str, seed: int) -> None:
        from mammoth.sim.expert import Expert

        self.sim = env.sim
        goals = [np.asarray(env.goal, float)] if task == "nav" and env.goal is not None else None
        self.expert = Expert(self.sim, seed=seed, goals=goals, driver=self.driver)

    def act(self, obs: Mapping[str, np.ndarray], now: float, info: Mapping[str, Any]) -> DriverStep:
        if info.get("reset_to_safe_pose"):
            self.expert.replan()
        self.expert.act()  # refreshes the goal and (every expert.replan_period s) the plan; its twist is unused
        pose = self.sim.pose()
        path = self.expert.path
        if path is None or len(path) < 2:
            wp = np.zeros((self.n, 2), np.float32)
            return DriverStep(wp, wp[None], safe_stop=True)
        i0 = int(np.argmin(np.hypot(path[:, 0] - pose[0], path[:, 1] - pose[1])))
        ahead = path[i0 + 1:i0 + 1 + self.n] if i0 + 1 < len(path) else path[-1:]
        c, s = np.cos(pose[2]), np.sin(pose[2])
        d = ahead - pose[:2]
        local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1).astype(np.float32)
        return DriverStep(local, local[None])


class StraightDriver:
    """Straight ahead at every step: waypoints on the vehicle's x axis, ``spacing`` m apart."""

    name = "straight"
    modalities: tuple[str, ...] = ()
    uses_sensors = False

    def __init__(self, n_waypoints: int = 8, spacing: float = 0.4) -> None:
        wp = np.zeros((int(n_waypoints), 2), np.float32)
        wp[:, 0] = float(spacing) * np.arange(1, int(n_waypoints) + 1)
        self.waypoints = wp

    def begin(self, env: Any, task: str, seed: int) -> None:
        pass

    def end(self) -> None:
        pass

    def act(self, obs: Mapping[str, np.ndarray], now: float, info: Mapping[str, Any]) -> DriverStep:
        return DriverStep(self.waypoints.copy(), self.waypoints[None].copy())


def architecture_digest(model_cfg: Any) -> str:
    """A short digest of a model config without its weight files: what identifies an untrained policy's
    architecture (two configs' untrained references must not reuse each other's runs)."""
    import hashlib
    import json

    from mammoth.models.builder import without_pretrained_weights

    plain = without_pretrained_weights(model_cfg)
    return hashlib.sha1(json.dumps(plain, sort_keys=True, default=str).encode()).hexdigest()[:12]


def untrained_policy(model_cfg: Any, seed: int = 0) -> Any:
    """The experiment's policy architecture with a seeded random initialisation (no checkpoint and no encoder
    weights file, even where the experiment's config names one), in eval mode: the "knows nothing" reference.

    Its cameras contribute nothing: at initialisation, with BatchNorm's running statistics at 0/1, EfficientNet-B0
    shrinks activations about 30x per stage, so each camera token is exactly its projection's bias and the
    policy drives from LiDAR and velocity alone (its day and night cells are identical)."""
    from mammoth.models.builder import build_policy, without_pretrained_weights

    state = torch.random.get_rng_state()
    try:
        torch.manual_seed(int(seed))
        return build_policy(without_pretrained_weights(model_cfg)).eval()  # no warm start: it knows nothing
    finally:
        torch.random.set_rng_state(state)


def as_driver(policy_or_driver: Any, nav_cfg: Mapping[str, Any]) -> Any:
    """A driver as is; a policy wrapped in a :class:`PolicyDriver`."""
    if hasattr(policy_or_driver, "act") and hasattr(policy_or_driver, "begin"):
        return policy_or_driver
    return PolicyDriver(policy_or_driver, nav_cfg)


def reference_driver(name: str, model_cfg: Any, nav_cfg: Mapping[str, Any], sim_cfg: Any, seed: int = 0) -> Any:
    """The reference driver ``name`` (one of :data:`REFERENCES`); ``model_cfg`` is the experiment's model
    config (for ``untrained``), ``sim_cfg`` the simulator config (waypoint count and spacing)."""
    n = int(sim_cfg.env.n_waypoints)
    if name == "expert":
        return ExpertDriver(n)
    if name == "reactive":
        return ExpertDriver(n, driver="reactive")
    if name == "straight":
        return StraightDriver(n, float(sim_cfg.expert.waypoint_spacing))
    if name == "untrained":
        return PolicyDriver(untrained_policy(model_cfg, seed), nav_cfg, name="untrained")
    raise ValueError(f"unknown reference {name!r}; choose from {list(REFERENCES + OPTIONAL_REFERENCES)}")
