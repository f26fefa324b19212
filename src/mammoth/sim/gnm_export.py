"""The GNM-format stand-in corpus: what pretrains the NoMaD and FlowNav rows in place of the GNM datasets.

In the paper, NoMaD and FlowNav are the authors' released models, trained on the GNM dataset mixture (RECON,
SCAND, GoStanford, TartanDrive, ...: folders of ``0.jpg, 1.jpg, ...`` and ``traj_data.pkl`` at 4 Hz, RGB and
odometry only), and the *-FT* rows fine-tune those on the robot's data. Nothing is downloaded here, so the
project makes its own GNM-format corpus the same way those datasets were made from robot logs: the simulator's
expert drives worlds of the ``gnm`` split (``splits.gnm`` in ``conf/sim/default.yaml``), disjoint from the
worlds of the robot data (``train``) and of the evaluation (``test``); the bags (camera and odometry only) are
processed as GNM's ``process_bags.py`` does (a frame every 1 / 4 Hz with the odometry pose at its stamp, cut
into trajectories where the robot was reset or drove backwards) into trajectory folders, which the existing
importer (:func:`mammoth.data.gnm_import.import_gnm`) turns into an RGB-only dataset with unknown cost.
The corpus is daytime driving without recovery bursts (the GNM datasets are daytime logs of ordinary driving).

FlowNav's depth prior: the GNM format has no depth (FlowNav computes its prior from the RGB with a depth
network). With ``depth=True`` (the FlowNav row) each trajectory folder also holds ``depth/<i>.png`` from the
simulator's depth camera registered to the RGB camera, the same prior the simulator's robot data give the
FlowNav-FT row; the importer reads that optional extension, which real GNM data never have.

Layout and caching as for the embedded robot dataset (:mod:`mammoth.sim.embedded`, whose recorder, cache key
and atomic publication this reuses): ``cache_dir/gnm-<hash of the settings>/{bags, gnm, dataset}``; finished
bags and exported trajectory folders are kept when a generation is interrupted and the next call resumes;
``DONE`` (written last, atomically) publishes the dataset; a lock keeps two processes from building it twice;
``meta.json`` states its size and generation time.
"""

from __future__ import annotations

import json
import logging
import os
import pickle
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from mammoth.sim.config import load_config
from mammoth.sim.embedded import (
    EMBEDDED_VERSION,
    _atomic_write,
    _key,
    _published,
    expert_goal_overrides,
    generation_lock,
)

log = logging.getLogger(__name__)

#: bump when the export changes in a way that should invalidate cached stand-in corpora
GNM_STANDIN_VERSION = 1
#: world split of the stand-in's worlds (conf/sim/default.yaml ``splits``)
GNM_SPLIT = "gnm"
#: GNM's processing samples every dataset at 4 Hz (visualnav-transformer ``process_bags.py --sample-rate``)
GNM_RATE_HZ = 4.0
#: topic maps the stand-in is recorded with (conf/data/source/): camera and odometry, plus depth for FlowNav
SOURCES = {False: "gnm_standin", True: "gnm_standin_depth"}
#: settings of the robot data's recipe that a scale may set under ``data.prepare`` and that do not apply to a
#: camera-and-odometry corpus of ordinary driving: accepted, logged, left out of the cache key
ROBOT_ONLY = ("recovery", "labels", "lidar_points", "thermal_width", "thermal_height")  # GNM labels are positions
#: a trajectory folder needs at least this many frames
MIN_FRAMES = 2


def check_split_disjoint(cfg: Any = None) -> None:
    """Refuse a ``gnm`` world split whose seed range overlaps the robot data's (``train``) or the evaluation's
    (``test``): the stand-in must never drive a world the robot data or the evaluation use."""
    cfg = load_config() if cfg is None else cfg
    if GNM_SPLIT not in cfg.splits:
        raise ValueError(f"conf/sim/default.yaml has no splits.{GNM_SPLIT} (the stand-in corpus's worlds)")
    g = cfg.splits[GNM_SPLIT]
    for other in ("train", "test"):
        o = cfg.splits[other]
        if int(g.seed_start) <= int(o.seed_end) and int(o.seed_start) <= int(g.seed_end):
            raise ValueError(f"splits.{GNM_SPLIT} seeds [{g.seed_start}, {g.seed_end}] overlap splits.{other} "
                             f"[{o.seed_start}, {o.seed_end}]: the stand-in would drive {other} worlds")


