"""The embedded default dataset: a few minutes of simulated expert driving, generated on first use."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from mammoth.sim.config import load_config

#: bump when the simulator changes in a way that should invalidate cached datasets
#: (2: the bags carry the depth camera, ``/camera/depth/image``; version-1 datasets have no depth)
EMBEDDED_VERSION = 2


def _source_fingerprint() -> dict[str, Any]:
    """The parts of the ``sim`` topic map (conf/data/source/sim.yaml) that decide what a dataset holds: a
    topic added or removed there (as depth was) or a changed normalisation regenerates the dataset."""
    from mammoth.data.sources import load_source

    src = load_source("sim")
    return {"topics": dict(sorted(src.topics.items())), "depth_max_m": float(src.depth_max_m),
            "thermal": [float(src.thermal.min_kelvin), float(src.thermal.max_kelvin),
                        float(src.thermal.counts_per_kelvin)]}


def _settings(minutes: float, worlds: int, seed: int, kw: dict[str, Any]) -> dict[str, Any]:
    ec = load_config().embedded
    return {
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
        "overrides": dict(kw.get("overrides", {}) or {}),
    }


def embedded_key(minutes: float | None = None, worlds: int | None = None, seed: int = 0, **kw: Any) -> str:
    """Cache key (hash of the generation settings) of an embedded dataset."""
    ec = load_config().embedded
    s = _settings(ec.minutes if minutes is None else minutes, ec.worlds if worlds is None else worlds, seed, kw)
    return hashlib.sha1(json.dumps(s, sort_keys=True).encode()).hexdigest()[:12]


def ensure_embedded_dataset(cache_dir: str | Path, minutes: float | None = None, worlds: int | None = None,
                            seed: int = 0, **kw: Any) -> list[str]:
    """Return the processed dataset folders of the embedded simulator dataset, generating it first if
    it is not cached yet.

    The bags are recorded with the ``sim`` topic map (training split worlds, biomes cycled, about a
    third at night) by :func:`mammoth.sim.recorder.record_dataset`, then processed with
    :func:`mammoth.data.preprocess.preprocess_bags`. Everything is built in a temporary folder under
    ``cache_dir`` and renamed into ``cache_dir/sim-<hash of the settings>`` when complete, so an
    interrupted run leaves no half dataset behind.

    Args:
        cache_dir: cache root.
        minutes: total minutes of driving (default ``embedded.minutes`` in conf/sim/default.yaml).
        worlds: number of worlds (default ``embedded.worlds``).
        seed: dataset seed (selects other training worlds and noise).
        **kw: ``fmt`` (ros1|mcap), ``night_share``, ``biomes``, ``lidar_points``, ``rgb_width``,
            ``rgb_height``, ``thermal_width``, ``thermal_height``, ``overrides`` (sim config overrides),
            ``workers`` (parallel recording processes; default min(worlds, cpus)), ``progress``.
    """
    from mammoth.sim.recorder import cpu_count, record_dataset

    ec = load_config().embedded
    minutes = float(ec.minutes if minutes is None else minutes)
    worlds = int(ec.worlds if worlds is None else worlds)
    s = _settings(minutes, worlds, seed, kw)
    key = hashlib.sha1(json.dumps(s, sort_keys=True).encode()).hexdigest()[:12]
    root = Path(cache_dir)
    final = root / f"sim-{key}"
    if (final / "DONE").exists():
        return [str(p) for p in json.loads((final / "DONE").read_text())["datasets"]]
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".sim-{key}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    t0 = time.time()
    try:
        ov = {"sensors.lidar.points_per_scan": s["lidar_points"], "sensors.rgb.width": s["rgb"][0],
              "sensors.rgb.height": s["rgb"][1], "sensors.thermal.width": s["thermal"][0],
              "sensors.thermal.height": s["thermal"][1], **s["overrides"]}
        workers = int(kw.get("workers", min(worlds, cpu_count())))
        results = record_dataset(tmp / "bags", minutes, worlds, fmt=s["format"], source="sim", seed=seed,
                                 split="train", night_share=s["night_share"], overrides=ov, workers=workers,
                                 progress=bool(kw.get("progress", True)), biomes=s["biomes"])
        t_rec = time.time() - t0
        from mammoth.data.preprocess import preprocess_bags

        preprocess_bags([r.path for r in results], "sim", tmp / "dataset")
        meta = {"settings": s, "record_seconds": t_rec, "total_seconds": time.time() - t0,
                "bags": [r.path.name for r in results],
                "expert_metrics": [r.metrics for r in results]}
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2, default=float))
        # DONE is written before the rename, so the rename alone publishes a complete dataset.
        (tmp / "DONE").write_text(json.dumps({"datasets": [str(final / "dataset")]}))
        if final.exists() and not (final / "DONE").exists():  # a broken leftover: replace it
            shutil.rmtree(final, ignore_errors=True)
        try:
            os.replace(tmp, final)
        except OSError:  # another process published first: use theirs
            if not (final / "DONE").exists():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
            return [str(p) for p in json.loads((final / "DONE").read_text())["datasets"]]
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return [str(final / "dataset")]
