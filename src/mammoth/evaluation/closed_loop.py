"""Closed-loop evaluation: a checkpoint drives the Navigator in held-out simulator worlds.

One *run* is one world under one *condition* (lighting, missing or degraded sensors, task). Exploration
runs drive for a fixed number of autonomous minutes and report CR and UB; navigation runs follow a
topological map of goal images recorded by the expert and report whether the goal was reached (SR).
Metrics come from privileged simulator state (:mod:`mammoth.sim.metrics` defines them precisely); a
condition's summary adds 95% intervals (:mod:`mammoth.evaluation.stats`), distance per minute and distinct
collision sites. Whatever drives (a trained policy or a reference of :mod:`mammoth.evaluation.references`)
goes through the same :func:`drive` loop, on the same worlds, seeds and control period.

Each run also writes ``run.mp4`` (H.264, :class:`mammoth.navigation.video.Mp4Writer`): the RGB view with the
drawn trajectories at every ``video_every``-th control step, ``video_width`` pixels wide, ``video_fps`` frames
per second (default: every 2 Hz step at 4 fps, twice real time). While it runs, a progress bar counts
simulated seconds (and worlds, in :func:`evaluate_condition`) on a terminal; ``progress=False`` or
``MAMMOTH_PROGRESS=0`` turns it off, and it is off by itself when stderr is not a terminal.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mammoth.data.batch import MODALITIES
from mammoth.evaluation import localisation
from mammoth.training.callbacks import atomic_write_text

log = logging.getLogger(__name__)

#: the progress bars count simulated seconds: whole numbers, not tqdm's float noise
_BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}<{remaining}{postfix}]"
VIDEO_NAME = "run.mp4"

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


def waypoints_for_env(chosen: np.ndarray, n: int) -> np.ndarray:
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
    split: str = "test",
    seed: int = 0,
    strip_frames: int = 6,
    sim_overrides: Mapping[str, Any] | None = None,
    video: bool = True,
    video_fps: float = 4.0,
    video_every: int = 1,
    video_width: int = 320,
    progress: bool | None = None,
    on_progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Drive one run and write ``run.json``, ``map.png``, ``strip.png`` and ``run.mp4`` into ``out_dir``; a
    navigation run through the topological memory also writes ``localisation.png`` and its trace
    (:mod:`mammoth.evaluation.localisation`: where the planner localised the robot against the true nearest node).

    ``policy`` is a trained policy (driven through the Navigator) or any driver of
    :mod:`mammoth.evaluation.references` (expert, untrained, straight-ahead): one loop for all of them.
    ``video``: write ``run.mp4`` (H.264) of the RGB view with the drawn trajectories, one frame every
    ``video_every`` control steps, ``video_width`` px wide, played at ``video_fps``; like the strip, a driver
    that renders no sensors (expert, straight-ahead) gets none. ``split``: the world split (``test`` for
    every reported figure, ``val`` to choose between policies without looking at the test worlds).
    ``progress``: a bar of simulated seconds (``None``: only on a terminal); ``on_progress(seconds)`` is
    called instead with each advance (how :func:`evaluate_condition` feeds its own bar, also from worker
    processes)."""
    from mammoth.evaluation.references import as_driver
    from mammoth.navigation.video import Mp4Writer, progress_bar
    from mammoth.navigation.viz import draw_trajectories
    from mammoth.sim import maps
    from mammoth.sim.env import OffRoadEnv
    from mammoth.sim.world import split_seed

    driver = as_driver(policy, nav_cfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_wall = time.perf_counter()
    world_seed, world_biome = split_seed(split, world_index, None)
    biome = biome or world_biome
    seconds = _world_seconds(condition, {"minutes": minutes, "nav_max_seconds": nav_max_seconds})
    # A driver that ignores the sensors (expert, straight-ahead) gets no rendered observations: the same
    # physics and metrics, a fraction of the time. Its strip would show nothing, so none is drawn.
    faults = condition.faults() if driver.uses_sensors else {m: "missing" for m in ("rgb", "thermal", "lidar")}
    strip_frames = strip_frames if driver.uses_sensors else 0
    video_every = max(1, int(video_every))
    env = OffRoadEnv(biome=biome, split=split, world_seed=world_seed, night=condition.night, task=condition.task,
                     action="waypoint", faults=faults, episode_seconds=seconds,
                     overrides=dict(sim_overrides or {}), depth="depth" in driver.modalities)
    writer = Mp4Writer(out / VIDEO_NAME, video_fps, width=int(video_width)) if video and driver.uses_sensors else None
    if writer is None:
        (out / VIDEO_NAME).unlink(missing_ok=True)  # not an earlier run's video beside this run's run.json
    video_s = 0.0  # wall time spent drawing and encoding the video (run.json: video_wall_s)
    bar = progress_bar(seconds, enabled=False if on_progress is not None else progress, leave=False,
                       desc=f"{condition.key} world {world_index}", bar_format=_BAR_FORMAT)
    shown = 0.0

    def advance(to_s: float) -> None:
        nonlocal shown
        delta = min(to_s, seconds) - shown
        if delta > 0:
            shown += delta
            bar.update(delta)
            if on_progress is not None:
                on_progress(delta)

    try:
        obs, info = env.reset(seed=seed)
        sim = env.sim
        t_start = float(sim.t)
        driver.begin(env, condition.task, seed)
        n_wp = int(env.action_space.shape[0])
        camera = sim_camera(env.cfg.sensors.rgb)
        pending = sorted(condition.switches, key=lambda s: float(s["at_s"]))
        frames: list[tuple[np.ndarray, np.ndarray]] = []
        trace: list[list[float]] = []  # topological localisation against the truth (evaluation.localisation)
        steps, safe_stops, masked_steps, reached, nonfinite = 0, 0, 0, False, 0
        frame_every = max(1, int(seconds / env.cfg.env.control_period / max(strip_frames, 1)))
        while True:
            now = float(sim.t)
            while pending and now >= float(pending[0]["at_s"]):
                s = pending.pop(0)
                env.set_fault(s["modality"], s.get("mode", "missing"), **s.get("params", {}))
            result = driver.act(obs, now, info)
            steps += 1
            if result.localisation is not None and env.route is not None:
                closest, subgoal, predicted = result.localisation
                true_node, off_route_m = localisation.nearest_node(env.route.poses, sim.pose())
                trace.append([now - t_start, closest, subgoal, true_node, predicted, off_route_m])
            safe_stops += int(result.safe_stop)
            masked_steps += int(result.masked)
            action = np.zeros((n_wp, 2), np.float32) if result.safe_stop else waypoints_for_env(result.waypoints, n_wp)
            nonfinite += int(not (np.isfinite(action).all() and np.isfinite(result.trajectories).all()))
            if strip_frames and steps % frame_every == 1:
                image = draw_trajectories(obs["rgb"], result.trajectories, result.chosen_index, camera, result.costs,
                                          result.safe_stop)
                frames.append((image, obs["thermal"]))
            if writer is not None and (steps - 1) % video_every == 0:
                t_v = time.perf_counter()
                writer.write(_video_frame(obs["rgb"], result, camera, int(video_width),
                                          f"{condition.key}  world {world_index}  t {now - t_start:5.1f} s"))
                video_s += time.perf_counter() - t_v
            obs, _, terminated, truncated, info = env.step(action)
            reached = reached or bool(terminated)
            advance(float(sim.t) - t_start)
            if terminated or truncated:
                break
        advance(seconds)  # a navigation run that reached its goal early is finished too
        if writer is not None:
            t_v = time.perf_counter()
            writer.close()  # before run.json: a run.json always has its finished video beside it
            video_s += time.perf_counter() - t_v
        summary = sim.tracker.summary()
        record = {
            "condition": asdict(condition), "condition_key": condition.key, "world_index": world_index,
            "split": split, "world_seed": world_seed, "biome": biome, "seed": seed, "driver": driver.name,
            "steps": steps,
            "safe_stops": safe_stops, "steps_with_masked_modality": masked_steps, "nonfinite_outputs": nonfinite,
            "metrics": summary, "events": sim.tracker.events_as_dicts(),
            "path": [[float(x), float(y)] for _, x, y in sim.tracker.path[:: max(1, len(sim.tracker.path) // 400)]],
            "video": None if writer is None or not writer.frames else
            {"file": VIDEO_NAME, "frames": writer.frames, "fps": float(video_fps), "every_steps": video_every},
            "video_wall_s": video_s,
        }
        if condition.task == "nav":
            record["success"] = reached
            record["goal"] = [float(v) for v in env.goal]
            # how close it came (m), from the whole path: a route-following measure for every driver, which a
            # robot crossing the route's end by chance after a relocation scores no better on than it drove
            xy = np.asarray([(x, y) for _, x, y in sim.tracker.path], dtype=np.float64).reshape(-1, 2)
            record["goal_approach_m"] = float(np.linalg.norm(xy - np.asarray(env.goal[:2]), axis=1).min()) if len(xy) else None
            if trace:
                goal_index = len(env.route.poses) - 1
                record["localisation"] = localisation.summarise(trace, goal_index)
                record["localisation_trace"] = trace
                localisation.plot(trace, goal_index, out / "localisation.png",
                                  f"world {world_index}: {'reached' if reached else 'not reached'}, localised within "
                                  f"{localisation.ON_MAP_NODES} node on "
                                  f"{record['localisation']['on_map_share']:.0%} of steps")
            else:
                (out / "localisation.png").unlink(missing_ok=True)  # not an earlier run's beside this one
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
        if writer is not None:
            writer.abort()  # no-op after a finished close(); else no half-written run.mp4 is left
        bar.close()
        driver.end()
        env.close()


def _video_frame(rgb: np.ndarray, result: Any, camera: Any, width: int, label: str) -> np.ndarray:
    """One video frame: the RGB view scaled to ``width`` (so the lines stay sharp), the candidate and chosen
    trajectories drawn as in the strip, and a caption."""
    import cv2

    from mammoth.navigation.viz import draw_trajectories

    h = max(2, round(rgb.shape[0] * width / rgb.shape[1]))
    image = cv2.resize(np.ascontiguousarray(rgb), (width, h), interpolation=cv2.INTER_LINEAR)
    image = draw_trajectories(image, result.trajectories, result.chosen_index, camera, result.costs, result.safe_stop)
    size = max(0.35, width / 800)
    (_, th), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, size, 1)
    band = th + base + 6
    image[h - band:] = (image[h - band:] * 0.35).astype(np.uint8)  # a dark band under the caption
    cv2.putText(image, label, (4, h - base - 3), cv2.FONT_HERSHEY_SIMPLEX, size, (255, 255, 255), 1, cv2.LINE_AA)
    return image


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
        approach = [r["goal_approach_m"] for r in nav if r.get("goal_approach_m") is not None]
        if approach:
            out["goal_approach_m_mean"] = float(np.mean(approach))
        loc = localisation.pooled(nav)
        if loc is not None:
            out["localisation"] = loc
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
    """One world of :func:`evaluate_condition` (top level so a worker process can run it). With a ``queue``
    (a worker while the parent shows a bar) the simulated seconds driven go to it as ``(world, seconds)``,
    at most twice a wall-clock second; the worker itself never draws a bar."""
    policy, nav_cfg, condition, w, run_dir, drive_kw, queue = job
    torch.manual_seed(int(drive_kw.get("seed", 0)) + int(w))
    drive_kw = {"on_progress": None, **drive_kw, "progress": False}  # the caller's bar, or none
    if queue is None:
        return drive(policy, nav_cfg, condition, w, run_dir, **drive_kw)
    pending, last = [0.0], [time.monotonic()]

    def report(seconds: float) -> None:
        pending[0] += seconds
        if time.monotonic() - last[0] >= 0.5:
            queue.put((w, pending[0]))
            pending[0], last[0] = 0.0, time.monotonic()

    try:
        return drive(policy, nav_cfg, condition, w, run_dir, **{**drive_kw, "on_progress": report})
    finally:
        if pending[0]:
            queue.put((w, pending[0]))


def _world_seconds(condition: Condition, drive_kw: Mapping[str, Any]) -> float:
    """Simulated seconds of one run (what :func:`drive` drives at most)."""
    if condition.task == "explore":
        return float(drive_kw.get("minutes", 0.0)) * 60.0
    return float(drive_kw.get("nav_max_seconds", 0.0))


def evaluate_condition(
    policy: Any, nav_cfg: Mapping[str, Any], condition: Condition, out_dir: str | Path, *, worlds: Sequence[int],
    reuse: bool = True, meta: Mapping[str, Any] | None = None, workers: int = 1, progress: bool | None = None,
    **drive_kw: Any,
) -> dict[str, Any]:
    """Run ``condition`` in each held-out world (reusing finished runs) and write ``summary.json``, which also
    holds ``meta`` (experiment, table, scale, checkpoint ...). ``policy`` may be a reference driver.
    ``workers`` > 1 drives that many worlds at once in separate processes (same results: each world's run is
    seeded by itself). ``progress``: one bar of the simulated seconds left over all worlds, with the worlds
    done (``None``: only on a terminal; workers report to it through a queue and draw nothing)."""
    from mammoth.navigation.video import progress_bar

    out = Path(out_dir)
    split = str(drive_kw.get("split", "test"))
    _record_driver(out, meta, reuse)
    by_world: dict[int, dict[str, Any]] = {}
    todo = []
    t0 = time.perf_counter()
    for w in worlds:
        done = out / f"world{w:03d}" / "run.json"
        if reuse and done.is_file():
            rec = json.loads(done.read_text())
            if rec.get("split", "test") != split:  # runs before the split was recorded drove the test worlds
                raise ValueError(f"{done} drove a world of the {rec.get('split', 'test')!r} split, not {split!r}: "
                                 "give this evaluation its own folder (or reuse=false to drive it again)")
            by_world[w] = rec
            log.info("reusing %s", done)
        else:
            todo.append(w)
    if workers > 1 and len(todo) > 1 and "inference" in nav_cfg:
        # the cores go to the worker processes: one torch thread and no encoder threads inside each
        nav_cfg = {**nav_cfg, "inference": {**nav_cfg["inference"], "threads": 1, "encoder_threads": 1}}
    per_world = _world_seconds(condition, drive_kw)
    name = (meta or {}).get("experiment")
    bar = progress_bar(per_world * len(todo), enabled=progress, desc=f"{name} | {condition.key}" if name else
                       condition.key, bar_format=_BAR_FORMAT)
    shown = dict.fromkeys(todo, 0.0)  # simulated seconds shown per world

    def advance(w: int, seconds: float) -> None:
        seconds = min(seconds, per_world - shown[w])
        if seconds > 0:
            shown[w] += seconds
            bar.update(seconds)

    def finished(w: int, rec: dict[str, Any]) -> None:
        by_world[w] = rec
        advance(w, per_world)
        bar.set_postfix_str(f"worlds {len(by_world)}/{len(worlds)}", refresh=True)

    try:
        bar.set_postfix_str(f"worlds {len(by_world)}/{len(worlds)}", refresh=False)
        if workers > 1 and len(todo) > 1:
            _drive_in_workers(policy, nav_cfg, condition, out, todo, drive_kw, workers, bar, advance, finished)
        else:
            for w in todo:
                kw = drive_kw if bar.disable else {**drive_kw, "on_progress": lambda s, w=w: advance(w, s)}
                finished(w, _drive_world((policy, nav_cfg, condition, w, out / f"world{w:03d}", kw, None)))
    finally:
        bar.close()
    records = [by_world[w] for w in worlds]
    summary = {"condition": asdict(condition), "condition_key": condition.key, **aggregate(records),
               "split": split, "worlds": list(worlds),
               "minutes_per_world": float(drive_kw.get("minutes", float("nan"))),
               "modalities": list(policy.modalities), "driver": getattr(policy, "name", "policy"),
               "commit": git_commit(), "session_wall_s": time.perf_counter() - t0, **dict(meta or {})}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary


#: what a condition folder's runs were driven by (written before the first run, read when reusing them)
DRIVER_NAME = "driver.json"


#: what makes two drivers the same: the checkpoint and ranking of a trained policy; the architecture digest
#: and initialisation seed of an untrained one (which has no checkpoint)
DRIVER_KEYS = ("checkpoint", "ranking", "architecture", "init_seed")


def _driver_identity(meta: Mapping[str, Any] | None) -> dict[str, Any]:
    meta = meta or {}
    ckpt = meta.get("checkpoint")
    return {"checkpoint": str(Path(ckpt).resolve()) if ckpt else None,
            **{key: meta.get(key) for key in DRIVER_KEYS[1:]}}


def _record_driver(out: Path, meta: Mapping[str, Any] | None, reuse: bool) -> None:
    """Reusing finished runs is only right for the same driver (:data:`DRIVER_KEYS`): two checkpoints of one
    experiment share a row name (``runs/<scale>/mammoth``), and two configs' untrained references share
    ``references/untrained``; their runs must not pass for each other's.
    With ``reuse`` another driver's folder is refused; ``driver.json`` names the folder's driver (written on
    first use, and again when ``reuse=False`` drives the runs anew); a folder from before it was written is
    judged by its summary."""
    mine = _driver_identity(meta)
    marker = out / DRIVER_NAME
    if not reuse:
        theirs = None
    elif marker.is_file():
        theirs = json.loads(marker.read_text())
    elif (out / "summary.json").is_file():
        theirs = _driver_identity(json.loads((out / "summary.json").read_text()))
    else:
        theirs = None
    if theirs is not None:
        for key in DRIVER_KEYS:
            if theirs.get(key) is not None and mine[key] is not None and theirs[key] != mine[key]:
                raise ValueError(f"{out} holds runs of {key} {theirs[key]!r}, not {mine[key]!r}: give this "
                                 "evaluation its own row (mammoth-eval experiment_name=...) or reuse=false "
                                 "to drive it again")
    if (mine["checkpoint"] or mine["architecture"]) and (not reuse or not marker.is_file()):
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(marker, json.dumps(mine, indent=1))


def _drive_in_workers(policy: Any, nav_cfg: Mapping[str, Any], condition: Condition, out: Path, todo: list[int],
                      drive_kw: Mapping[str, Any], workers: int, bar: Any,
                      advance: Callable[[int, float], None], finished: Callable[[int, dict[str, Any]], None]) -> None:
    """The worlds ``todo`` in ``workers`` spawned processes (no forked MuJoCo/OpenMP state), one torch thread
    each. Only when the bar is shown do the workers get a queue (a manager process) for their progress."""
    import contextlib
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")
    with contextlib.ExitStack() as stack:
        queue = None if bar.disable else stack.enter_context(ctx.Manager()).Queue()
        pool = stack.enter_context(ProcessPoolExecutor(min(workers, len(todo)), mp_context=ctx,
                                                       initializer=torch.set_num_threads, initargs=(1,)))
        futures = {pool.submit(_drive_world, (policy, nav_cfg, condition, w, out / f"world{w:03d}", dict(drive_kw),
                                              queue)): w for w in todo}
        pending = set(futures)

        def drain() -> None:
            while queue is not None and not queue.empty():
                advance(*queue.get())

        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            drain()
            for f in done:
                finished(futures[f], f.result())  # re-raises a worker's error
        drain()


def log_summary_to_wandb(summary: Mapping[str, Any], out_dir: str | Path, offline: bool | None = None) -> None:
    """One W&B run per (experiment, condition): ``group`` = table, ``job_type`` = eval, tags per axis; the
    scalar figures, the per-world rows as a ``wandb.Table``, every run's ``map.png``/``strip.png`` as images
    and its ``run.mp4`` (where one was written) as a ``wandb.Video``.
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
    log_videos(run, out_dir)
    run.finish()


def log_videos(run: Any, out_dir: str | Path, pattern: str = f"**/{VIDEO_NAME}") -> list[str]:
    """Every run video under ``out_dir`` as a ``wandb.Video`` keyed by its relative path without suffix
    (``world000/run``); returns the keys logged."""
    import wandb

    root = Path(out_dir)
    videos = {p.relative_to(root).with_suffix("").as_posix(): wandb.Video(str(p), format="mp4")
              for p in sorted(root.glob(pattern)) if p.is_file()}
    if videos:
        run.log(videos)
    return sorted(videos)