def _settings(minutes: float, worlds: int, seed: int, depth: bool, rate_hz: float, image_size: int,
              rgb_width: int | None, rgb_height: int | None, night_share: float, biomes: list[str] | None,
              overrides: dict[str, Any] | None) -> dict[str, Any]:
    from omegaconf import OmegaConf

    from mammoth.data.sources import load_source

    cfg = load_config()
    check_split_disjoint(cfg)
    src = load_source(SOURCES[bool(depth)])
    ec = cfg.embedded
    split = OmegaConf.to_container(cfg.splits[GNM_SPLIT], resolve=True)
    return {
        "version": GNM_STANDIN_VERSION,
        "simulator": EMBEDDED_VERSION,  # what invalidates recorded simulator data in general
        "source": {"name": src.name, "topics": dict(sorted(src.topics.items())), "depth_max_m": src.depth_max_m},
        "split": {GNM_SPLIT: split},
        "minutes": float(minutes),
        "worlds": int(worlds),
        "seed": int(seed),
        "depth": bool(depth),
        "rate_hz": float(rate_hz),
        "image_size": int(image_size),
        "night_share": float(night_share),
        "biomes": list(biomes) if biomes else list(split["biomes"]),
        "rgb": [int(ec.rgb.width if rgb_width is None else rgb_width),
                int(ec.rgb.height if rgb_height is None else rgb_height)],
        "max_speed_mps": float(cfg.env.max_speed),
        "overrides": dict(overrides or {}),
    }


def gnm_standin_key(minutes: float, worlds: int, seed: int = 0, **kw: Any) -> str:
    """Cache key (hash of the generation settings) of a stand-in corpus; same arguments as
    :func:`ensure_gnm_standin` (without ``cache_dir``)."""
    kw = {k: v for k, v in kw.items() if k not in (*ROBOT_ONLY, "workers", "progress")}
    return _key(_settings(minutes, worlds, seed, **_defaults(_driver_overrides(kw))))


def _driver_overrides(kw: dict[str, Any]) -> dict[str, Any]:
    """``expert_goals`` (how the driver picks goals) applies to the stand-in as to the robot data: both
    imitate the same driver; it becomes sim config overrides."""
    kw = dict(kw)
    goals = expert_goal_overrides(kw.pop("expert_goals", "random"))
    if goals:
        kw["overrides"] = {**goals, **dict(kw.get("overrides") or {})}
    return kw


def _defaults(kw: dict[str, Any]) -> dict[str, Any]:
    unknown = set(kw) - {"depth", "rate_hz", "image_size", "rgb_width", "rgb_height", "night_share", "biomes",
                         "overrides"}
    if unknown:
        raise TypeError(f"ensure_gnm_standin: unknown settings {sorted(unknown)}")
    return {"depth": False, "rate_hz": GNM_RATE_HZ, "image_size": 96, "rgb_width": None, "rgb_height": None,
            "night_share": 0.0, "biomes": None, "overrides": None, **kw}


