"""Bags in, a memory-mapped training dataset out (one folder per source/platform).

Per bag (in parallel processes): one streaming pass over the mapped topics. Odometry and IMU are kept
whole (they are small); for image and LiDAR topics only the message nearest to each sample time
(within a tolerance) is kept and decoded, picked from the header stamp read straight from the
serialised bytes, so most of a bag is never deserialised. Frames are resized/cropped on the fly and
LiDAR points spooled to disk, so memory stays bounded for hour-long bags. Labels follow from the
resampled odometry and IMU (:mod:`mammoth.data.labels`).

Every bag becomes a shard written to a temporary folder and renamed when complete; the manifest is
written last. A rerun skips shards whose source file (size, mtime) and settings are unchanged and
whose arrays verify against their checksums, redoes the rest and deletes leftovers.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import re
import shutil
import time
from collections import Counter, defaultdict, deque
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm.auto import tqdm

from mammoth.data.bags import decoders as dec
from mammoth.data.bags.checks import (
    CalibrationError,
    heading_disagreement,
    lidar_extrinsic,
    resolve_vertical_axis,
)
from mammoth.data.bags.reader import BagReadError, iter_raw, open_bag, ros_version
from mammoth.data.labels import (
    LabelConfig,
    band_power,
    cost_statistics,
    local_waypoints,
    plan_waypoints,
    psd_plan,
    resample_odometry,
    segment_runs,
    vertical_axis,
    waypoint_band_power,
)
from mammoth.data.sources import SourceConfig, load_source
from mammoth.data.storage import (
    MANIFEST,
    SCHEMA_VERSION,
    DatasetIntegrityError,
    atomic_write_json,
    compute_split,
    finish_shard,
    read_shard_meta,
    sha256_file,
    verify_shard_dir,
    write_array,
    write_verified_stamp,
)

log = logging.getLogger("mammoth.data")

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
LIDAR_TYPES = ("sensor_msgs/msg/PointCloud2", "livox_ros_driver/msg/CustomMsg", "livox_ros_driver2/msg/CustomMsg")
EXPECTED_TYPES: dict[str, tuple[str, ...]] = {
    "rgb": IMAGE_TYPES, "thermal": IMAGE_TYPES, "depth": IMAGE_TYPES, "lidar": LIDAR_TYPES,
    "imu": ("sensor_msgs/msg/Imu",), "odom": ("nav_msgs/msg/Odometry",),
    "perturbation": ("geometry_msgs/msg/TwistStamped",), "plan": ("nav_msgs/msg/Path",),
}
#: values of ``labels.source``
LABEL_SOURCES = ("odometry", "plan")
FRAME_MODALITIES = ("rgb", "thermal", "depth", "lidar")


class PreprocessError(RuntimeError):
    """Preprocessing could not produce a dataset (every bag failed, bad settings...)."""


class BagProblem(RuntimeError):
    """A bag cannot be turned into a shard; the message names file, topic and problem."""


@dataclass
class PreprocessConfig:
    """Preprocessing settings (mirrored by ``conf/data/preprocess/default.yaml``)."""

    #: sample rate of the dataset in Hz (paper/NoMaD: 4 Hz)
    rate_hz: float = 4.0
    #: a camera frame further than this from the sample time (s) leaves the modality unavailable
    image_tolerance_s: float = 0.1
    #: same for LiDAR scans
    lidar_tolerance_s: float = 0.1
    #: same for the odometry message that gives the ego velocity
    odom_tolerance_s: float = 0.1
    #: square image size stored (paper: 96x96)
    image_size: int = 96
    #: PointPillars crop (paper): x in [0, 25.6) m, y in [-17.92, 17.92) m; z unbounded by default
    point_range_x: tuple[float, float] = (0.0, 25.6)
    point_range_y: tuple[float, float] = (-17.92, 17.92)
    point_range_z: tuple[float, float] | None = None
    #: use header stamps (falls back to the bag's log time when a stamp is zero)
    use_header_stamps: bool = True
    #: how late (s) an out-of-order message may arrive and still compete for its sample
    reorder_slack_s: float = 0.5
    #: helper threads decoding picked frames while the bag is read (0 = decode inline)
    decode_threads: int = 2
    #: warn when a present camera/LiDAR topic fills fewer than this share of the samples
    low_availability_warning: float = 0.5
    #: warn when the LiDAR crop (after the sensor-to-base transform) keeps less than this share of the points
    min_lidar_crop_share: float = 0.25
    #: a bag whose odometry heading is more than 45 deg off the direction of travel on more than this
    #: share of its moving steps is refused (the message names the fixing yaw_offset); None = no check
    heading_disagree_share: float | None = 0.5
    #: steps slower than this (m/s) say nothing about the heading (turning on the spot, standing)
    heading_min_speed: float = 0.3
    #: optional depth model file for FlowNav: torch.export ``.pt2`` or TorchScript, RGB [B,3,S,S] in 0..1 ->
    #: metric depth [B,1,S,S]
    depth_model: str | None = None
    #: waypoint and cost label settings
    labels: LabelConfig = field(default_factory=LabelConfig)
    #: default train/val split stored in the manifest
    split_seed: int = 0
    val_fraction: float = 0.2
    split_block_s: float = 10.0
    #: datasets with fewer than this many blocks of split_block_s use proportionally shorter blocks
    min_split_blocks: int = 20

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> PreprocessConfig:
        """Build from a (Hydra/YAML) mapping."""
        data = dict(data or {})
        if "labels" in data:
            data["labels"] = LabelConfig.from_dict(data["labels"])
        for key in ("point_range_x", "point_range_y", "point_range_z"):
            if data.get(key) is not None:
                data[key] = tuple(float(v) for v in data[key])
        return cls(**data)

    def validate(self) -> None:
        """Reject settings that would silently produce wrong labels."""
        if self.rate_hz <= 0:
            raise PreprocessError(f"rate_hz must be positive, got {self.rate_hz}")
        half = 0.5 / self.rate_hz
        for key in ("image_tolerance_s", "lidar_tolerance_s", "odom_tolerance_s"):
            v = getattr(self, key)
            if not 0 < v <= half:
                raise PreprocessError(f"{key}={v} must lie in (0, {half}] (half the sample period at {self.rate_hz} Hz)")
        if self.labels.source not in LABEL_SOURCES:
            raise PreprocessError(f"labels.source={self.labels.source!r}; allowed {list(LABEL_SOURCES)}")
        if self.depth_model is not None and not Path(self.depth_model).is_file():
            raise PreprocessError(f"depth_model {self.depth_model}: file not found")

    def fingerprint(self) -> dict[str, Any]:
        """Settings that change shard contents (the split does not)."""
        d = asdict(self)
        for key in ("split_seed", "val_fraction", "split_block_s", "min_split_blocks"):
            d.pop(key)
        if d["labels"]["source"] == "odometry":  # the default: shards made before the option keep their key
            d["labels"].pop("source")
        return d


# ------------------------------------------------------------------------------------------ frame picking
class _NearestPicker:
    """Keep, per sample slot ``k`` (time ``k * period``), the message closest to it within ``tol``.

    A slot is released (decoded) once the stream has moved ``tol + slack`` past it, so only a few raw
    messages are held at a time.
    """

    def __init__(self, period_ns: int, tol_ns: int, slack_ns: int) -> None:
        self.period, self.tol, self.slack = period_ns, tol_ns, slack_ns
        self.best: dict[int, tuple[int, int, str, bytes]] = {}
        self.released_upto = -(1 << 62)
        self.late = 0

    def offer(self, stamp: int, msgtype: str, raw: bytes) -> list[tuple[int, int, str, bytes]]:
        k = (stamp + self.period // 2) // self.period
        d = abs(stamp - k * self.period)
        if d <= self.tol:
            if k <= self.released_upto:
                self.late += 1
            else:
                cur = self.best.get(k)
                if cur is None or d < cur[0]:
                    self.best[k] = (d, stamp, msgtype, raw)
        limit = stamp - self.slack - self.tol
        ready = [k for k in self.best if k * self.period < limit]
        return self._release(sorted(ready))

    def flush(self) -> list[tuple[int, int, str, bytes]]:
        return self._release(sorted(self.best))

    def _release(self, ks: list[int]) -> list[tuple[int, int, str, bytes]]:
        out = []
        for k in ks:
            _, stamp, msgtype, raw = self.best.pop(k)
            out.append((k, stamp, msgtype, raw))
            self.released_upto = max(self.released_upto, k)
        return out


class _PointSpool:
    """Append-only float32 [*,4] file so hour-long bags do not hold every scan in memory."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fh = open(path, "wb")  # noqa: SIM115 - closed in gather()
        self.rows = 0
        self.index: dict[int, tuple[int, int]] = {}

    def add(self, k: int, pts: np.ndarray) -> None:
        self.fh.write(np.ascontiguousarray(pts, np.float32).tobytes())
        self.index[k] = (self.rows, len(pts))
        self.rows += len(pts)

    def gather(self, ks: np.ndarray, out_path: Path) -> np.ndarray:
        """Write ``points.npy`` in sample order and return the ``[n+1]`` offsets."""
        self.fh.close()
        counts = np.array([self.index.get(int(k), (0, 0))[1] for k in ks], np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        mm = np.lib.format.open_memmap(out_path, mode="w+", dtype=np.float32, shape=(int(offsets[-1]), 4))
        if self.rows:
            src = np.memmap(self.path, dtype=np.float32, mode="r", shape=(self.rows, 4))
            for i, k in enumerate(ks):
                entry = self.index.get(int(k))
                if entry is not None and entry[1]:
                    mm[offsets[i]:offsets[i + 1]] = src[entry[0]:entry[0] + entry[1]]
            del src
        del mm  # no msync: the page cache serves readers; atomicity comes from the folder rename
        self.path.unlink(missing_ok=True)
        return offsets


# ------------------------------------------------------------------------------------------ frame decoding
def _to_rgb(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        if img.dtype != np.uint8:
            img = _scale_to_u8(img)
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    return img


def _scale_to_u8(img: np.ndarray) -> np.ndarray:
    if img.dtype == np.uint16:
        return (img >> 8).astype(np.uint8)
    f = np.nan_to_num(img.astype(np.float32))
    lo, hi = float(f.min()), float(f.max())
    return ((f - lo) / max(hi - lo, 1e-6) * 255).astype(np.uint8)


def thermal_to_u8(img: np.ndarray, source: SourceConfig) -> np.ndarray:
    """Normalise a thermal frame to uint8 with the source's fixed Kelvin window (see ThermalNormalisation)."""
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.dtype == np.uint8:
        return img
    th = source.thermal
    kelvin = img.astype(np.float32) / th.counts_per_kelvin if img.dtype == np.uint16 else img.astype(np.float32)
    scaled = (kelvin - th.min_kelvin) / (th.max_kelvin - th.min_kelvin)
    return (np.clip(np.nan_to_num(scaled), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def depth_to_u8(img: np.ndarray, msg_encoding: str, max_m: float) -> np.ndarray:
    """Depth image (32FC1 metres or 16UC1 millimetres) -> uint8 over [0, max_m]; invalid -> 0."""
    if img.ndim == 3:
        raise dec.DecodeError(f"depth image must have one channel, got encoding {msg_encoding!r}")
    metres = img.astype(np.float32) / 1000.0 if img.dtype == np.uint16 else img.astype(np.float32)
    metres = np.nan_to_num(metres, nan=0.0, posinf=0.0, neginf=0.0)
    return (np.clip(metres / max_m, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _decode_image_msg(msg: Any, msgtype: str) -> np.ndarray:
    if msgtype.endswith("CompressedImage"):
        return dec.decode_compressed_image(msg)
    return dec.decode_image(msg)


def decimate(img: np.ndarray, size: int) -> np.ndarray:
    """Integer-stride decimation of a large frame, keeping it >= 2x ``size`` (the first stage of
    :func:`resize_frame`; per-pixel normalisations commute with it, so the runtime applies them after it)."""
    stride = min(img.shape[0], img.shape[1]) // (2 * size)
    return img[::stride, ::stride] if stride >= 2 else img


def resize_frame(img: np.ndarray, size: int) -> np.ndarray:
    """Area-average resize to ``size`` x ``size``; large frames are first decimated by an integer stride
    (still >= 2x the target, so the area filter keeps anti-aliasing) to halve the work. The training data
    and the runtime both resize with this function, so a robot sees what the policy was trained on."""
    img = decimate(img, size)
    if img.shape[0] == size and img.shape[1] == size:
        return np.ascontiguousarray(img)
    return cv2.resize(np.ascontiguousarray(img), (size, size), interpolation=cv2.INTER_AREA)


# ------------------------------------------------------------------------------------------ per bag
def shard_name(bag: Path) -> str:
    """Stable shard folder name: bag stem plus a hash of its absolute path (same stems do not clash)."""
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", bag.name)
    digest = hashlib.sha1(str(bag.resolve()).encode()).hexdigest()[:8]
    return f"{stem}-{digest}"


def _source_identity(bag: Path) -> dict[str, Any]:
    files = sorted(p for p in bag.rglob("*") if p.is_file()) if bag.is_dir() else [bag]
    size = sum(p.stat().st_size for p in files)
    mtime = max(p.stat().st_mtime_ns for p in files)
    h = hashlib.sha256()
    for p in files:
        h.update(sha256_file(p).encode())
    return {"path": str(bag.resolve()), "size": size, "mtime_ns": mtime, "sha256": h.hexdigest()}


def _settings_fingerprint(source: SourceConfig, cfg: PreprocessConfig) -> str:
    src = source.to_dict()
    src.pop("path", None)
    blob = json.dumps({"source": src, "cfg": cfg.fingerprint(), "schema": SCHEMA_VERSION}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


@dataclass
class _BagResult:
    bag: str
    status: str                      # "ok", "skipped" or "error"
    warnings: list[str] = field(default_factory=list)
    error: str | None = None
    meta: dict[str, Any] | None = None
    seconds: float = 0.0


def process_bag(bag: Path, source: SourceConfig, cfg: PreprocessConfig, shards_dir: Path) -> _BagResult:
    """Turn one bag into one shard under ``shards_dir``; never raises (errors are in the result)."""
    t0 = time.perf_counter()
    bag = Path(bag)
    name = shard_name(bag)
    tmp = shards_dir / f".tmp-{name}-{os.getpid()}"
    warns: list[str] = []
    try:
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        meta = _build_shard(bag, source, cfg, tmp, warns)
        meta = finish_shard(tmp, shards_dir / name, meta)
        return _BagResult(str(bag), "ok", warns, meta=meta, seconds=time.perf_counter() - t0)
    except Exception as err:  # noqa: BLE001 - one bad bag must not stop the others
        shutil.rmtree(tmp, ignore_errors=True)
        msg = str(err) if isinstance(err, (BagProblem, BagReadError)) else f"{bag}: {type(err).__name__}: {err}"
        return _BagResult(str(bag), "error", warns, error=msg, seconds=time.perf_counter() - t0)


def _build_shard(bag: Path, source: SourceConfig, cfg: PreprocessConfig, tmp: Path, warns: list[str]) -> dict[str, Any]:
    version = ros_version(bag)
    period = round(1e9 / cfg.rate_hz)
    slack = int(cfg.reorder_slack_s * 1e9)
    size = cfg.image_size
    # hashing a multi-GB bag costs as much as decoding it; hashlib and file reads release the GIL,
    # so the checksum runs alongside the decoding pass
    hasher = ThreadPoolExecutor(max_workers=1)
    identity_future = hasher.submit(_source_identity, bag)

    with open_bag(bag, notes=warns) as reader:
        present = {c.topic: c.msgtype for c in reader.connections}
        modality_of: dict[str, str] = {}
        for modality, topic in source.topics.items():
            if topic is None:
                continue
            if modality == "plan" and cfg.labels.source != "plan":
                continue  # read only when it is the label
            if topic not in present:
                if modality == "perturbation":  # optional: only perturbed (DART) recordings carry it
                    continue
                if modality == "plan":
                    raise BagProblem(f"{bag}: topic {topic} (plan) not found in bag; labels.source=plan takes the "
                                     f"waypoints from it (topics present: {sorted(present)})")
                if modality == "odom":
                    raise BagProblem(f"{bag}: topic {topic} (odom) not found in bag; odometry is required "
                                     f"for labels (topics present: {sorted(present)})")
                warns.append(f"{bag}: topic {topic} ({modality}) not found in bag; {modality} marked unavailable")
                continue
            if present[topic] not in EXPECTED_TYPES[modality]:
                warns.append(f"{bag}: topic {topic} ({modality}) has type {present[topic]}, expected one of "
                             f"{list(EXPECTED_TYPES[modality])}; {modality} marked unavailable")
                continue
            modality_of[topic] = modality

        pickers = {t: _NearestPicker(period, int(getattr(cfg, "lidar_tolerance_s" if m == "lidar"
                                                            else "image_tolerance_s") * 1e9), slack)
                   for t, m in modality_of.items() if m in FRAME_MODALITIES}
        frames: dict[str, dict[int, np.ndarray]] = defaultdict(dict)
        spool = _PointSpool(tmp / "points.spool")
        odom_t: list[int] = []
        odom_v: list[np.ndarray] = []
        imu_t: list[int] = []
        imu_v: list[np.ndarray] = []
        perturbed_t: list[int] = []  # stamps of non-zero perturbation messages (DART recordings)
        plan_t: list[int] = []  # labels.source=plan: stamps of the plan messages and their poses
        plan_v: list[np.ndarray] = []
        problems: dict[str, Counter[str]] = defaultdict(Counter)
        empty_scans: Counter[str] = Counter()
        last_stamp: dict[str, int] = {}
        disorder: Counter[str] = Counter()
        msg_count: Counter[str] = Counter()

        box = (cfg.point_range_x, cfg.point_range_y, cfg.point_range_z)
        lidar_topic = next((t for t, m in modality_of.items() if m == "lidar"), None)
        extrinsic = lidar_extrinsic(reader, lidar_topic, source.topics.get("odom"), source.lidar_extrinsic,
                                    str(bag)) if lidar_topic else None
        warns.extend(extrinsic.warnings if extrinsic else [])
        to_base = extrinsic.matrix if extrinsic else None
        crop_counts = [0, 0]  # valid points decoded, points kept by the crop

        def decode_frame(topic: str, k: int, msgtype: str, raw: bytes) -> tuple[str, str, int, Any]:
            """Decode one picked message; returns what to record (no shared state is touched here,
            so this can run in a helper thread: OpenCV and numpy release the GIL)."""
            modality = modality_of[topic]
            try:
                if modality == "lidar":
                    if msgtype.endswith("CustomMsg"):
                        pts = dec.decode_livox_custom_raw(raw, version)  # no per-point Python objects
                        if len(pts) == 0:
                            return ("empty", topic, k, None)
                        return ("points", topic, k, dec.transform_and_crop(pts, box, to_base))
                    msg = reader.deserialize(raw, msgtype)
                    if int(msg.width) * int(msg.height) == 0:
                        return ("empty", topic, k, None)
                    return ("points", topic, k, dec.decode_pointcloud2_counted(msg, crop=box, transform=to_base))
                msg = reader.deserialize(raw, msgtype)
                img = _decode_image_msg(msg, msgtype)
                if modality == "rgb":
                    return ("image", "rgb", k, resize_frame(_to_rgb(img), size))
                if modality == "thermal":
                    return ("image", "thermal", k, resize_frame(thermal_to_u8(img, source), size)[:, :, None])
                enc = getattr(msg, "encoding", getattr(msg, "format", ""))
                return ("image", "depth", k, resize_frame(depth_to_u8(img, str(enc), source.depth_max_m), size)[:, :, None])
            except dec.DecodeError as err:
                return ("problem", topic, k, str(err))
            except Exception as err:  # noqa: BLE001 - a malformed message must not kill the bag
                return ("problem", topic, k, f"{type(err).__name__}: {err}")

        def record(result: tuple[str, str, int, Any]) -> None:
            kind, name, k, value = result
            if kind == "points":
                value, n_valid = value
                crop_counts[0] += n_valid
                crop_counts[1] += len(value)
                if len(value):
                    spool.add(k, value)
            elif kind == "image":
                frames[name][k] = value
            elif kind == "empty":
                empty_scans[name] += 1
            else:
                problems[name][value] += 1

        # decoding overlaps with reading in a helper thread; a bounded queue caps the raw messages held
        decoder = ThreadPoolExecutor(max_workers=cfg.decode_threads) if cfg.decode_threads > 0 else None
        pending: deque[Any] = deque()

        def submit(topic: str, k: int, msgtype: str, raw: bytes) -> None:
            if decoder is None:
                record(decode_frame(topic, k, msgtype, raw))
                return
            pending.append(decoder.submit(decode_frame, topic, k, msgtype, raw))
            while len(pending) > 4 * cfg.decode_threads or (pending and pending[0].done()):
                record(pending.popleft().result())

        for topic, msgtype, log_t, raw in iter_raw(reader, bag, list(modality_of)):
            modality = modality_of[topic]
            msg_count[topic] += 1
            if modality in FRAME_MODALITIES:
                stamp = log_t
                if cfg.use_header_stamps:
                    try:
                        stamp = dec.raw_header_stamp_ns(raw, version) or log_t
                    except dec.DecodeError as err:
                        problems[topic][str(err)] += 1
                        continue
                if stamp < last_stamp.get(topic, stamp):
                    disorder[topic] += 1
                last_stamp[topic] = stamp  # count each backwards step once
                for k, _s, mt, r in pickers[topic].offer(stamp, msgtype, raw):
                    submit(topic, k, mt, r)
                continue
            if modality == "plan":
                try:
                    stamp, poses = _decode_plan(reader.deserialize(raw, msgtype), log_t, cfg.use_header_stamps,
                                                source.yaw_offset)
                except ValueError as err:
                    problems[topic][str(err)] += 1
                    continue
                plan_t.append(stamp)
                plan_v.append(poses)
                continue
            if modality == "perturbation":
                try:
                    msg = reader.deserialize(raw, msgtype)
                except Exception as err:  # noqa: BLE001
                    problems[topic][f"{type(err).__name__}: {err}"] += 1
                    continue
                tw = msg.twist
                if any(abs(float(v)) > 0 for v in (tw.linear.x, tw.linear.y, tw.angular.z)):
                    st = msg.header.stamp
                    perturbed_t.append((int(st.sec) * 10**9 + int(st.nanosec)) if cfg.use_header_stamps else log_t)
                continue
            try:
                # fixed layouts: read with struct instead of generic deserialisation (thousands per bag)
                hs, vec = (dec.decode_odometry_raw if modality == "odom" else dec.decode_imu_raw)(raw, version)
                stamp = (hs or log_t) if cfg.use_header_stamps else log_t
                if modality == "odom":
                    odom_v.append(vec)
                    odom_t.append(stamp)
                else:
                    imu_v.append(vec)
                    imu_t.append(stamp)
            except dec.DecodeError as err:
                problems[topic][str(err)] += 1
                continue
            except Exception as err:  # noqa: BLE001
                problems[topic][f"{type(err).__name__}: {err}"] += 1
                continue
            if stamp < last_stamp.get(topic, stamp):
                disorder[topic] += 1
            last_stamp[topic] = stamp  # count each backwards step once
        for topic, picker in pickers.items():
            for k, _s, mt, r in picker.flush():
                submit(topic, k, mt, r)
        while pending:
            record(pending.popleft().result())
        if decoder is not None:
            decoder.shutdown()

    for topic, counts in problems.items():
        for reason, n in counts.items():
            warns.append(f"{bag}: topic {topic}: {n} message(s) skipped: {reason}")
    for topic, n in disorder.items():
        if n:
            warns.append(f"{bag}: topic {topic}: {n} message(s) with timestamps out of order (re-sorted)")
    for topic, n in empty_scans.items():
        warns.append(f"{bag}: topic {topic}: {n} empty scan(s) (no valid points); lidar unavailable there")

    if not odom_t:
        raise BagProblem(f"{bag}: topic {source.topics['odom']} (odom): no usable odometry messages")
    ot = np.asarray(odom_t, np.int64)
    order = np.argsort(ot, kind="stable")
    ot, ov = ot[order], np.stack(odom_v)[order]
    keep = np.r_[True, np.diff(ot) > 0]
    ot, ov = ot[keep], ov[keep]
    lab = cfg.labels
    # the sample grid covers only stretches with odometry: a bogus stamp far away or a recording
    # pause must not create (millions of) empty samples
    gaps = np.nonzero(np.diff(ot) > lab.max_odom_gap_s * 1e9)[0]
    if len(gaps):
        warns.append(f"{bag}: topic {source.topics['odom']} (odom): {len(gaps)} gap(s) longer than "
                     f"{lab.max_odom_gap_s} s (longest {np.diff(ot).max() * 1e-9:.1f} s); runs split there")
    pieces = []
    for seg in np.split(ot, gaps + 1):
        k0, k1 = -(-int(seg[0]) // period), int(seg[-1]) // period
        if k1 >= k0:
            pieces.append(np.arange(k0, k1 + 1, dtype=np.int64))
    if not pieces:
        raise BagProblem(f"{bag}: topic {source.topics['odom']} (odom): spans less than one sample period")
    ks = np.concatenate(pieces)
    sample_t = ks * period
    n = len(ks)
    breaks = np.r_[False, np.diff(ks) != 1]
    odo = resample_odometry(ot, ov, sample_t, cfg.odom_tolerance_s, lab.max_odom_gap_s, source.yaw_offset,
                            dec.quaternion_yaw)
    run = segment_runs(odo.xy, odo.yaw, odo.valid, 1.0 / cfg.rate_hz, lab, breaks=breaks)
    wps, wp_valid = local_waypoints(odo.xy, odo.yaw, run, lab)
    hit = np.zeros(n, bool)
    if perturbed_t:
        hit = perturbed_label_windows(np.sort(np.asarray(perturbed_t, np.int64)), sample_t, period,
                                      lab.num_waypoints * lab.waypoint_spacing)
    num_perturbed = int((hit & wp_valid).sum())
    if lab.source == "plan":
        # the driver's intended path replaces the driven one; a sample needs both (the cost label and the
        # run structure still come from the driving). During a DART burst the plan is still the driver's
        # label of the state reached, so those samples stay anchors, with the cost unknown (the IMU then
        # measured the perturbed motion, not the plan's)
        wps, have_plan = _plan_labels(bag, source, cfg, plan_t, plan_v, sample_t, period, warns)
        wp_valid = wp_valid & have_plan
        num_perturbed = 0
    else:
        wp_valid = wp_valid & ~hit
    # calibration problems are collected so that one run names every fix the topic map needs
    refusals = _heading_and_anchor_problems(bag, source, cfg, odo, n, int(wp_valid.sum()))
    if imu_t:
        it = np.asarray(imu_t, np.int64)
        io = np.argsort(it, kind="stable")
        it, iv = it[io], np.stack(imu_v)[io]
        ik = np.r_[True, np.diff(it) > 0]
        mean_acc = iv[ik, :3].mean(axis=0)
        try:
            axis, axis_how = resolve_vertical_axis(mean_acc, source.imu_vertical_axis, lab.gravity_tolerance,
                                                   f"{bag}: topic {source.topics['imu']} (imu)")
        except CalibrationError as err:
            refusals.insert(0, str(err))
            axis, axis_how = "z", "refused"
        if refusals:
            raise BagProblem("\n    ".join(refusals))
        bp = band_power(it[ik], vertical_axis(iv[ik, :3], axis), sample_t, lab)
        dts = np.diff(it[ik])
        imu_info = {"vertical_axis": axis, "axis_from": axis_how,
                    "mean_specific_force": [round(float(v), 4) for v in mean_acc],
                    **(psd_plan(1e9 / float(np.median(dts)), lab).to_dict() if len(dts) else {})}
    else:
        if refusals:
            raise BagProblem("\n    ".join(refusals))
        if source.topics.get("imu"):
            warns.append(f"{bag}: topic {source.topics['imu']} (imu): no IMU data; cost unknown (0)")
        bp = np.full(n, np.nan)
        imu_info = None
    cost_raw = waypoint_band_power(bp, wp_valid, lab)
    if lab.source == "plan":
        cost_raw[hit] = np.nan

    available = np.zeros((n, 4), bool)
    index_of = {int(k): i for i, k in enumerate(ks)}
    stored: list[str] = []
    for modality, channels in (("rgb", 3), ("thermal", 1), ("depth", 1)):
        if source.topics.get(modality) not in modality_of:
            continue
        arr = np.zeros((n, size, size, channels), np.uint8)
        have = np.zeros(n, bool)
        for k, img in frames[modality].items():
            i = index_of.get(k)
            if i is not None:
                arr[i] = img.reshape(size, size, channels)
                have[i] = True
        write_array(tmp / f"{modality}.npy", arr)
        stored.append(modality)
        if modality == "depth":
            write_array(tmp / "depth_available.npy", have)
        else:
            available[:, 0 if modality == "rgb" else 1] = have
    offsets = spool.gather(ks, tmp / "points.npy")
    lidar_have = np.diff(offsets) > 0
    crop_share = crop_counts[1] / crop_counts[0] if crop_counts[0] else None
    if crop_share is not None and crop_share < cfg.min_lidar_crop_share:
        warns.append(f"{bag}: topic {lidar_topic} (lidar): the crop x in {list(cfg.point_range_x)}, y in "
                     f"{list(cfg.point_range_y)} m keeps only {crop_share:.0%} of {crop_counts[0]} points "
                     f"({extrinsic.detail if extrinsic else 'no extrinsic'}); if the LiDAR is not mounted "
                     f"x-forward, record /tf_static or set lidar_extrinsic in the topic map")
    available[:, 2] = lidar_have
    available[:, 3] = odo.speed_valid
    for col, modality in enumerate(("rgb", "thermal", "lidar")):
        topic = source.topics.get(modality)
        seen = msg_count.get(topic, 0) if topic else 0
        frac = float(available[:, col].mean()) if n else 0.0
        if seen and frac < cfg.low_availability_warning:
            # typical causes: a sensor clock in another time base, a low rate, or undecodable messages
            warns.append(f"{bag}: topic {topic} ({modality}): only {frac:.0%} of {n} samples got a message "
                         f"within tolerance ({seen} messages in the bag); check stamps and rate")
    if cfg.depth_model is not None and "depth" not in stored and "rgb" in stored:
        _run_depth_model(Path(cfg.depth_model), tmp, available[:, 0], source.depth_max_m)
        stored.append("depth")
    write_array(tmp / "point_offsets.npy", offsets)
    write_array(tmp / "t_ns.npy", sample_t)
    write_array(tmp / "run_id.npy", run)
    write_array(tmp / "velocity.npy", np.where(odo.speed_valid, odo.speed, 0.0).astype(np.float32))
    write_array(tmp / "available.npy", available)
    write_array(tmp / "waypoints.npy", wps)
    write_array(tmp / "waypoint_valid.npy", wp_valid)
    write_array(tmp / "cost_raw.npy", cost_raw)
    identity = identity_future.result()
    hasher.shutdown()
    return {
        "source_file": identity,
        "settings": _settings_fingerprint(source, cfg),
        "num_frames": n,
        "num_points": int(offsets[-1]),
        "num_runs": int(run.max() + 1) if n and run.max() >= 0 else 0,
        "num_anchors": int(wp_valid.sum()),
        "num_perturbed_anchors_dropped": num_perturbed,
        "imu": imu_info,
        "lidar": dict(extrinsic.to_dict(), crop_share=crop_share) if extrinsic else None,
        "modalities": stored + (["lidar"] if "lidar" in modality_of.values() else []),
        "availability": {m: float(available[:, i].mean()) if n else 0.0
                         for i, m in enumerate(("rgb", "thermal", "lidar", "velocity"))},
        "warnings": warns,
    }


def _decode_plan(msg: Any, log_t: int, use_header_stamps: bool, yaw_offset: float) -> tuple[int, np.ndarray]:
    """Stamp and ``[P, 4]`` poses (stamp ns, x, y, yaw + ``yaw_offset``) of one ``nav_msgs/Path``."""
    def ns(st: Any) -> int:
        return int(st.sec) * 10**9 + int(st.nanosec)

    stamp = (ns(msg.header.stamp) or log_t) if use_header_stamps else log_t
    if len(msg.poses) < 2:
        raise ValueError("plan with fewer than 2 poses")
    rows = np.array([(ns(p.header.stamp), p.pose.position.x, p.pose.position.y,
                      dec.quaternion_yaw(np.array([[p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z,
                                                    p.pose.orientation.w]]))[0] + yaw_offset) for p in msg.poses])
    if np.any(np.diff(rows[:, 0]) <= 0):
        raise ValueError("plan poses must carry increasing stamps (a timed trajectory)")
    return stamp, rows


def _plan_labels(bag: Path, source: SourceConfig, cfg: PreprocessConfig, plan_t: list[int], plan_v: list[np.ndarray],
                 sample_t: np.ndarray, period: int, warns: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """``labels.source=plan``: the waypoints of :func:`~mammoth.data.labels.plan_waypoints` and their validity."""
    topic = source.topics.get("plan")
    if not plan_t:
        raise BagProblem(f"{bag}: topic {topic} (plan): no usable plan messages; labels.source=plan needs them")
    order = np.argsort(np.asarray(plan_t, np.int64), kind="stable")
    width = max(len(v) for v in plan_v)
    plans = np.stack([np.concatenate([v, np.repeat(v[-1:], width - len(v), axis=0)]) for v in plan_v])[order]
    wps, have = plan_waypoints(np.asarray(plan_t, np.int64)[order], plans, sample_t, int(cfg.odom_tolerance_s * 1e9),
                               period, cfg.labels)
    horizon = cfg.labels.num_waypoints * cfg.labels.waypoint_spacing / cfg.rate_hz
    short = float(np.median((plans[:, -1, 0] - plans[:, 0, 0]) * 1e-9))
    if short < horizon - 1e-6:
        warns.append(f"{bag}: topic {topic} (plan): plans span {short:.2f} s (median), shorter than the label "
                     f"horizon of {horizon:.2f} s; those samples anchor nothing")
    return wps, have


def _heading_and_anchor_problems(bag: Path, source: SourceConfig, cfg: PreprocessConfig, odo: Any, n: int,
                                 anchors: int) -> list[str]:
    """Why the bag must be refused: a heading that points away from the direction of travel (naming the
    fixing ``yaw_offset``), or no usable sample at all."""
    lab = cfg.labels
    if cfg.heading_disagree_share is not None:
        chk = heading_disagreement(odo.xy, odo.yaw, odo.valid, 1.0 / cfg.rate_hz, cfg.heading_min_speed, lab.max_speed)
        if chk.moving_steps >= 4 and chk.disagree_share > cfg.heading_disagree_share:
            fix = chk.suggested_yaw_offset(source.yaw_offset)
            return [(
                f"{bag}: topic {source.topics['odom']} (odom): the heading (odometry yaw + yaw_offset "
                f"{source.yaw_offset:.4f}) is more than 45 deg off the direction of travel on "
                f"{chk.disagree_share:.0%} of {chk.moving_steps} moving steps (mean offset "
                f"{math.degrees(chk.offset):+.1f} deg); every such sample would count as reversing or sideways. "
                f"Set yaw_offset: {fix:.6f} in the topic map ({source.path or source.name})")]
    if anchors == 0:
        return [(f"{bag}: no usable samples: 0 of {n} frames anchor a sample (none has "
                 f"{lab.num_waypoints} future waypoints in the same forward run)")]
    return []


def perturbed_label_windows(perturbed_ns: np.ndarray, sample_ns: np.ndarray, period_ns: int,
                            horizon_samples: int) -> np.ndarray:
    """Which samples' label windows contain a perturbed command (DART recordings).

    A sample at ``t`` labels the driving in ``(t - period, t + horizon * period]``; when any perturbed
    command stamp falls there, its waypoints are not the expert's own driving, so it anchors no sample (it
    still serves as context of later samples, which is where recovery from a perturbed state is learned).

    Args:
        perturbed_ns: sorted stamps (ns) of non-zero perturbation messages.
        sample_ns: the sample grid (ns).
        period_ns: sample period (ns).
        horizon_samples: samples covered by the waypoint labels.
    """
    lo = np.searchsorted(perturbed_ns, sample_ns - period_ns, side="right")
    hi = np.searchsorted(perturbed_ns, sample_ns + horizon_samples * period_ns, side="right")
    return hi > lo


def _run_depth_model(model_path: Path, tmp: Path, rgb_ok: np.ndarray, max_m: float) -> None:
    """FlowNav depth prior from a local model file (``[B,3,S,S]`` RGB in 0..1 -> metres ``[B,1,S,S]``):
    a ``torch.export`` program (``.pt2``) or TorchScript (any other suffix)."""
    import torch  # only needed for this optional path

    if not model_path.is_file():
        raise PreprocessError(f"depth_model {model_path}: file not found")
    if model_path.suffix == ".pt2":  # torch.export program
        model = torch.export.load(str(model_path)).module()
    else:  # TorchScript
        model = torch.jit.load(str(model_path), map_location="cpu").eval()
    rgb = np.load(tmp / "rgb.npy", mmap_mode="r")
    out = np.zeros(rgb.shape[:3] + (1,), np.uint8)
    with torch.no_grad():
        for s in range(0, len(rgb), 64):
            x = torch.from_numpy(np.array(rgb[s:s + 64])).permute(0, 3, 1, 2).float() / 255.0
            d = model(x).reshape(len(x), 1, rgb.shape[1], rgb.shape[2]).permute(0, 2, 3, 1).numpy()
            out[s:s + 64] = (np.clip(np.nan_to_num(d) / max_m, 0, 1) * 255 + 0.5).astype(np.uint8)
    write_array(tmp / "depth.npy", out)
    write_array(tmp / "depth_available.npy", rgb_ok.copy())


# ------------------------------------------------------------------------------------------ all bags
def _is_complete(shard_dir: Path, bag: Path, fingerprint: str) -> dict[str, Any] | None:
    """The shard's metadata if it is finished, from this bag unchanged, with these settings, and verifies."""
    meta = read_shard_meta(shard_dir)
    if meta is None or meta.get("settings") != fingerprint:
        return None
    src = meta.get("source_file", {})
    try:
        files = sorted(p for p in bag.rglob("*") if p.is_file()) if bag.is_dir() else [bag]
        size = sum(p.stat().st_size for p in files)
        mtime = max(p.stat().st_mtime_ns for p in files)
    except OSError:
        return None
    if src.get("size") != size or src.get("mtime_ns") != mtime:
        return None
    try:
        return verify_shard_dir(shard_dir)
    except DatasetIntegrityError as err:
        log.warning("redoing shard: %s", err)
        return None


def preprocess_bags(
    bags: Sequence[Path],
    source: SourceConfig | str,
    out_dir: Path,
    *,
    cfg: PreprocessConfig | None = None,
    workers: int = 2,
    progress: bool = True,
    on_result: Callable[[_BagResult], None] | None = None,
) -> Path:
    """Preprocess ``bags`` of one platform into the dataset folder ``out_dir`` and return it.

    Bags run in parallel processes (``workers``). Bad bags are reported (logged and listed under
    ``errors`` in the manifest) while the others still process; :class:`PreprocessError` is raised
    only when no bag at all produced data. Rerunning resumes: finished, verified shards are kept.
    """
    cfg = cfg or PreprocessConfig()
    cfg.validate()
    src = load_source(source)
    out_dir = Path(out_dir)
    shards_dir = out_dir / "shards"
    shards_dir.mkdir(parents=True, exist_ok=True)
    for leftover in shards_dir.glob(".tmp-*"):
        shutil.rmtree(leftover, ignore_errors=True)
    for leftover in out_dir.glob(f".{MANIFEST}.*.tmp"):
        leftover.unlink(missing_ok=True)
    bags = [Path(b) for b in bags]
    if not bags:
        raise PreprocessError("no bags given")
    names = [shard_name(b) for b in bags]
    if len(set(names)) != len(names):
        raise PreprocessError("the same bag is listed twice")
    fingerprint = _settings_fingerprint(src, cfg)

    results: dict[str, _BagResult] = {}
    todo: list[Path] = []
    for bag, name in zip(bags, names):
        meta = _is_complete(shards_dir / name, bag, fingerprint)
        if meta is not None:
            results[str(bag)] = _BagResult(str(bag), "skipped", list(meta.get("warnings", [])), meta=meta)
        else:
            todo.append(bag)

    bar = tqdm(total=len(bags), initial=len(bags) - len(todo), desc=f"preprocess {src.name}", unit="bag",
               disable=not progress)
    for res in results.values():
        log.info("%s: complete and verified, skipped", res.bag)
        if on_result is not None:
            on_result(res)

    def record(res: _BagResult) -> None:
        results[res.bag] = res
        for w in res.warnings:
            log.warning(w)
        if res.error:
            log.error(res.error)
        if on_result is not None:
            on_result(res)
        bar.update(1)

    if workers <= 1 or len(todo) <= 1:
        for bag in todo:
            record(process_bag(bag, src, cfg, shards_dir))
    else:
        with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(process_bag, bag, src, cfg, shards_dir): bag for bag in todo}
            for fut in as_completed(futures):
                try:
                    record(fut.result())
                except Exception as err:  # noqa: BLE001 - a crashed worker is one bag's error
                    bag = futures[fut]
                    record(_BagResult(str(bag), "error", error=f"{bag}: worker died ({type(err).__name__}: {err})"))
    bar.close()
    for leftover in shards_dir.glob(".tmp-*"):
        shutil.rmtree(leftover, ignore_errors=True)

    keep_names = {names[i] for i, b in enumerate(bags) if results[str(b)].meta is not None}
    for d in shards_dir.iterdir():
        if d.is_dir() and d.name not in keep_names:
            shutil.rmtree(d, ignore_errors=True)  # stale shards of bags no longer listed or now failing
    ordered = [results[str(b)] for b in bags]
    good = [r for r in ordered if r.meta is not None]
    errors = [r.error for r in ordered if r.error]
    if not good:
        raise PreprocessError("no bag could be preprocessed:\n  " + "\n  ".join(errors))
    write_manifest(out_dir, src, cfg, [r.meta for r in good if r.meta], errors)  # type: ignore[misc]
    return out_dir


def write_manifest(out_dir: Path, source: SourceConfig, cfg: PreprocessConfig, shard_metas: list[dict[str, Any]],
                   errors: list[str], kind: str = "bags", extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Compute the default split, then label statistics, and write ``manifest.json``.

    The cost percentiles are taken over the default split's training frames only (the loader recomputes
    them for any other split, see :class:`mammoth.data.dataset.MammothDataset`)."""
    from mammoth.data.stats import CLIP_WARNING_SHARE, action_normalisation, cost_valid_share, point_drop

    def load(m: Mapping[str, Any], name: str) -> np.ndarray:
        return np.load(out_dir / "shards" / m["name"] / f"{name}.npy", mmap_mode="r")

    raws = [load(m, "cost_raw") for m in shard_metas]
    anchors = [np.load(out_dir / "shards" / m["name"] / "waypoint_valid.npy") for m in shard_metas]
    # blocks of split_block_s, but small datasets get shorter blocks so the split is not too coarse
    total = sum(len(a) for a in anchors)
    block = max(1, min(round(cfg.split_block_s * cfg.rate_hz), total // max(1, cfg.min_split_blocks)))
    val_blocks = compute_split(anchors, cfg.split_seed, cfg.val_fraction, block)
    train = [a.copy() for a in anchors]
    for s, b in val_blocks:
        train[s][b * block:(b + 1) * block] = False
    raw = np.concatenate([np.asarray(r)[t].reshape(-1) for r, t in zip(raws, train)]) if raws else np.zeros(0)
    stats = cost_statistics(raw, cfg.labels)
    if stats is not None:
        stats["split"] = {"seed": cfg.split_seed, "val_fraction": cfg.val_fraction, "part": "train"}
    action = action_normalisation([load(m, "waypoints") for m in shard_metas], anchors, cfg.rate_hz,
                                  cfg.labels.waypoint_spacing, source.max_speed_mps)
    cost_share = cost_valid_share(raws, anchors) if stats is not None else 0.0
    points = point_drop([load(m, "point_offsets") for m in shard_metas], 1 << 62)
    if action["clip_fraction"] > 0:
        # a few overshooting steps (bumps, downhill) are expected; more than CLIP_WARNING_SHARE is a wrong max speed
        level = logging.WARNING if action["clip_fraction"] > CLIP_WARNING_SHARE else logging.INFO
        log.log(level, "%s: %.3f%% of waypoint steps exceed max speed %.2f m/s x %.2f s = %.2f m and will be "
                "clipped (fastest label step %.2f m/s); raise max_speed_mps in the source config if that is many",
                out_dir, 100 * action["clip_fraction"], action["max_speed_mps"], action["sample_period_s"],
                action["step_m"], action["label_speed_max_mps"])
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "kind": kind,
        "created_unix": time.time(),
        "source": {k: v for k, v in source.to_dict().items()},
        "preprocess": json.loads(json.dumps(asdict(cfg), default=str)),
        "image_size": cfg.image_size,
        "rate_hz": cfg.rate_hz,
        "num_waypoints": cfg.labels.num_waypoints,
        "waypoint_spacing": cfg.labels.waypoint_spacing,
        "source_files": [dict(m["source_file"], shard=m["name"]) for m in shard_metas],
        "shards": shard_metas,
        "num_frames": int(sum(m["num_frames"] for m in shard_metas)),
        "label_stats": {"cost": stats, "action": action},
        "cost_available": stats is not None,
        "cost_valid_share": cost_share,
        "lidar_points_per_scan": {"max": points["max"], "mean": points["mean"]},
        "cost_unknown_value": 0.0,
        "split": {"seed": cfg.split_seed, "val_fraction": cfg.val_fraction, "block_frames": block,
                  "val_blocks": val_blocks},
        "errors": errors,
        "warnings": [w for m in shard_metas for w in m.get("warnings", [])],
    }
    manifest.update(extra or {})
    atomic_write_json(out_dir / MANIFEST, manifest)
    # every shard file was hashed when written (or verified when resumed) moments ago: record that,
    # so the first open for training does not re-hash tens of GB
    write_verified_stamp(out_dir, manifest)
    return manifest
