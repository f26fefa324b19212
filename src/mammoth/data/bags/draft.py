"""Draft a topic map (``conf/data/source/*.yaml``) for an unknown robot from its bags.

Each modality's topic is picked by message type (and, between several candidates of the same type, by
name and rate), the IMU's up axis from gravity, the LiDAR extrinsic from ``/tf_static``, the
``yaw_offset`` from how the odometry heading relates to the direction of travel. Every guess carries a
comment saying what it was based on, so the user can check it before preprocessing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mammoth.data.bags import checks
from mammoth.data.bags import decoders as dec
from mammoth.data.bags.reader import find_bags, iter_raw, open_bag, ros_version, summarise_bag

_IMAGE = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_LIDAR = ("sensor_msgs/msg/PointCloud2", "livox_ros_driver/msg/CustomMsg", "livox_ros_driver2/msg/CustomMsg")
_THERMAL_WORDS = ("thermal", "lwir", "flir", "boson", "infrared", "/ir/", "_ir", "seek")
_DEPTH_WORDS = ("depth",)
#: IMU messages averaged for the gravity axis (enough for a stable mean, cheap to read)
_GRAVITY_SAMPLES = 4000


class DraftError(ValueError):
    """The bags cannot give a topic map (no odometry...)."""


@dataclass
class Draft:
    """A drafted topic map: the values and a comment per guess."""

    name: str
    topics: dict[str, str | None] = field(default_factory=dict)
    comments: dict[str, str] = field(default_factory=dict)
    yaw_offset: float = 0.0
    imu_vertical_axis: str | None = None
    lidar_extrinsic: dict[str, list[float]] | None = None
    bags: list[str] = field(default_factory=list)

    def to_source_dict(self) -> dict[str, Any]:
        """The mapping :func:`mammoth.data.sources.parse_source` accepts."""
        return {"name": self.name, "topics": dict(self.topics), "yaw_offset": self.yaw_offset,
                "imu_vertical_axis": self.imu_vertical_axis, "lidar_extrinsic": self.lidar_extrinsic}

    def to_yaml(self) -> str:
        """The topic map as YAML, each guess commented."""
        def line(text: str, comment: str | None, width: int = 44) -> str:
            return f"{text:<{width}} # {comment}" if comment else text

        def value(v: Any) -> str:
            return "null" if v is None else str(v)

        out = [f"# Drafted by `mammoth-data init-source` from {len(self.bags)} bag(s): "
               + ", ".join(Path(b).name for b in self.bags[:4]) + (" ..." if len(self.bags) > 4 else ""),
               "# Every value below is a guess from the bags; check the comments, then run",
               "#   mammoth-data preprocess <bags> --source <this file> --out <dataset>",
               f"name: {self.name}", "topics:"]
        for key in ("rgb", "thermal", "lidar", "imu", "odom", "depth"):
            out.append(line(f"  {key}: {value(self.topics.get(key))}", self.comments.get(key)))
        out.append(line(f"yaw_offset: {float(self.yaw_offset)!r}", self.comments.get("yaw_offset")))
        out.append(line(f"imu_vertical_axis: {value(self.imu_vertical_axis)}", self.comments.get("imu_vertical_axis")))
        if self.lidar_extrinsic is None:
            out.append(line("lidar_extrinsic: null", self.comments.get("lidar_extrinsic")))
        else:
            out.append(line("lidar_extrinsic:", self.comments.get("lidar_extrinsic")))
            for key, vals in self.lidar_extrinsic.items():
                out.append(f"  {key}: [{', '.join(repr(round(float(v), 12) + 0.0) for v in vals)}]")  # no -0.0
        out += [line("thermal:", "defaults: mono16 LWIR counts / counts_per_kelvin = K (FLIR Boson TLinear),"),
                line("  min_kelvin: 253.15", "then min..max kelvin -> 0..255 (-20..+50 C); check your camera"),
                "  max_kelvin: 323.15",
                "  counts_per_kelvin: 100.0",
                line("depth_max_m: 20.0", "default: depth beyond this saturates")]
        return "\n".join(out) + "\n"


def _image_format(reader: Any, topic: str) -> str:
    """Encoding of an Image topic, format string of a CompressedImage topic ('' when unreadable)."""
    first = checks.first_message(reader, topic)
    if first is None:
        return ""
    try:
        msg = reader.deserialize(first[1], first[0])
    except Exception:  # noqa: BLE001 - an unreadable message leaves the format unknown
        return ""
    return str(getattr(msg, "encoding", getattr(msg, "format", "")))


def _image_role(topic: str, fmt: str) -> str:
    """'depth', 'thermal' or 'rgb' for an image topic, from its name and encoding."""
    name, f = topic.lower(), fmt.lower()
    if any(w in name for w in _DEPTH_WORDS) or "compresseddepth" in f or f.split(";")[0].strip() in ("32fc1", "16uc1"):
        return "depth"
    if any(w in name for w in _THERMAL_WORDS) or f.split(";")[0].strip() == "mono16":
        return "thermal"
    return "rgb"


def _rgb_score(topic: str, fmt: str, count: int) -> tuple[int, int, int]:
    """Prefer colour encodings, then names of the main colour camera, then more messages."""
    f, name = fmt.lower(), topic.lower()
    colour = int(any(c in f for c in ("rgb", "bgr", "bayer", "yuv", "uyvy", "yuyv", "jpeg", "jpg", "8uc3")))
    named = int(any(w in name for w in ("color", "colour", "rgb", "left", "front")))
    return colour, named, count


def _gravity_mean(bags: Sequence[Path], topic: str) -> np.ndarray | None:
    vals: list[np.ndarray] = []
    for bag in bags:
        with open_bag(bag) as reader:
            for _t, _mt, _log, raw in iter_raw(reader, bag, [topic]):
                try:
                    vals.append(dec.decode_imu_raw(raw, ros_version(bag))[1][:3])
                except dec.DecodeError:
                    continue
                if len(vals) >= _GRAVITY_SAMPLES:
                    break
        if len(vals) >= _GRAVITY_SAMPLES:
            break
    return np.mean(vals, axis=0) if vals else None


def _heading(bag: Path, topic: str, min_speed: float = 0.3) -> checks.HeadingCheck | None:
    """Heading vs direction of travel from odometry picked at ~4 Hz (as the dataset samples it)."""
    stamps, poses = [], []
    with open_bag(bag) as reader:
        for _t, _mt, log_t, raw in iter_raw(reader, bag, [topic]):
            try:
                hs, vec = dec.decode_odometry_raw(raw, ros_version(bag))
            except dec.DecodeError:
                continue
            stamps.append(hs or log_t)
            poses.append(vec)
    if len(stamps) < 3:
        return None
    t = np.asarray(stamps, np.int64)
    order = np.argsort(t, kind="stable")
    t, pose = t[order], np.stack(poses)[order]
    grid = np.arange(t[0], t[-1], 250_000_000)
    idx = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)
    xy, yaw = pose[idx, :2], dec.quaternion_yaw(pose[idx, 3:7])
    return checks.heading_disagreement(xy, yaw, np.ones(len(idx), bool), 0.25, min_speed, 15.0)


def draft_source(paths: Sequence[Path | str], name: str | None = None) -> Draft:
    """Draft a topic map from the bags (files or folders) in ``paths``."""
    bags = find_bags(paths)
    if not bags:
        raise FileNotFoundError(f"no bags found in {[str(p) for p in paths]}")
    summaries = [summarise_bag(b) for b in bags]
    draft = Draft(name=name or _safe_name(bags[0]), bags=[str(b) for b in bags])
    topics: dict[str, tuple[str, int, float]] = {}  # topic -> (type, total count, rate)
    for s in summaries:
        for t in s.topics.values():
            old = topics.get(t.topic)
            topics[t.topic] = (t.msgtype, (old[1] if old else 0) + t.count, max(old[2] if old else 0.0, t.rate_hz))

    def pick(key: str, types: Sequence[str], by_rate: bool = False) -> str | None:
        cands = sorted((tp for tp, (mt, n, _r) in topics.items() if mt in types and n > 0),
                       key=lambda tp: (topics[tp][2] if by_rate else topics[tp][1], tp), reverse=True)
        if not cands:
            draft.comments[key] = f"no {' / '.join(x.split('/')[-1] for x in types)} topic in the bags"
            return None
        best = cands[0]
        mt, n, rate = topics[best]
        others = f"; also: {', '.join(cands[1:4])}" if len(cands) > 1 else ""
        draft.comments[key] = f"{mt.split('/')[-1]}, {n} msgs, {rate:.1f} Hz{others}"
        return best

    draft.topics["odom"] = pick("odom", ("nav_msgs/msg/Odometry",))
    draft.topics["imu"] = pick("imu", ("sensor_msgs/msg/Imu",), by_rate=True)
    draft.topics["lidar"] = pick("lidar", _LIDAR)
    # images: role from name and encoding, then the best candidate per role
    roles: dict[str, list[tuple[tuple[int, int, int], str, str]]] = {"rgb": [], "thermal": [], "depth": []}
    with open_bag(bags[0]) as reader:
        for tp, (mt, n, _r) in sorted(topics.items()):
            if mt in _IMAGE and n > 0:
                fmt = _image_format(reader, tp)
                roles[_image_role(tp, fmt)].append((_rgb_score(tp, fmt, n), tp, fmt))
    for role, cands in roles.items():
        if not cands:
            draft.topics[role] = None
            draft.comments[role] = f"no image topic looks like {role}"
            continue
        cands.sort(reverse=True)
        _score, tp, fmt = cands[0]
        mt, n, rate = topics[tp]
        others = f"; also: {', '.join(c[1] for c in cands[1:4])}" if len(cands) > 1 else ""
        draft.topics[role] = tp
        draft.comments[role] = f"{mt.split('/')[-1]} {fmt or '(format unknown)'}, {n} msgs, {rate:.1f} Hz{others}"
    if draft.topics["odom"] is None:
        raise DraftError(f"{bags[0]}: no nav_msgs/Odometry topic in the bags; waypoint labels need odometry")

    if draft.topics["imu"]:
        mean = _gravity_mean(bags, draft.topics["imu"])
        axis = checks.gravity_axis(mean) if mean is not None else None
        draft.imu_vertical_axis = axis
        draft.comments["imu_vertical_axis"] = (
            f"gravity reads on {axis} (mean specific force {checks.format_means(mean)})" if axis else
            "no axis reads gravity: set it by hand (null = detect per bag, which will fail)" if mean is not None
            else "IMU unreadable: set it by hand")
    else:
        draft.comments["imu_vertical_axis"] = "no IMU: no cost labels"

    chk = _heading(bags[0], draft.topics["odom"])
    if chk is None or chk.moving_steps < 4:
        draft.comments["yaw_offset"] = "robot hardly moves in the first bag: heading not checked"
    elif chk.disagree_share > 0.5:
        draft.yaw_offset = chk.suggested_yaw_offset(0.0)
        draft.comments["yaw_offset"] = (f"odometry yaw is {math.degrees(chk.offset):+.0f} deg off the direction of "
                                        f"travel on {chk.disagree_share:.0%} of {chk.moving_steps} moving steps")
    else:
        draft.comments["yaw_offset"] = (f"heading agrees with the direction of travel on "
                                        f"{1 - chk.disagree_share:.0%} of {chk.moving_steps} moving steps")

    if draft.topics["lidar"]:
        with open_bag(bags[0]) as reader:
            ext = checks.lidar_extrinsic(reader, draft.topics["lidar"], draft.topics["odom"], None, str(bags[0]))
        if ext.source == "tf_static":
            m = np.eye(4) if ext.matrix is None else ext.matrix
            draft.lidar_extrinsic = {"translation": [float(v) for v in m[:3, 3]],
                                     "rotation_rpy": [float(v) for v in checks.matrix_rpy(m[:3, :3])]}
            draft.comments["lidar_extrinsic"] = f"{ext.detail} (preprocess reads /tf_static itself)"
        else:
            draft.comments["lidar_extrinsic"] = f"{ext.detail}; set it if the LiDAR is not mounted x-forward"
    return draft


def _safe_name(bag: Path) -> str:
    stem = bag.stem if bag.is_file() else bag.name
    cleaned = "".join(c if c.isalnum() or c in "_-" else "_" for c in stem).strip("_")
    return cleaned or "robot"