def ensure_gnm_standin(cache_dir: str | Path, minutes: float, worlds: int, seed: int = 0, *,
                       workers: int | None = None, progress: bool = True, **kw: Any) -> list[str]:
    """The imported stand-in corpus (one dataset folder, in a list as ``data.prepare`` hooks return), generated
    first if it is not cached yet (see the module docstring).

    Args:
        cache_dir: cache root (``paths.cache_dir``).
        minutes: total minutes of driving, spread over ``worlds`` worlds of the ``gnm`` split (one bag each).
        seed: corpus seed (selects other ``gnm`` worlds and sensor noise).
        workers: parallel recording processes (default min(worlds, cpus)); progress: tqdm bar of sim seconds.
        **kw: ``depth`` (export the depth camera for FlowNav, default False), ``rate_hz`` (4, GNM's),
            ``image_size`` (96, the policy's), ``rgb_width`` / ``rgb_height`` (camera, default the embedded
            dataset's, ``embedded.rgb``), ``night_share`` (0: daytime, as the GNM datasets), ``biomes``
            (default the split's), ``overrides`` (sim config overrides), ``expert_goals`` (the driver's goal
            choice, as for the robot data). The robot data's ``recovery``, ``labels`` (GNM trajectories are
            positions), ``lidar_points``, ``thermal_width`` and ``thermal_height`` (which a scale sets for
            both) are accepted and do not apply.
    """

    from mammoth.data.gnm_import import import_gnm
    from mammoth.data.sources import load_source
    from mammoth.sim.recorder import cpu_count, record_dataset

    ignored = {k: kw.pop(k) for k in ROBOT_ONLY if k in kw}
    opts = _defaults(_driver_overrides(kw))
    s = _settings(minutes, worlds, seed, **opts)
    final = Path(cache_dir).resolve() / f"gnm-{_key(s)}"  # absolute: DONE must not depend on the cwd
    if (final / "DONE").exists():
        return _published(final)
    if ignored:
        log.info("GNM stand-in: %s are robot-data settings and do not apply (camera and odometry of ordinary "
                 "driving, no recovery bursts)", ignored)
    with generation_lock(final) as finished_meanwhile:
        if finished_meanwhile:
            return _published(final)
        t0 = time.time()
        source = SOURCES[s["depth"]]
        ov = {"sensors.rgb.width": s["rgb"][0], "sensors.rgb.height": s["rgb"][1],
              "sensors.rgb.rate": s["rate_hz"], "sensors.depth.rate": s["rate_hz"],  # frames at GNM's rate
              "recorder.jpeg": True, "recorder.perturbation.enabled": False, **s["overrides"]}
        results = record_dataset(final / "bags", s["minutes"], s["worlds"], fmt="ros1", source=source, seed=seed,
                                 split=GNM_SPLIT, night_share=s["night_share"], overrides=ov,
                                 workers=int(workers or min(s["worlds"], cpu_count())), progress=progress,
                                 biomes=s["biomes"])
        t_rec = time.time()
        src = load_source(source)
        trajs = export_bags([r.path for r in results], final / "gnm", src, s["rate_hz"], s["max_speed_mps"])
        t_exp = time.time()
        dataset = import_gnm(final / "gnm", final / "dataset", name="gnm_standin", rate_hz=s["rate_hz"],
                             image_size=s["image_size"], max_speed_mps=s["max_speed_mps"],
                             depth_max_m=src.depth_max_m)
        t_imp = time.time()
        manifest = json.loads((dataset / "manifest.json").read_text())
        meta = {"settings": s, "ignored_robot_settings": ignored,
                "record_seconds_this_call": t_rec - t0, "export_seconds_this_call": t_exp - t_rec,
                "import_seconds_this_call": t_imp - t_exp, "total_seconds_this_call": t_imp - t0,
                "bags": [r.path.name for r in results], "world_seeds": [r.seed for r in results],
                "driving_seconds": sum(r.seconds for r in results), "trajectories": len(trajs),
                "frames": int(manifest["num_frames"]),
                "anchors": sum(int(sh.get("num_anchors", 0)) for sh in manifest.get("shards", [])),
                "bags_bytes": _bytes(final / "bags"), "gnm_bytes": _bytes(final / "gnm"),
                "dataset_bytes": _bytes(final / "dataset"), "expert_metrics": [r.metrics for r in results]}
        _atomic_write(final / "meta.json", json.dumps(meta, indent=2, default=float))
        _atomic_write(final / "DONE", json.dumps({"datasets": [str(dataset)]}))
        log.info("GNM stand-in %s: %.0f s of driving over %d gnm-split worlds, %d trajectories, %d frames (%d "
                 "anchors), %.0f MB of trajectory folders, generated in %.1f min", final, meta["driving_seconds"],
                 s["worlds"], len(trajs), meta["frames"], meta["anchors"], meta["gnm_bytes"] / 1e6,
                 meta["total_seconds_this_call"] / 60)
    return _published(final)


def _bytes(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())


