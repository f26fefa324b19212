"""Sensor fault injection for evaluation: missing, noisy, frozen or intermittently dropped modalities."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

FAULT_MODES = ("none", "missing", "noise", "frozen", "dropout")


@dataclass
class Fault:
    """One modality's fault.

    ``missing``: the sensor produces nothing (zeros, mask 0). ``noise``: additive Gaussian noise of
    ``std`` (image intensity units for rgb/thermal-uint8, centikelvin for thermal mono16, metres for
    lidar xyz, SI units for imu/velocity). ``frozen``: the reading captured when the fault started is
    repeated. ``dropout``: each step the sensor is missing with probability ``p``."""

    mode: str = "none"
    std: float = 0.0
    p: float = 0.0
    frozen_value: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.mode not in FAULT_MODES:
            raise ValueError(f"fault mode {self.mode!r} not in {FAULT_MODES}")


def parse_faults(spec: dict[str, Any] | None) -> dict[str, Fault]:
    """``{"rgb": "missing", "lidar": {"mode": "noise", "std": 0.05}}`` -> {modality: Fault}."""
    out: dict[str, Fault] = {}
    for k, v in (spec or {}).items():
        if isinstance(v, Fault):
            out[k] = v
        elif isinstance(v, str):
            out[k] = Fault(mode=v)
        else:
            out[k] = Fault(**dict(v))
    return out


def apply_fault(fault: Fault | None, value: np.ndarray, rng: np.random.Generator, space_low: Any = None,
                space_high: Any = None) -> tuple[np.ndarray, bool]:
    """Return (possibly degraded value, available flag)."""
    if fault is None or fault.mode == "none":
        return value, True
    if fault.mode == "missing" or (fault.mode == "dropout" and rng.random() < fault.p):
        return np.zeros_like(value), False
    if fault.mode == "frozen":
        if fault.frozen_value is None:
            fault.frozen_value = value.copy()
        return fault.frozen_value.copy(), True
    if fault.mode == "noise":
        noisy = value.astype(np.float64) + rng.normal(0.0, fault.std, value.shape)
        if space_low is not None:
            noisy = np.clip(noisy, space_low, space_high)
        if np.issubdtype(value.dtype, np.integer):
            noisy = np.rint(noisy)
        return noisy.astype(value.dtype), True
    return value, True
