"""Closed-loop evaluation: a checkpoint drives the Navigator in held-out simulator worlds.

One *run* is one world under one *condition* (lighting, missing or degraded sensors, task). Exploration
runs drive for a fixed number of autonomous minutes and report CR and UB; navigation runs follow a
topological map of goal images recorded by the expert and report whether the goal was reached (SR).
Metrics come from privileged simulator state (:mod:`mammoth.sim.metrics` defines them precisely); a
condition's summary adds 95% intervals (:mod:`mammoth.evaluation.stats`), distance per minute and distinct
collision sites. Whatever drives (a trained policy or a reference of :mod:`mammoth.evaluation.references`)
goes through the same :func:`drive` loop, on the same worlds, seeds and control period.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mammoth.data.batch import MODALITIES
from mammoth.training.callbacks import atomic_write_text

log = logging.getLogger(__name__)

SENSOR_MODALITIES = MODALITIES  # what a condition may switch off: rgb, thermal, lidar, velocity


@dataclass
class Condition:
    """What the robot faces in a run.

    Args:
        task: ``explore`` (undirected exploration) or ``nav`` (visual-goal navigation).
        night: low ambient light (RGB darkens and gets noisy; thermal and LiDAR do not care).
        missing: modalities whose sensor produces nothing for the whole run.
        degraded: simulator fault specs per modality, e.g. ``{"lidar": {"mode": "noise", "std": 0.1}}``.
        switches: mid-run changes, e.g. ``[{"at_s": 30, "modality": "rgb", "mode": "missing"}]``.
    """

    task: str = "explore"
    night: bool = False
    missing: list[str] = field(default_factory=list)
    degraded: dict[str, Any] = field(default_factory=dict)
    switches: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.task not in ("explore", "nav"):
            raise ValueError(f"condition.task must be 'explore' or 'nav', got {self.task!r}")
        for m in [*self.missing, *self.degraded]:
            if m not in SENSOR_MODALITIES:
                raise ValueError(f"condition names unknown modality {m!r}; allowed {list(SENSOR_MODALITIES)}")
        self.missing = sorted(set(self.missing))

    @property
    def key(self) -> str:
        """Stable file-name key, e.g. ``explore-night-missing_lidar+rgb``."""
        parts = [self.task, "night" if self.night else "day"]
        parts.append("missing_" + "+".join(self.missing) if self.missing else "all")
        if self.degraded:
            parts.append("degraded_" + "+".join(sorted(self.degraded)))
        if self.switches:
            parts.append(f"switches{len(self.switches)}")
        return "-".join(parts)

    def faults(self) -> dict[str, Any]:
        """The simulator fault spec: a missing modality's sensor yields nothing (velocity is odometry)."""
        spec: dict[str, Any] = dict(self.degraded)
        for m in self.missing:
            spec[m] = "missing"
        return spec


def _waypoints_for_env(chosen: np.ndarray, n: int) -> np.ndarray:
    """The env tracks ``n`` waypoints; pad by repeating the last one (a policy horizon may differ)."""
    if chosen.shape[0] >= n:
        return chosen[:n].astype(np.float32)
    return np.concatenate([chosen, np.repeat(chosen[-1:], n - chosen.shape[0], 0)]).astype(np.float32)


def sim_camera(rgb_cfg: Any):
    """The pinhole model of the simulator's RGB camera (for drawing trajectories on its images)."""
    from mammoth.navigation.viz import PinholeCamera

    w, h = int(rgb_cfg.width), int(rgb_cfg.height)
    f = (h / 2) / np.tan(np.radians(float(rgb_cfg.fovy)) / 2)
    return PinholeCamera(width=w, height=h, fx=f, fy=f, cx=w / 2, cy=h / 2, position=tuple(rgb_cfg.pos), pitch_deg=0.0)