def export_bags(bags: list[Path], out_dir: Path, source: Any, rate_hz: float, max_speed_mps: float) -> list[Path]:
    """GNM trajectory folders of every bag, ``out_dir/<bag stem>/<bag stem>_<k>/``; a bag exported by an earlier
    (interrupted) call is kept, not exported again. Returns every trajectory folder."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for leftover in out_dir.glob(".tmp-*"):
        shutil.rmtree(leftover, ignore_errors=True)
    folders: list[Path] = []
    for bag in bags:
        done = out_dir / Path(bag).stem
        if not done.is_dir():
            tmp = out_dir / f".tmp-{Path(bag).stem}"
            export_bag(Path(bag), tmp, source, rate_hz, max_speed_mps, name=Path(bag).stem)
            os.replace(tmp, done)
        folders += sorted(p for p in done.iterdir() if (p / "traj_data.pkl").is_file())
    return folders


def export_bag(bag: Path, out_dir: Path, source: Any, rate_hz: float, max_speed_mps: float,
               name: str | None = None) -> list[Path]:
    """One bag as GNM trajectory folders ``out_dir/<name>_<k>/`` (``0.jpg, 1.jpg, ...``, ``traj_data.pkl`` with
    ``position`` (T,2) and ``yaw`` (T,) in the odometry frame, and ``depth/<i>.png`` when the topic map has a
    depth topic), as GNM's processing makes them from a robot log: every camera frame (recorded at
    ``rate_hz``) with the odometry pose interpolated at its stamp, cut into trajectories where a step is
    faster than twice ``max_speed_mps`` (the simulator's reset after a collision) or the robot reverses."""
    from mammoth.data.bags import decoders as dec
    from mammoth.data.bags.reader import iter_raw, open_bag, ros_version
    from mammoth.data.labels import LabelConfig, segment_runs

    name = name or bag.stem
    rgb_t, odom_t, depth_t = source.topic("rgb"), source.topic("odom"), source.topic("depth")
    frames: list[tuple[int, bytes]] = []
    depth: dict[int, bytes] = {}
    odom: list[tuple[int, float, float, float]] = []
    version = ros_version(bag)
    with open_bag(bag) as reader:
        for topic, msgtype, _t, raw in iter_raw(reader, bag, [t for t in (rgb_t, odom_t, depth_t) if t]):
            if topic == odom_t:
                stamp, o = dec.decode_odometry_raw(raw, version)
                odom.append((stamp, float(o[0]), float(o[1]), float(dec.quaternion_yaw(o[3:7]))))
                continue
            msg = reader.deserialize(raw, msgtype)
            stamp = dec.stamp_ns(msg)
            if topic == rgb_t:
                frames.append((stamp, _jpeg(msg, msgtype)))
            else:
                depth[stamp] = _depth_png(msg)
    if not frames or len(odom) < 2:
        raise ValueError(f"{bag}: no camera frames or odometry on {rgb_t} / {odom_t}")
    frames.sort(key=lambda f: f[0])
    od = np.array(sorted(odom), np.float64)
    t = np.array([f[0] for f in frames], np.int64)
    inside = (t >= od[0, 0]) & (t <= od[-1, 0])
    keep = np.flatnonzero(inside)
    t = t[keep]
    pos = np.stack([np.interp(t, od[:, 0], od[:, 1]), np.interp(t, od[:, 0], od[:, 2])], axis=1)
    yaw = np.interp(t, od[:, 0], np.unwrap(od[:, 3]))
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi + source.yaw_offset  # the recorder took yaw_offset off
    period = 1.0 / float(rate_hz)
    gaps = np.r_[False, np.diff(t) > 1.5e9 * period]  # a dropped frame: a new trajectory
    run = segment_runs(pos, yaw, np.ones(len(t), bool), period, LabelConfig(max_speed=2.0 * max_speed_mps), gaps)
    out_dir.mkdir(parents=True, exist_ok=True)
    folders = []
    for r in range(int(run.max()) + 1 if len(run) else 0):
        idx = np.flatnonzero(run == r)
        if len(idx) < MIN_FRAMES:
            continue
        folder = out_dir / f"{name}_{len(folders)}"
        folder.mkdir()
        has_depth = depth_t is not None
        if has_depth:
            (folder / "depth").mkdir()
        for i, j in enumerate(idx):
            stamp, jpeg = frames[keep[j]]
            (folder / f"{i}.jpg").write_bytes(jpeg)
            if has_depth and stamp in depth:
                (folder / "depth" / f"{i}.png").write_bytes(depth[stamp])
        with open(folder / "traj_data.pkl", "wb") as fh:
            pickle.dump({"position": pos[idx].copy(), "yaw": yaw[idx].copy()}, fh)
        folders.append(folder)
    return folders


def _jpeg(msg: Any, msgtype: str) -> bytes:
    """A camera message as JPEG bytes: the recorder's own JPEG unchanged, anything else encoded."""
    import cv2

    from mammoth.data.bags import decoders as dec

    if msgtype.endswith("CompressedImage"):
        if "jpeg" in str(msg.format):
            return bytes(np.asarray(msg.data, np.uint8))
        img = dec.decode_compressed_image(msg)
    else:
        img = dec.decode_image(msg)
    return cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))[1].tobytes()


def _depth_png(msg: Any) -> bytes:
    """A 32FC1 depth image (metres) as a 16-bit PNG in millimetres, 0 where there is no return."""
    import cv2

    from mammoth.data.bags import decoders as dec

    metres = np.nan_to_num(np.asarray(dec.decode_image(msg), np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    return cv2.imencode(".png", np.clip(np.rint(metres * 1000.0), 0, 65535).astype(np.uint16))[1].tobytes()
