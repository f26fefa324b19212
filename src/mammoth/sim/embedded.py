"""The embedded default dataset: a few minutes of simulated expert driving, generated on first use."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from mammoth.sim.config import load_config

log = logging.getLogger(__name__)

#: bump when the simulator changes in a way that should invalidate cached datasets
#: (2: the bags carry the depth camera, ``/camera/depth/image``; version-1 datasets have no depth;
#: 3: resumable layout ``sim-<key>/{bags,dataset}``, perturbation topic in the ``sim`` map;
#: 4: night worlds cover every biome (plan_dataset), the ahead expert re-aims after a DART burst;
#: 5: the ahead expert picks its side by clearance and straightens its grid paths;
#: 6: its clearance rays are relocate.free_ray_length's (ditches and the map margin count too);
#: the plan topic and ``labels=plan`` came later without a bump: they enter the key only when used)
EMBEDDED_VERSION = 6


def _source_fingerprint() -> dict[str, Any]:
    """The parts of the ``sim`` topic map (conf/data/source/sim.yaml) that decide what a dataset holds: a
    topic added or removed there (as depth was) or a changed normalisation regenerates the dataset."""
    from mammoth.data.sources import load_source

    src = load_source("sim")
    # the plan topic is written only by the labels=plan option, which is in the key itself
    topics = {m: t for m, t in sorted(src.topics.items()) if m != "plan"}
    return {"topics": topics, "depth_max_m": float(src.depth_max_m),
            "thermal": [float(src.thermal.min_kelvin), float(src.thermal.max_kelvin),
                        float(src.thermal.counts_per_kelvin)]}


#: data-collection recovery options (named data options; the paper's rows imitate whichever data is given)
RECOVERY = {
    "none": {},                                             # the expert's own driving only
    "dart": {"recorder.perturbation.enabled": True},        # DART bursts of command noise, clean labels
}

#: how the recording expert picks goals in worlds without a trail, or (``reactive``) steers without one (conf/sim/default.yaml expert.goal_mode)
EXPERT_GOALS = {
    "random": {},                                           # random far goals: detours the sensors cannot explain
    # drive through free space, turn for what is ahead; without the random cost field, whose bends no
    # sensor shows, re-aimed after each DART burst (see Expert.perturbed), turning to the side whose ray
    # runs free the longer (not a coin flip) on any-angle paths (Planner.shortcut: no grid tie-break bends)
    "ahead": {"expert.goal_mode": "ahead", "expert.noise_cost": 0.0, "expert.ahead_reaim": True,
              "expert.ahead_side": "clearance", "expert.shortcut": True},
    # no planner: steer by free rays inside the LiDAR's field of view and range (Expert.reactive_heading), so
    # every turn is one the current scan shows; the world's edge, which no sensor shows, is driven through
    # (an out-of-bounds reset) rather than turned at
    "reactive": {"expert.driver": "reactive", "expert.reactive.border": False},
    # the same, preferring to turn left (within expert.reactive.side_bonus of the right's score) instead of to
    # the side it turned last: the side of every turn is then a function of the current scan as well
    "reactive_left": {"expert.driver": "reactive", "expert.reactive.border": False, "expert.reactive.side": "left"},
}


#: where the waypoint labels come from (named data option ``labels``; preprocess ``labels.source``)
LABELS = {
    "odometry": {},                                         # the driven future (paper)
    # the expert's intended path at each sample (Expert.intended_path, recorded as the plan topic): the
    # decision taken from what it sees then, without the later ones; DART bursts keep their anchors
    "plan": {"recorder.plan.enabled": True},
}


def expert_goal_overrides(goals: str = "random") -> dict[str, Any]:
    """Sim config overrides of the ``expert_goals`` data option (see :data:`EXPERT_GOALS`)."""
    goals = str(goals)
    if goals not in EXPERT_GOALS:
        raise ValueError(f"data.prepare.expert_goals={goals!r}; allowed {list(EXPERT_GOALS)}")
    return dict(EXPERT_GOALS[goals])


def _settings(minutes: float, worlds: int, seed: int, kw: dict[str, Any]) -> dict[str, Any]:
    ec = load_config().embedded
    recovery = str(kw.get("recovery", "none"))
    if recovery not in RECOVERY:
        raise ValueError(f"data.prepare.recovery={recovery!r}; allowed {list(RECOVERY)}")
    goal_overrides = expert_goal_overrides(kw.get("expert_goals", "random"))
    labels = str(kw.get("labels", "odometry"))
    if labels not in LABELS:
        raise ValueError(f"data.prepare.labels={labels!r}; allowed {list(LABELS)}")
    s = {
        "version": EMBEDDED_VERSION,
        "source": _source_fingerprint(),
        "minutes": float(minutes),
        "worlds": int(worlds),
        "seed": int(seed),
        "format": str(kw.get("fmt", ec.format)),
        "night_share": float(kw.get("night_share", ec.night_share)),
        "biomes": list(kw.get("biomes", list(ec.biomes))),
        "lidar_points": int(kw.get("lidar_points", ec.lidar_points)),
        "rgb": [int(kw.get("rgb_width", ec.rgb.width)), int(kw.get("rgb_height", ec.rgb.height))],
        "thermal": [int(kw.get("thermal_width", ec.thermal.width)), int(kw.get("thermal_height", ec.thermal.height))],
        "overrides": {**goal_overrides, **dict(kw.get("overrides", {}) or {})},
    }
    if recovery != "none":  # only then, so that plain datasets keep their cache key
        s["recovery"] = recovery
    if labels != "odometry":  # likewise
        s["labels"] = labels
    return s


def _key(s: dict[str, Any]) -> str:
    return hashlib.sha1(json.dumps(s, sort_keys=True).encode()).hexdigest()[:12]


def embedded_key(minutes: float | None = None, worlds: int | None = None, seed: int = 0, **kw: Any) -> str:
    """Cache key (hash of the generation settings) of an embedded dataset."""
    ec = load_config().embedded
    return _key(_settings(ec.minutes if minutes is None else minutes, ec.worlds if worlds is None else worlds, seed, kw))


def ensure_embedded_dataset(cache_dir: str | Path, minutes: float | None = None, worlds: int | None = None,
                            seed: int = 0, **kw: Any) -> list[str]:
    """Return the processed dataset folders of the embedded simulator dataset, generating it first if
    it is not cached yet.

    The bags are recorded with the ``sim`` topic map (training split worlds, biomes cycled, about a
    third at night) by :func:`mammoth.sim.recorder.record_dataset`, in parallel processes, then processed
    with :func:`mammoth.data.preprocess.preprocess_bags`. Everything lives in ``cache_dir/sim-<hash of the
    settings>``: finished bags and shards are kept when a generation is interrupted, so the next call resumes
    where it stopped; ``DONE`` (written atomically, last) publishes the dataset, and a lock file keeps two
    processes from generating the same dataset at once. ``meta.json`` states the size and generation time.

    Args:
        cache_dir: cache root.
        minutes: total minutes of driving (default ``embedded.minutes`` in conf/sim/default.yaml).
        worlds: number of worlds (default ``embedded.worlds``); one bag each.
        seed: dataset seed (selects other training worlds and noise).
        **kw: ``recovery`` (``none`` | ``dart``: see :data:`RECOVERY`), ``expert_goals`` (``random`` |
            ``ahead`` | ``reactive``: see :data:`EXPERT_GOALS`), ``labels`` (``odometry`` | ``plan``: see
            :data:`LABELS`), ``fmt`` (ros1|mcap), ``night_share``,
            ``biomes``, ``lidar_points``, ``rgb_width``, ``rgb_height``, ``thermal_width``, ``thermal_height``,
            ``overrides`` (sim config overrides), ``workers`` (parallel recording processes; default
            min(worlds, cpus)), ``progress``.
    """

    from mammoth.sim.recorder import cpu_count, record_dataset

    ec = load_config().embedded
    minutes = float(ec.minutes if minutes is None else minutes)
    worlds = int(ec.worlds if worlds is None else worlds)
    s = _settings(minutes, worlds, seed, kw)
    final = Path(cache_dir).resolve() / f"sim-{_key(s)}"  # absolute: DONE must not depend on the cwd
    if (final / "DONE").exists():
        return _published(final)
    with generation_lock(final) as finished_meanwhile:
        if finished_meanwhile:
            return _published(final)
        t0 = time.time()
        ov = {"sensors.lidar.points_per_scan": s["lidar_points"], "sensors.rgb.width": s["rgb"][0],
              "sensors.rgb.height": s["rgb"][1], "sensors.thermal.width": s["thermal"][0],
              "sensors.thermal.height": s["thermal"][1], **RECOVERY[s.get("recovery", "none")],
              **LABELS[s.get("labels", "odometry")], **s["overrides"]}
        workers = int(kw.get("workers", min(worlds, cpu_count())))
        results = record_dataset(final / "bags", minutes, worlds, fmt=s["format"], source="sim", seed=seed,
                                 split="train", night_share=s["night_share"], overrides=ov, workers=workers,
                                 progress=bool(kw.get("progress", True)), biomes=s["biomes"])
        t_rec = time.time() - t0
        from mammoth.data.labels import LabelConfig
        from mammoth.data.preprocess import PreprocessConfig, preprocess_bags

        pre = PreprocessConfig(labels=LabelConfig(source=s.get("labels", "odometry")))
        preprocess_bags([r.path for r in results], "sim", final / "dataset", cfg=pre)  # resumes per shard
        size = sum(f.stat().st_size for f in (final / "dataset").rglob("*") if f.is_file())
        manifest = json.loads((final / "dataset" / "manifest.json").read_text())
        meta = {"settings": s, "record_seconds_this_call": t_rec, "total_seconds_this_call": time.time() - t0,
                "bags": [r.path.name for r in results], "dataset_bytes": size,
                "frames": sum(int(sh.get("num_frames", 0)) for sh in manifest.get("shards", [])),
                "anchors": sum(int(sh.get("num_anchors", 0)) for sh in manifest.get("shards", [])),
                "driving_seconds": sum(r.seconds for r in results),
                "expert_metrics": [r.metrics for r in results]}
        _atomic_write(final / "meta.json", json.dumps(meta, indent=2, default=float))
        _atomic_write(final / "DONE", json.dumps({"datasets": [str(final / "dataset")]}))
        log.info("embedded dataset %s: %.0f s of driving over %d worlds, %d frames (%d anchors), %.0f MB, "
                 "generated in %.1f min", final, meta["driving_seconds"], worlds, meta["frames"], meta["anchors"],
                 size / 1e6, meta["total_seconds_this_call"] / 60)
    return _published(final)


@contextmanager
def generation_lock(final: Path) -> Iterator[bool]:
    """Hold ``final``'s lock file for the generation; yields True when another process finished it while
    this one waited (its ``DONE`` exists), so a second process never generates the same set twice.

    The holder writes its pid into the lock file. A process whose parent holds the lock would wait for it
    forever: the recorder's workers are spawned and re-import the calling script, so a script that calls
    :func:`ensure_embedded_dataset` without a ``__main__`` guard does exactly that; it gets a RuntimeError."""
    import fcntl

    final.mkdir(parents=True, exist_ok=True)
    with open(final / ".lock", "a+") as lock:  # not "w": that would erase the holder's pid
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            holder = lock.read().strip()
            if holder and holder == str(os.getppid()):
                raise RuntimeError(
                    f"{final}: this process was started by the one generating this dataset (pid {holder}) and "
                    "would wait for it forever; call ensure_embedded_dataset under `if __name__ == \"__main__\":` "
                    "(the recorder's workers are spawned and re-import the calling script)") from None
            fcntl.flock(lock, fcntl.LOCK_EX)
        lock.seek(0)
        lock.truncate()
        lock.write(str(os.getpid()))
        lock.flush()
        yield (final / "DONE").exists()


def _published(final: Path) -> list[str]:
    return [str(p) for p in json.loads((final / "DONE").read_text())["datasets"]]


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)