def drive(
    policy: Any,
    nav_cfg: Mapping[str, Any],
    condition: Condition,
    world_index: int,
    out_dir: str | Path,
    *,
    minutes: float,
    nav_max_seconds: float,
    biome: str | None = None,
    seed: int = 0,
    strip_frames: int = 6,
    sim_overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Drive one run and write ``run.json``, ``map.png`` and ``strip.png`` into ``out_dir``.

    ``policy`` is a trained policy (driven through the Navigator) or any driver of
    :mod:`mammoth.evaluation.references` (expert, untrained, straight-ahead): one loop for all of them."""
    from mammoth.evaluation.references import as_driver
    from mammoth.navigation.viz import draw_trajectories
    from mammoth.sim import maps
    from mammoth.sim.env import OffRoadEnv
    from mammoth.sim.world import split_seed

    driver = as_driver(policy, nav_cfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_wall = time.perf_counter()
    world_seed, world_biome = split_seed("test", world_index, None)
    biome = biome or world_biome
    seconds = minutes * 60.0 if condition.task == "explore" else nav_max_seconds
    # A driver that ignores the sensors (expert, straight-ahead) gets no rendered observations: the same
    # physics and metrics, a fraction of the time. Its strip would show nothing, so none is drawn.
    faults = condition.faults() if driver.uses_sensors else {m: "missing" for m in ("rgb", "thermal", "lidar")}
    strip_frames = strip_frames if driver.uses_sensors else 0
    env = OffRoadEnv(biome=biome, split="test", world_seed=world_seed, night=condition.night, task=condition.task,
                     action="waypoint", faults=faults, episode_seconds=seconds,
                     overrides=dict(sim_overrides or {}), depth="depth" in driver.modalities)
    try:
        obs, info = env.reset(seed=seed)
        sim = env.sim
        driver.begin(env, condition.task, seed)
        n_wp = int(env.action_space.shape[0])
        camera = sim_camera(env.cfg.sensors.rgb)
        pending = sorted(condition.switches, key=lambda s: float(s["at_s"]))
        frames: list[tuple[np.ndarray, np.ndarray]] = []
        steps, safe_stops, masked_steps, reached, nonfinite = 0, 0, 0, False, 0
        frame_every = max(1, int(seconds / env.cfg.env.control_period / max(strip_frames, 1)))
        while True:
            now = float(sim.t)
            while pending and now >= float(pending[0]["at_s"]):
                s = pending.pop(0)
                env.set_fault(s["modality"], s.get("mode", "missing"), **s.get("params", {}))
            result = driver.act(obs, now, info)
            steps += 1
            safe_stops += int(result.safe_stop)
            masked_steps += int(result.masked)
            action = np.zeros((n_wp, 2), np.float32) if result.safe_stop else _waypoints_for_env(result.waypoints, n_wp)
            nonfinite += int(not (np.isfinite(action).all() and np.isfinite(result.trajectories).all()))
            if strip_frames and steps % frame_every == 1:
                image = draw_trajectories(obs["rgb"], result.trajectories, result.chosen_index, camera, result.costs,
                                          result.safe_stop)
                frames.append((image, obs["thermal"]))
            obs, _, terminated, truncated, info = env.step(action)
            reached = reached or bool(terminated)
            if terminated or truncated:
                break
        summary = sim.tracker.summary()
        record = {
            "condition": asdict(condition), "condition_key": condition.key, "world_index": world_index,
            "world_seed": world_seed, "biome": biome, "seed": seed, "driver": driver.name, "steps": steps,
            "safe_stops": safe_stops, "steps_with_masked_modality": masked_steps, "nonfinite_outputs": nonfinite,
            "metrics": summary, "events": sim.tracker.events_as_dicts(),
            "path": [[float(x), float(y)] for _, x, y in sim.tracker.path[:: max(1, len(sim.tracker.path) // 400)]],
        }
        if condition.task == "nav":
            record["success"] = reached
            record["goal"] = [float(v) for v in env.goal]
        maps.plot_run(sim, out / "map.png", goal=env.goal, route=None if env.route is None else env.route.poses[:, :2])
        if frames:
            from mammoth.sim.sensors import thermal_to_uint8

            rgb_row = [f[0] for f in frames]
            th_row = [np.repeat(thermal_to_uint8(f[1])[..., None], 3, -1) for f in frames]
            maps.save_strip([rgb_row, th_row], out / "strip.png", row_labels=["rgb + trajectories", "thermal"])
        record["wall_s"] = time.perf_counter() - t_wall
        atomic_write_text(out / "run.json", json.dumps(record, indent=1))
        return record
    finally:
        driver.end()
        env.close()


def aggregate(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Condition-level figures with 95% intervals (:mod:`mammoth.evaluation.stats`): CR and UB = events /
    autonomous minutes over all runs (exact Poisson interval), SR = share of navigation runs that reached
    the goal (Wilson interval), distance driven per autonomous minute, distinct collision sites."""
    from mammoth.evaluation.stats import poisson_interval, wilson_interval

    minutes = sum(r["metrics"]["autonomous_minutes"] for r in records)
    coll = sum(r["metrics"]["collisions"] for r in records)
    ub = sum(r["metrics"]["UB"] for r in records)
    dist = sum(r["metrics"].get("distance_m", 0.0) for r in records)
    breakdown: dict[str, int] = {}
    for r in records:
        for k, v in r["metrics"].get("UB_breakdown", {}).items():
            breakdown[k] = breakdown.get(k, 0) + int(v)
    out = {"runs": len(records), "autonomous_minutes": minutes, "collisions": coll, "ub_events": ub,
           "CR": coll / minutes if minutes else float("nan"), "CR_ci": list(poisson_interval(coll, minutes)),
           "UB": ub / minutes if minutes else float("nan"), "UB_ci": list(poisson_interval(ub, minutes)),
           "UB_breakdown": breakdown,
           "collision_sites": sum(int(r["metrics"].get("collision_sites", r["metrics"]["collisions"])) for r in records),
           "distance_m": dist, "distance_per_minute": dist / minutes if minutes else float("nan"),
           "safe_stops": sum(r["safe_stops"] for r in records), "steps": sum(r["steps"] for r in records),
           "wall_s": sum(float(r.get("wall_s", 0.0)) for r in records),
           "per_world": [{"world": r.get("world_index"), "minutes": r["metrics"]["autonomous_minutes"],
                          "collisions": r["metrics"]["collisions"], "UB": r["metrics"]["UB"],
                          "distance_m": r["metrics"].get("distance_m", 0.0)} for r in records]}
    nav = [r for r in records if "success" in r]
    if nav:
        wins = sum(bool(r["success"]) for r in nav)
        out.update({"SR": wins / len(nav), "SR_ci": list(wilson_interval(wins, len(nav))), "nav_runs": len(nav),
                    "nav_successes": wins})
    return out


def git_commit(repo: str | Path | None = None) -> str:
    """The checkout's commit (with ``-dirty`` when tracked files differ); outside git (a tree exported with
    ``git archive``) the ``MAMMOTH_COMMIT`` environment variable, else ``unknown``."""
    import os
    import subprocess

    if os.environ.get("MAMMOTH_COMMIT"):
        return os.environ["MAMMOTH_COMMIT"]

    cwd = str(repo or Path(__file__).resolve().parent)
    try:
        sha = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=cwd, capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, timeout=30, check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return sha + ("-dirty" if dirty else "")


def _drive_world(job: tuple) -> dict[str, Any]:
    """One world of :func:`evaluate_condition` (top level so a worker process can run it)."""
    policy, nav_cfg, condition, w, run_dir, drive_kw = job
    torch.manual_seed(int(drive_kw.get("seed", 0)) + int(w))
    return drive(policy, nav_cfg, condition, w, run_dir, **drive_kw)


def evaluate_condition(
    policy: Any, nav_cfg: Mapping[str, Any], condition: Condition, out_dir: str | Path, *, worlds: Sequence[int],
    reuse: bool = True, meta: Mapping[str, Any] | None = None, workers: int = 1, **drive_kw: Any,
) -> dict[str, Any]:
    """Run ``condition`` in each held-out world (reusing finished runs) and write ``summary.json``, which also
    holds ``meta`` (experiment, table, scale, checkpoint ...). ``policy`` may be a reference driver.
    ``workers`` > 1 drives that many worlds at once in separate processes (same results: each world's run is
    seeded by itself)."""
    out = Path(out_dir)
    by_world: dict[int, dict[str, Any]] = {}
    todo = []
    t0 = time.perf_counter()
    for w in worlds:
        done = out / f"world{w:03d}" / "run.json"
        if reuse and done.is_file():
            by_world[w] = json.loads(done.read_text())
            log.info("reusing %s", done)
        else:
            todo.append(w)
    if workers > 1 and len(todo) > 1 and "inference" in nav_cfg:
        # the cores go to the worker processes: one torch thread and no encoder threads inside each
        nav_cfg = {**nav_cfg, "inference": {**nav_cfg["inference"], "threads": 1, "encoder_threads": 1}}
    jobs = [(policy, nav_cfg, condition, w, out / f"world{w:03d}", drive_kw) for w in todo]
    if workers > 1 and len(jobs) > 1:
        # one process per world at a time (spawned: no forked MuJoCo/OpenMP state), one torch thread each
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=mp.get_context("spawn"),
                                 initializer=torch.set_num_threads, initargs=(1,)) as pool:
            for w, rec in zip(todo, pool.map(_drive_world, jobs)):
                by_world[w] = rec
    else:
        for w, job in zip(todo, jobs):
            by_world[w] = _drive_world(job)
    records = [by_world[w] for w in worlds]
    summary = {"condition": asdict(condition), "condition_key": condition.key, **aggregate(records),
               "worlds": list(worlds), "minutes_per_world": float(drive_kw.get("minutes", float("nan"))),
               "modalities": list(policy.modalities), "driver": getattr(policy, "name", "policy"),
               "commit": git_commit(), "session_wall_s": time.perf_counter() - t0, **dict(meta or {})}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary


