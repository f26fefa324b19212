"""Import datasets already processed for GNM/ViNT/NoMaD as RGB-only MAMMOTH datasets.

Input: a folder of trajectories, each a folder with ``0.jpg, 1.jpg, ...`` and ``traj_data.pkl`` (a dict
with ``position`` ``(T,2)`` and ``yaw`` ``(T,)``), as the GNM ``process_*`` scripts write them.
Output: the same format as bag preprocessing, one shard per trajectory. Thermal, LiDAR and velocity
are unavailable; there is no IMU, so the cost label is unknown: the manifest says
``cost_available: false`` and every cost reads as ``cost_unknown_value`` (0).

The GNM format has no depth. One optional extension is read when present: a ``depth/`` folder beside the
frames with ``depth/<i>.png`` (16-bit, millimetres along the optical axis, 0 = no return), stored as FlowNav's
depth prior. Real GNM datasets never have it; the simulator's stand-in corpus (:mod:`mammoth.sim.gnm_export`)
writes it for the FlowNav row from the same depth camera the simulator's robot data carry.
"""

from __future__ import annotations

import hashlib
import logging
import pickle
import re
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mammoth.data.labels import LabelConfig, local_waypoints, segment_runs
from mammoth.data.preprocess import (
    PreprocessConfig,
    PreprocessError,
    depth_to_u8,
    resize_frame,
    write_manifest,
)
from mammoth.data.sources import SourceConfig
from mammoth.data.storage import finish_shard, sha256_file, write_array

log = logging.getLogger("mammoth.data")


def find_gnm_trajectories(root: Path) -> list[Path]:
    """Folders under ``root`` (or ``root`` itself) that hold a ``traj_data.pkl``."""
    root = Path(root)
    if (root / "traj_data.pkl").is_file():
        return [root]
    return sorted(p.parent for p in root.rglob("traj_data.pkl"))


