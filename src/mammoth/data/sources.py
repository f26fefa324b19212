"""Per-platform topic maps (``conf/data/source/*.yaml``): which topic feeds which modality and sensor quirks."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from mammoth.resources import config_dir

#: modalities a topic map may name; ``imu`` feeds the cost label, ``odom`` waypoints and velocity;
#: ``perturbation`` (geometry_msgs/TwistStamped, optional) is the noise a data-collection run added to the
#: driver's command (DART): samples whose label window overlaps a non-zero perturbation anchor no sample;
#: ``plan`` (nav_msgs/Path with stamped poses, optional) is the driver's intended path, the waypoint label
#: when the preprocessing's ``labels.source`` is ``plan``
TOPIC_KEYS: tuple[str, ...] = ("rgb", "thermal", "lidar", "imu", "odom", "depth", "perturbation", "plan")
_VERTICAL_AXES = ("x", "y", "z", "-x", "-y", "-z")

#: where the bundled topic maps live (repository ``conf/data/source``)
SOURCE_DIR = config_dir() / "data" / "source"


class SourceConfigError(ValueError):
    """A topic map is malformed; the message names the file and the key."""


@dataclass(frozen=True)
class ThermalNormalisation:
    """How 16-bit LWIR counts become 0..255.

    Radiometric LWIR cameras (e.g. FLIR Boson/Tau in TLinear mode) report temperature in units of
    ``1 / counts_per_kelvin`` K. A pixel maps to ``255 * clip((counts / counts_per_kelvin - min_kelvin)
    / (max_kelvin - min_kelvin), 0, 1)``: a fixed window, so that the same temperature gives the same
    grey level across frames and runs (per-frame min/max stretching would make night and day frames
    incomparable). 8-bit thermal images are passed through unchanged.
    """

    min_kelvin: float = 253.15
    max_kelvin: float = 323.15
    counts_per_kelvin: float = 100.0


@dataclass(frozen=True)
class SourceConfig:
    """A platform's topic map and sensor settings."""

    name: str
    topics: dict[str, str | None]
    yaw_offset: float = 0.0
    #: the IMU axis that points up (x, y, z, -x, -y, -z); None = detected from gravity in each bag. A
    #: configured axis that gravity contradicts is refused (see mammoth.data.bags.checks)
    imu_vertical_axis: str | None = None
    thermal: ThermalNormalisation = field(default_factory=ThermalNormalisation)
    depth_max_m: float = 20.0
    #: the platform's top speed (m/s): waypoint steps are divided by it x the waypoint period (NoMaD's
    #: per-platform normalisation); None = measured from the recorded labels
    max_speed_mps: float | None = None
    #: LiDAR-to-base transform ``{translation: [x,y,z], rotation_rpy: [r,p,y]}`` (metres, radians) or
    #: ``rotation_xyzw``; used when a bag has no /tf_static for the LiDAR frame. None = identity
    lidar_extrinsic: dict[str, list[float]] | None = None
    path: str | None = None

    def topic(self, modality: str) -> str | None:
        """Topic for a modality, or None when the platform lacks it."""
        return self.topics.get(modality)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (stored in the dataset manifest)."""
        return asdict(self)


def _fail(where: str, key: str, problem: str) -> SourceConfigError:
    return SourceConfigError(f"{where}: key '{key}': {problem}")


def parse_source(data: Mapping[str, Any], where: str = "<source config>") -> SourceConfig:
    """Validate a topic-map mapping; errors name ``where`` (the file) and the key."""
    if not isinstance(data, Mapping):
        raise SourceConfigError(f"{where}: expected a mapping at the top level, got {type(data).__name__}")
    known = {"name", "topics", "yaw_offset", "imu_vertical_axis", "thermal", "depth_max_m", "max_speed_mps",
             "lidar_extrinsic"}
    for key in data:
        if key not in known:
            raise _fail(where, str(key), f"unknown key (expected one of {sorted(known)})")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise _fail(where, "name", "must be a non-empty string")
    topics_raw = data.get("topics")
    if not isinstance(topics_raw, Mapping):
        raise _fail(where, "topics", "must be a mapping modality -> topic (or null)")
    topics: dict[str, str | None] = {}
    for key in TOPIC_KEYS:
        value = topics_raw.get(key)
        if value is not None and (not isinstance(value, str) or not value.startswith("/")):
            raise _fail(where, f"topics.{key}", f"must be an absolute topic name or null, got {value!r}")
        topics[key] = value
    for key in topics_raw:
        if key not in TOPIC_KEYS:
            raise _fail(where, f"topics.{key}", f"unknown modality (expected one of {list(TOPIC_KEYS)})")
    if topics["odom"] is None:
        raise _fail(where, "topics.odom", "odometry is required (waypoint labels and velocity come from it)")
    yaw_offset = data.get("yaw_offset", 0.0)
    if not isinstance(yaw_offset, (int, float)) or not math.isfinite(yaw_offset):
        raise _fail(where, "yaw_offset", f"must be a finite number (radians), got {yaw_offset!r}")
    axis = data.get("imu_vertical_axis")
    if axis is not None and axis not in _VERTICAL_AXES:
        raise _fail(where, "imu_vertical_axis", f"must be one of {list(_VERTICAL_AXES)} or null (detect "
                                                f"from gravity), got {axis!r}")
    extrinsic = _parse_extrinsic(data.get("lidar_extrinsic"), where)
    thermal_raw = data.get("thermal") or {}
    if not isinstance(thermal_raw, Mapping):
        raise _fail(where, "thermal", "must be a mapping with min_kelvin/max_kelvin")
    for key in thermal_raw:
        if key not in ("min_kelvin", "max_kelvin", "counts_per_kelvin"):
            raise _fail(where, f"thermal.{key}", "unknown key (min_kelvin, max_kelvin, counts_per_kelvin)")
    try:
        thermal = ThermalNormalisation(**{k: float(v) for k, v in thermal_raw.items()})
    except (TypeError, ValueError) as err:
        raise _fail(where, "thermal", f"values must be numbers ({err})") from None
    if not thermal.max_kelvin > thermal.min_kelvin:
        raise _fail(where, "thermal.max_kelvin", "must be larger than thermal.min_kelvin")
    if thermal.counts_per_kelvin <= 0:
        raise _fail(where, "thermal.counts_per_kelvin", "must be positive")
    depth_max = data.get("depth_max_m", 20.0)
    if not isinstance(depth_max, (int, float)) or depth_max <= 0:
        raise _fail(where, "depth_max_m", f"must be a positive number, got {depth_max!r}")
    max_speed = data.get("max_speed_mps")
    if max_speed is not None and (isinstance(max_speed, bool) or not isinstance(max_speed, (int, float))
                                  or not math.isfinite(max_speed) or max_speed <= 0):
        raise _fail(where, "max_speed_mps", f"must be a positive number (m/s) or null, got {max_speed!r}")
    return SourceConfig(name=name, topics=topics, yaw_offset=float(yaw_offset), imu_vertical_axis=axis,
                        thermal=thermal, depth_max_m=float(depth_max), lidar_extrinsic=extrinsic,
                        max_speed_mps=None if max_speed is None else float(max_speed), path=where)


def _parse_extrinsic(raw: Any, where: str) -> dict[str, list[float]] | None:
    """Validate ``lidar_extrinsic``: translation (3 numbers) and rotation_rpy (3) or rotation_xyzw (4)."""
    if raw is None:
        return None
    if not isinstance(raw, Mapping):
        raise _fail(where, "lidar_extrinsic", "must be a mapping {translation: [x,y,z], rotation_rpy: [r,p,y]} or null")
    sizes = {"translation": 3, "rotation_rpy": 3, "rotation_xyzw": 4}
    out: dict[str, list[float]] = {}
    for key, value in raw.items():
        if key not in sizes:
            raise _fail(where, f"lidar_extrinsic.{key}", f"unknown key (expected {sorted(sizes)})")
        if (not isinstance(value, (list, tuple)) or len(value) != sizes[key]
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
            raise _fail(where, f"lidar_extrinsic.{key}", f"must be {sizes[key]} finite numbers, got {value!r}")
        out[key] = [float(v) for v in value]
    if "rotation_rpy" in out and "rotation_xyzw" in out:
        raise _fail(where, "lidar_extrinsic", "give rotation_rpy or rotation_xyzw, not both")
    if "rotation_xyzw" in out and math.sqrt(sum(v * v for v in out["rotation_xyzw"])) < 1e-9:
        raise _fail(where, "lidar_extrinsic.rotation_xyzw", "quaternion has zero norm")
    return out


def load_source(name_or_path: str | Path | SourceConfig) -> SourceConfig:
    """Load a topic map by bundled name (``tartandrive2``, ``thermal_robot``, ``sim``) or YAML path."""
    if isinstance(name_or_path, SourceConfig):
        return name_or_path
    candidate = Path(name_or_path)
    if candidate.suffix not in (".yaml", ".yml"):
        candidate = SOURCE_DIR / f"{name_or_path}.yaml"
    if not candidate.is_file():
        bundled = sorted(p.stem for p in SOURCE_DIR.glob("*.yaml")) if SOURCE_DIR.is_dir() else []
        raise SourceConfigError(f"source config {name_or_path!r} not found (looked at {candidate}; "
                                f"bundled: {bundled})")
    try:
        data = yaml.safe_load(candidate.read_text())
    except yaml.YAMLError as err:
        raise SourceConfigError(f"{candidate}: invalid YAML: {err}") from None
    return parse_source(data, where=str(candidate))