def log_summary_to_wandb(summary: Mapping[str, Any], out_dir: str | Path, offline: bool | None = None) -> None:
    """One W&B run per (experiment, condition): ``group`` = table, ``job_type`` = eval, tags per axis; the
    scalar figures, the per-world rows as a ``wandb.Table`` and every run's ``map.png``/``strip.png`` as images.
    ``offline=None`` reads ``MAMMOTH_WANDB_OFFLINE`` (default offline)."""
    import wandb

    from mammoth.training.wandb_run import decode_offline, log_folder_media, log_table, offline_from_env

    offline = offline_from_env() if offline is None else decode_offline(offline, "wandb_offline")
    exp, cond = summary.get("experiment", "?"), summary["condition_key"]
    run = wandb.init(project="mammoth", group=summary.get("table") or exp, job_type="eval", name=f"{exp}/{cond}",
                     mode="offline" if offline else "online", dir=str(out_dir), reinit="finish_previous",
                     tags=[f"experiment={exp}", f"condition={cond}", f"scale={summary.get('scale')}"],
                     config={"experiment": exp, "condition": cond, "scale": summary.get("scale")})
    run.log({k: v for k, v in summary.items() if isinstance(v, (int, float)) and not isinstance(v, bool)})
    log_table(run, "per_world", list(summary.get("per_world") or []))
    log_folder_media(run, out_dir, "**/map.png")
    log_folder_media(run, out_dir, "**/strip.png")
    run.finish()
