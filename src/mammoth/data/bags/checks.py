"""Checks of a robot's own calibration against what its bag shows: no silent configuration mistakes.

* :func:`gravity_axis` / :func:`resolve_vertical_axis`: which IMU axis points up, from the mean
  specific force (an accelerometer at rest or driving reads +|g| on the axis that points up).
* :func:`heading_disagreement`: whether the odometry yaw points along the direction of travel, and the
  ``yaw_offset`` that would make it do so.
* :func:`tf_static_transforms` / :func:`lookup_transform`: the sensor-to-base transform from a bag's
  ``/tf_static``; :func:`extrinsic_matrix` builds one from a topic map's ``lidar_extrinsic``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: standard gravity (m/s^2)
GRAVITY = 9.80665
TF_MESSAGE_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")


class CalibrationError(ValueError):
    """The topic map contradicts the data (message says what the data shows and what to set)."""


# ---------------------------------------------------------------------------------------------- IMU
def gravity_axis(mean_acc: Sequence[float], tolerance: float = 0.2) -> str | None:
    """The signed axis (``x``, ``-y``...) whose mean specific force reads gravity, or None.

    Gravity's axis is the one whose mean lies within ``tolerance`` (relative) of |g| and dominates
    the other two (their combined magnitude is under half of it). A gravity-compensated or strongly
    tilted IMU has no such axis.
    """
    m = np.asarray(mean_acc, dtype=np.float64)
    i = int(np.argmax(np.abs(m)))
    g = abs(float(m[i]))
    rest = float(np.linalg.norm(np.delete(m, i)))
    if abs(g - GRAVITY) <= tolerance * GRAVITY and rest < 0.5 * g:
        return ("-" if m[i] < 0 else "") + "xyz"[i]
    return None


def format_means(mean_acc: Sequence[float]) -> str:
    """``x=+0.08, y=+9.79, z=+0.08 m/s^2`` for messages."""
    return ", ".join(f"{a}={float(v):+.2f}" for a, v in zip("xyz", mean_acc)) + " m/s^2"


def resolve_vertical_axis(mean_acc: Sequence[float], configured: str | None, tolerance: float,
                          where: str) -> tuple[str, str]:
    """The up axis to use and how it was chosen (``"topic map"``, ``"detected from gravity"``...).

    Raises :class:`CalibrationError` when the configured axis contradicts gravity, or when no axis is
    configured and none reads gravity. A configured axis with no gravity axis in the data (a
    gravity-compensated IMU) is trusted and said so.
    """
    detected = gravity_axis(mean_acc, tolerance)
    means = format_means(mean_acc)
    if configured is None:
        if detected is None:
            raise CalibrationError(
                f"{where}: no IMU axis reads gravity (mean specific force {means}), so the up axis cannot be "
                f"detected: set imu_vertical_axis (x, y, z, -x, -y, -z) in the topic map")
        return detected, f"detected from gravity ({means})"
    if detected is None:
        return configured, f"topic map; no axis reads gravity ({means}), gravity-compensated IMU?"
    if detected != configured:
        raise CalibrationError(
            f"{where}: imu_vertical_axis is {configured!r} in the topic map, but gravity reads on {detected} "
            f"(mean specific force {means}); the cost would come from a horizontal axis. "
            f"Set imu_vertical_axis: {detected!r} (or remove the key to detect it)")
    return configured, f"topic map, agrees with gravity ({means})"


# ---------------------------------------------------------------------------------------------- heading
@dataclass(frozen=True)
class HeadingCheck:
    """How the odometry yaw relates to the direction the robot actually moves."""

    moving_steps: int        # sample steps faster than the minimum speed
    disagree_share: float    # share of them whose motion is more than 45 deg off the heading
    offset: float            # circular mean of (motion direction - heading), radians

    def suggested_yaw_offset(self, current: float) -> float:
        """``yaw_offset`` that would align heading and motion (snapped to a multiple of pi/2 when close)."""
        value = math.atan2(math.sin(current + self.offset), math.cos(current + self.offset))
        quarter = round(value / (math.pi / 2)) * (math.pi / 2)
        value = quarter if abs(value - quarter) < 0.1 else value
        return float(math.pi if value <= -math.pi + 1e-9 else value)  # +pi, not -pi, for a reversed heading


def heading_disagreement(xy: np.ndarray, yaw: np.ndarray, valid: np.ndarray, dt: float, min_speed: float,
                         max_speed: float) -> HeadingCheck:
    """Compare the heading with the direction of each step between consecutive valid samples.

    Steps slower than ``min_speed`` (turning in place, standing) or faster than ``max_speed``
    (odometry jumps) say nothing about the heading and are left out.
    """
    if len(xy) < 2:
        return HeadingCheck(0, 0.0, 0.0)
    step = np.diff(xy, axis=0)
    speed = np.linalg.norm(step, axis=1) / dt
    moving = valid[:-1] & valid[1:] & (speed > min_speed) & (speed < max_speed)
    if not moving.any():
        return HeadingCheck(0, 0.0, 0.0)
    motion = np.arctan2(step[moving, 1], step[moving, 0])
    diff = np.angle(np.exp(1j * (motion - yaw[:-1][moving])))
    offset = float(np.angle(np.exp(1j * diff).mean()))
    return HeadingCheck(int(moving.sum()), float((np.abs(diff) > math.pi / 4).mean()), offset)


# ---------------------------------------------------------------------------------------------- transforms
def quaternion_matrix(q_xyzw: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion in x, y, z, w order (normalised first)."""
    x, y, z, w = (float(v) for v in q_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-12:
        raise ValueError("quaternion has zero norm")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix of fixed-axis roll, pitch, yaw (ROS convention: R = Rz(yaw) Ry(pitch) Rx(roll))."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def rigid(rotation: np.ndarray, translation: Sequence[float]) -> np.ndarray:
    """4x4 homogeneous transform."""
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = np.asarray(translation, dtype=np.float64)
    return out


def matrix_rpy(m: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw of a rotation matrix (inverse of :func:`rpy_matrix`)."""
    pitch = math.asin(max(-1.0, min(1.0, -float(m[2, 0]))))
    return math.atan2(float(m[2, 1]), float(m[2, 2])), pitch, math.atan2(float(m[1, 0]), float(m[0, 0]))


def extrinsic_matrix(spec: Mapping[str, Any]) -> np.ndarray:
    """4x4 sensor-to-base transform from a topic map's ``lidar_extrinsic`` (validated by sources.py)."""
    if "rotation_xyzw" in spec:
        rot = quaternion_matrix(spec["rotation_xyzw"])
    else:
        rot = rpy_matrix(*[float(v) for v in spec.get("rotation_rpy", (0.0, 0.0, 0.0))])
    return rigid(rot, spec.get("translation", (0.0, 0.0, 0.0)))


def _frame(name: str) -> str:
    return str(name).lstrip("/")


def tf_static_transforms(messages: Iterable[Any]) -> dict[tuple[str, str], np.ndarray]:
    """``{(parent, child): 4x4 child-to-parent}`` from deserialised ``tf2_msgs/TFMessage`` messages."""
    edges: dict[tuple[str, str], np.ndarray] = {}
    for msg in messages:
        for tr in msg.transforms:
            t, q = tr.transform.translation, tr.transform.rotation
            edges[(_frame(tr.header.frame_id), _frame(tr.child_frame_id))] = rigid(
                quaternion_matrix((q.x, q.y, q.z, q.w)), (t.x, t.y, t.z))
    return edges


def lookup_transform(edges: Mapping[tuple[str, str], np.ndarray], target: str, source: str) -> np.ndarray | None:
    """4x4 mapping points in frame ``source`` into frame ``target`` through the tf tree, or None."""
    target, source = _frame(target), _frame(source)
    if target == source:
        return np.eye(4)
    graph: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (parent, child), m in edges.items():
        graph.setdefault(child, []).append((parent, m))              # child point -> parent frame
        graph.setdefault(parent, []).append((child, np.linalg.inv(m)))
    seen = {source: np.eye(4)}
    todo = deque([source])
    while todo:
        frame = todo.popleft()
        for nxt, m in graph.get(frame, ()):
            if nxt not in seen:
                seen[nxt] = m @ seen[frame]
                if nxt == target:
                    return seen[nxt]
                todo.append(nxt)
    return None


def describe_transform(m: np.ndarray) -> str:
    """``translation (x, y, z) m, rpy (r, p, y) deg`` for messages."""
    r, p, y = (math.degrees(v) for v in matrix_rpy(m[:3, :3]))
    t = m[:3, 3]
    return f"translation ({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}) m, rpy ({r:.1f}, {p:.1f}, {y:.1f}) deg"


# ---------------------------------------------------------------------------------------------- from a bag
def first_message(reader: Any, topic: str) -> tuple[str, bytes] | None:
    """``(msgtype, raw)`` of the first message on ``topic``, or None."""
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        return None
    for conn, _t, raw in reader.messages(connections=conns):
        return conn.msgtype, raw
    return None


def _frame_id(reader: Any, topic: str) -> str | None:
    """``header.frame_id`` of the first message on ``topic`` (the sensor's frame)."""
    from mammoth.data.bags.decoders import raw_frame_id

    first = first_message(reader, topic)
    if first is None:
        return None
    try:
        return raw_frame_id(first[1], 2 if reader.is2 else 1) or None
    except Exception:  # noqa: BLE001 - a malformed message just leaves the frame unknown
        return None


def base_frame(reader: Any, odom_topic: str | None) -> str:
    """The robot's base frame: the odometry's ``child_frame_id`` (REP 105), else ``base_link``."""
    if odom_topic:
        first = first_message(reader, odom_topic)
        if first is not None:
            try:
                child = _frame(reader.deserialize(first[1], first[0]).child_frame_id)
                if child:
                    return child
            except Exception:  # noqa: BLE001, S110 - fall back to the REP 105 default
                pass
    return "base_link"


def bag_tf_static(reader: Any) -> dict[tuple[str, str], np.ndarray]:
    """Every transform on the bag's ``*tf_static`` topics."""
    conns = [c for c in reader.connections if c.msgtype in TF_MESSAGE_TYPES and c.topic.endswith("tf_static")]
    if not conns:
        return {}
    return tf_static_transforms(reader.deserialize(raw, conn.msgtype) for conn, _t, raw in
                                reader.messages(connections=conns))


@dataclass
class Extrinsic:
    """The LiDAR-to-base transform in use and where it came from."""

    matrix: np.ndarray | None      # None = identity (points used as recorded)
    source: str                    # "tf_static", "topic map" or "none"
    detail: str
    warnings: list[str]

    def to_dict(self) -> dict[str, Any]:
        """For the shard metadata."""
        m = np.eye(4) if self.matrix is None else self.matrix
        return {"source": self.source, "detail": self.detail, "matrix": np.round(m, 6).tolist()}


def lidar_extrinsic(reader: Any, lidar_topic: str, odom_topic: str | None,
                    configured: Mapping[str, Any] | None, where: str) -> Extrinsic:
    """LiDAR-to-base transform: from ``/tf_static`` when it links the two frames, else the topic map's
    ``lidar_extrinsic``, else identity. A topic-map value that /tf_static contradicts is reported."""
    warns: list[str] = []
    edges = bag_tf_static(reader)
    mapped = extrinsic_matrix(configured) if configured else None
    if edges:
        sensor = _frame_id(reader, lidar_topic)
        base = base_frame(reader, odom_topic)
        found = lookup_transform(edges, base, sensor) if sensor else None
        if found is not None:
            detail = f"/tf_static {base} <- {sensor}: {describe_transform(found)}"
            if mapped is not None and (np.abs(mapped[:3, 3] - found[:3, 3]).max() > 0.02
                                       or np.abs(mapped[:3, :3] - found[:3, :3]).max() > 0.02):
                warns.append(f"{where}: topic {lidar_topic} (lidar): the topic map's lidar_extrinsic "
                             f"({describe_transform(mapped)}) differs from the bag's {detail}; using /tf_static")
            return Extrinsic(None if np.allclose(found, np.eye(4), atol=1e-9) else found, "tf_static", detail, warns)
        missing = f"/tf_static has no path from {sensor or '(unknown frame)'} to {base}"
        if mapped is None:
            warns.append(f"{where}: topic {lidar_topic} (lidar): {missing}; points are used in the sensor frame "
                         f"(set lidar_extrinsic in the topic map if the LiDAR is not mounted x-forward)")
            return Extrinsic(None, "none", missing, warns)
        return Extrinsic(mapped, "topic map", f"{missing}; topic map: {describe_transform(mapped)}", warns)
    if mapped is not None:
        return Extrinsic(mapped, "topic map", f"topic map: {describe_transform(mapped)}", warns)
    return Extrinsic(None, "none", "no /tf_static and no lidar_extrinsic: sensor frame = base frame", warns)
