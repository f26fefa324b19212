"""Sensor health: decide per modality and step whether its data may be fed to the policy.

A modality is masked (and the reason reported) when its newest observation is

* ``missing``: nothing received yet (or the topic is not configured);
* ``stale``: older than ``health.max_age_s[modality]`` at step time;
* ``frozen``: byte-identical data for ``health.frozen_count[modality]`` consecutive observations (a hung
  driver that keeps republishing its last frame); 0 disables the check;
* ``non-finite``: NaN/inf anywhere in the data;
* ``bad-shape``: wrong rank, channel count or dtype;
* ``too-few-points``: a LiDAR scan with fewer than ``health.min_lidar_points`` points.

Shape, finiteness and freezing are judged once when an observation arrives (:meth:`SensorHealth.check`);
staleness at every step (:meth:`SensorHealth.assess`).
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

OK = "ok"
MISSING = "missing"
STALE = "stale"
FROZEN = "frozen"
NON_FINITE = "non-finite"
BAD_SHAPE = "bad-shape"
TOO_FEW_POINTS = "too-few-points"


@dataclass
class ModalityHealth:
    """The verdict for one modality at one step."""

    modality: str
    ok: bool
    reason: str = OK
    age_s: float | None = None
    detail: str = ""


@dataclass
class HealthReport:
    """Per-modality verdicts of a step; ``masked`` lists the modalities the runtime removed."""

    modalities: dict[str, ModalityHealth] = field(default_factory=dict)

    @property
    def masked(self) -> list[str]:
        return [m for m, h in self.modalities.items() if not h.ok]

    def summary(self) -> str:
        """One line, e.g. ``rgb ok, thermal stale (0.9 s), lidar ok, velocity ok``."""
        parts = []
        for m, h in self.modalities.items():
            extra = f" ({h.age_s:.2f} s)" if h.reason == STALE and h.age_s is not None else ""
            parts.append(f"{m} {h.reason}{extra}")
        return ", ".join(parts)


def fingerprint(data: np.ndarray) -> int:
    """Cheap content hash (CRC32 of the bytes) used to detect frozen streams."""
    return zlib.crc32(np.ascontiguousarray(data).view(np.uint8).reshape(-1))


def validate_raw(modality: str, data: Any, min_points: int = 1) -> tuple[str, str]:
    """Check an incoming raw observation; returns ``(reason, detail)`` with reason ``ok`` when usable."""
    if modality == "velocity":
        arr = np.asarray(data, dtype=np.float64).reshape(-1)
        if arr.size != 1:
            return BAD_SHAPE, f"velocity must be one number, got shape {np.shape(data)}"
        return (OK, "") if np.isfinite(arr).all() else (NON_FINITE, f"velocity is {arr[0]}")
    if not isinstance(data, np.ndarray):
        return BAD_SHAPE, f"{modality} must be a numpy array, got {type(data).__name__}"
    if modality == "rgb":
        if data.ndim != 3 or data.shape[2] != 3 or data.dtype != np.uint8 or min(data.shape[:2]) < 1:
            return BAD_SHAPE, f"rgb must be HxWx3 uint8, got {data.shape} {data.dtype}"
        return OK, ""
    if modality == "thermal":
        if data.ndim == 3 and data.shape[2] == 1:
            data = data[:, :, 0]
        if data.ndim != 2 or data.dtype not in (np.uint8, np.uint16, np.float32) or min(data.shape) < 1:
            return BAD_SHAPE, f"thermal must be HxW uint8/uint16 (or float32 kelvin), got {data.shape} {data.dtype}"
        if data.dtype == np.float32 and not np.isfinite(data).all():
            return NON_FINITE, "thermal has non-finite pixels"
        return OK, ""
    if modality == "depth":
        if data.ndim != 2 or data.dtype not in (np.float32, np.uint16) or min(data.shape) < 1:
            return BAD_SHAPE, f"depth must be HxW float32 metres or uint16 millimetres, got {data.shape} {data.dtype}"
        if data.dtype == np.float32 and not np.isfinite(data).all():
            return NON_FINITE, "depth has non-finite pixels"
        return OK, ""
    if modality == "lidar":
        if data.ndim != 2 or data.shape[1] != 4:
            return BAD_SHAPE, f"lidar must be (N, 4) x, y, z, intensity, got {data.shape}"
        if not np.isfinite(data).all():
            bad = int((~np.isfinite(data)).any(axis=1).sum())
            return NON_FINITE, f"{bad} of {data.shape[0]} points are non-finite"
        if data.shape[0] < min_points:
            return TOO_FEW_POINTS, f"{data.shape[0]} points (< {min_points})"
        return OK, ""
    return BAD_SHAPE, f"unknown modality {modality!r}"


class SensorHealth:
    """Tracks arrival verdicts and frozen counters; judges staleness at step time.

    Args:
        max_age_s: per modality, the oldest acceptable observation age in seconds.
        frozen_count: per modality, identical consecutive observations that count as frozen (0 = off).
        min_lidar_points: minimum points in a usable scan.
    """

    def __init__(self, max_age_s: Mapping[str, float], frozen_count: Mapping[str, int], min_lidar_points: int = 1) -> None:
        self.max_age_s = {k: float(v) for k, v in max_age_s.items()}
        self.frozen_count = {k: int(v) for k, v in frozen_count.items()}
        self.min_lidar_points = int(min_lidar_points)
        self._last_print: dict[str, int] = {}
        self._repeats: dict[str, int] = {}

    def reset(self) -> None:
        self._last_print.clear()
        self._repeats.clear()

    def check(self, modality: str, raw: Any, prepared_for_hash: np.ndarray | None) -> tuple[str, str]:
        """Verdict for a newly arrived observation (shape, finiteness, frozen stream)."""
        reason, detail = validate_raw(modality, raw, self.min_lidar_points)
        if reason != OK:
            return reason, detail
        limit = self.frozen_count.get(modality, 0)
        if limit > 0 and prepared_for_hash is not None:
            fp = fingerprint(prepared_for_hash)
            same = self._last_print.get(modality) == fp
            self._repeats[modality] = self._repeats.get(modality, 1) + 1 if same else 1
            self._last_print[modality] = fp
            if self._repeats[modality] >= limit:
                return FROZEN, f"identical data for {self._repeats[modality]} observations"
        return OK, ""

    def assess(self, modality: str, stamp: float | None, arrival_reason: str, arrival_detail: str, now: float) -> ModalityHealth:
        """The step-time verdict for a modality whose newest observation has ``stamp`` (None: never seen)."""
        if stamp is None:
            return ModalityHealth(modality, False, MISSING, None, "no observation received")
        age = float(now) - float(stamp)
        if arrival_reason != OK:
            return ModalityHealth(modality, False, arrival_reason, age, arrival_detail)
        limit = self.max_age_s.get(modality)
        if limit is not None and age > limit:
            return ModalityHealth(modality, False, STALE, age, f"newest observation is {age:.3f} s old (> {limit} s)")
        return ModalityHealth(modality, True, OK, age, "")