def _load_traj(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    with open(folder / "traj_data.pkl", "rb") as fh:
        data = pickle.load(fh)
    try:
        pos = np.asarray(data["position"], np.float64).reshape(-1, 2)
        yaw = np.asarray(data["yaw"], np.float64).reshape(-1)
    except (KeyError, TypeError, ValueError) as err:
        raise PreprocessError(f"{folder}/traj_data.pkl: needs 'position' (T,2) and 'yaw' (T,): {err}") from None
    if len(pos) != len(yaw):
        raise PreprocessError(f"{folder}/traj_data.pkl: {len(pos)} positions but {len(yaw)} yaws")
    if not (np.isfinite(pos).all() and np.isfinite(yaw).all()):
        raise PreprocessError(f"{folder}/traj_data.pkl: non-finite position or yaw")
    return pos, yaw


def _load_depth(folder: Path, n: int, image_size: int, max_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The optional depth frames ``depth/<i>.png`` (uint16 mm) as ``([n,S,S,1] uint8, [n] available)``; a missing
    or unreadable frame is marked unavailable, never faked."""
    out = np.zeros((n, image_size, image_size, 1), np.uint8)
    have = np.zeros(n, bool)
    for i in range(n):
        img = cv2.imread(str(folder / "depth" / f"{i}.png"), cv2.IMREAD_UNCHANGED)
        if img is None or img.ndim != 2 or img.dtype != np.uint16:
            continue
        out[i, :, :, 0] = resize_frame(depth_to_u8(img, "16UC1", max_m), image_size)
        have[i] = True
    return out, have


def import_gnm(
    root: Path,
    out_dir: Path,
    *,
    name: str = "gnm",
    rate_hz: float = 4.0,
    waypoint_spacing: int = 1,
    num_waypoints: int = 8,
    yaw_offset: float = 0.0,
    image_size: int = 96,
    split_seed: int = 0,
    val_fraction: float = 0.2,
    max_speed_mps: float | None = None,
    depth_max_m: float = 20.0,
) -> Path:
    """Convert every trajectory under ``root`` into the dataset folder ``out_dir``; returns it.

    ``rate_hz`` is the rate the GNM data was sampled at (metadata only); ``yaw_offset`` is added to the
    stored yaw (GNM's processing already applied dataset-specific offsets, so 0 by default).
    ``max_speed_mps`` is the platform's top speed for the waypoint normalisation (None: measured from the
    labels). ``depth_max_m`` maps the optional ``depth/<i>.png`` frames to 0..255 as bag preprocessing does.
    """
    trajs = find_gnm_trajectories(Path(root))
    if not trajs:
        raise PreprocessError(f"{root}: no trajectory folders with traj_data.pkl found")
    out_dir = Path(out_dir)
    shards_dir = out_dir / "shards"
    shards_dir.mkdir(parents=True, exist_ok=True)
    for leftover in shards_dir.glob(".tmp-*"):
        shutil.rmtree(leftover, ignore_errors=True)
    labels = LabelConfig(num_waypoints=num_waypoints, waypoint_spacing=waypoint_spacing)
    cfg = PreprocessConfig(rate_hz=rate_hz, image_size=image_size, labels=labels, split_seed=split_seed,
                           val_fraction=val_fraction)
    metas: list[dict[str, Any]] = []
    errors: list[str] = []
    period = round(1e9 / rate_hz)
    for folder in trajs:
        shard = re.sub(r"[^A-Za-z0-9_.-]+", "_", folder.name) + "-" + \
            hashlib.sha1(str(folder.resolve()).encode()).hexdigest()[:8]
        tmp = shards_dir / f".tmp-{shard}"
        try:
            pos, yaw = _load_traj(folder)
            n = len(pos)
            tmp.mkdir(parents=True)
            rgb = np.zeros((n, image_size, image_size, 3), np.uint8)
            have = np.zeros(n, bool)
            for i in range(n):
                img = cv2.imread(str(folder / f"{i}.jpg"), cv2.IMREAD_COLOR)
                if img is None:
                    continue  # missing/corrupt frame: RGB unavailable there, never faked
                rgb[i] = resize_frame(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), image_size)  # as the runtime resizes
                have[i] = True
            if not have.any():
                raise PreprocessError(f"{folder}: no readable JPEG frames (0.jpg ...)")
            depth = _load_depth(folder, n, image_size, depth_max_m) if (folder / "depth").is_dir() else None
            yaw_w = yaw + yaw_offset
            # GNM trajectories are already cut into forward-driving pieces; keep them as one run but
            # still split at jumps so corrupt odometry cannot produce huge labels
            run = segment_runs(pos, yaw_w, np.ones(n, bool), 1.0 / rate_hz,
                               LabelConfig(max_backward_speed=float("inf")))
            wps, wp_valid = local_waypoints(pos, yaw_w, run, labels)
            available = np.zeros((n, 4), bool)
            available[:, 0] = have
            write_array(tmp / "rgb.npy", rgb)
            write_array(tmp / "points.npy", np.zeros((0, 4), np.float32))
            write_array(tmp / "point_offsets.npy", np.zeros(n + 1, np.int64))
            write_array(tmp / "t_ns.npy", np.arange(n, dtype=np.int64) * period)
            write_array(tmp / "run_id.npy", run)
            write_array(tmp / "velocity.npy", np.zeros(n, np.float32))
            write_array(tmp / "available.npy", available)
            write_array(tmp / "waypoints.npy", wps)
            write_array(tmp / "waypoint_valid.npy", wp_valid)
            write_array(tmp / "cost_raw.npy", np.full((n, num_waypoints), np.nan, np.float32))
            if depth is not None:
                write_array(tmp / "depth.npy", depth[0])
                write_array(tmp / "depth_available.npy", depth[1])
            ident = {"path": str(folder.resolve()), "size": (folder / "traj_data.pkl").stat().st_size,
                     "sha256": sha256_file(folder / "traj_data.pkl"), "mtime_ns": 0}
            availability = {"rgb": float(have.mean()), "thermal": 0.0, "lidar": 0.0, "velocity": 0.0}
            if depth is not None:
                availability["depth"] = float(depth[1].mean())
            meta = {"source_file": ident, "settings": "gnm", "num_frames": n, "num_points": 0,
                    "num_runs": int(run.max() + 1) if n else 0, "num_anchors": int(wp_valid.sum()),
                    "modalities": ["rgb"] + (["depth"] if depth is not None else []),
                    "availability": availability, "warnings": []}
            metas.append(finish_shard(tmp, shards_dir / shard, meta))
        except Exception as err:  # noqa: BLE001 - one bad trajectory must not stop the import
            shutil.rmtree(tmp, ignore_errors=True)
            msg = str(err) if isinstance(err, PreprocessError) else f"{folder}: {type(err).__name__}: {err}"
            log.error(msg)
            errors.append(msg)
    if not metas:
        raise PreprocessError("no GNM trajectory could be imported:\n  " + "\n  ".join(errors))
    keep = {m["name"] for m in metas}
    for d in shards_dir.iterdir():
        if d.is_dir() and d.name not in keep:
            shutil.rmtree(d, ignore_errors=True)
    source = SourceConfig(name=name, topics={"rgb": None, "thermal": None, "lidar": None, "imu": None,
                                             "odom": None, "depth": None}, yaw_offset=yaw_offset,
                          depth_max_m=float(depth_max_m), max_speed_mps=max_speed_mps)
    write_manifest(out_dir, source, cfg, metas, errors, kind="gnm",
                   extra={"cost_note": "GNM data has no IMU: cost is unknown and reads as cost_unknown_value"})
    return out_dir
