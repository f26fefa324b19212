"""Per-dataset label statistics and the summary a dataset reports when it is written or opened.

* **Waypoint normalisation** (:func:`action_normalisation`): the platform's step scale ``step_m`` = max speed
  x the time between waypoints, which the policy's :class:`~mammoth.models.actions.ActionCodec` divides each
  step by (NoMaD's per-dataset normalisation). The max speed comes from the source config
  (``max_speed_mps``) or, when that is null, is measured: the fastest waypoint step of the dataset's
  labels (odometry jumps faster than ``labels.max_speed`` already split runs, so they cannot inflate it).
* **Cost coverage** (:func:`cost_valid_share`): the share of waypoint labels whose IMU window was covered.
* **LiDAR point counts** (:func:`point_drop`): how many points a ``max_points`` cap drops.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

log = logging.getLogger("mammoth.data")

#: share of label displacement values beyond +-step_m above which preprocessing and the loader warn (below it
#: they log the share at info level): the simulator's labels overshoot its 1.2 m/s on 0.03% of their values
CLIP_WARNING_SHARE = 0.001


def waypoint_steps(waypoints: np.ndarray) -> np.ndarray:
    """Per-step displacements ``[n, N, 2]`` of waypoints ``[n, N, 2]`` (the first from the robot's origin)."""
    wp = np.asarray(waypoints, np.float64)
    return np.diff(wp, axis=1, prepend=np.zeros_like(wp[:, :1]))


def action_normalisation(waypoints: Sequence[np.ndarray], valid: Sequence[np.ndarray], rate_hz: float,
                         waypoint_spacing: int, max_speed_mps: float | None) -> dict[str, Any]:
    """Step scale of one platform and how its labels fit it.

    Args:
        waypoints, valid: per shard, ``[n, N, 2]`` waypoint labels and the ``[n]`` anchors that have them.
        rate_hz, waypoint_spacing: sample rate and frames between waypoints (period = spacing / rate).
        max_speed_mps: the platform's top speed from its source config; None measures it from the labels.

    Returns ``{max_speed_mps, origin ("source" | "measured"), sample_period_s, step_m, clip_fraction,
    label_speed_p50_mps, label_speed_max_mps, steps}``; ``clip_fraction`` is the share of displacement values
    (x and y of every step) beyond +-``step_m``, which the codec clips.
    """
    period = float(waypoint_spacing) / float(rate_hz)
    steps = [waypoint_steps(w)[np.asarray(v, bool)] for w, v in zip(waypoints, valid)]
    xy = np.concatenate([s.reshape(-1, 2) for s in steps]) if steps else np.zeros((0, 2))
    speed = np.linalg.norm(xy, axis=1) / period
    origin = "source"
    if max_speed_mps is None:
        origin = "measured"
        # the fastest step; a dataset without motion still gets a usable (tiny-motion) scale
        max_speed_mps = float(speed.max()) if speed.size and speed.max() > 0 else 1.0
    if not max_speed_mps > 0:
        raise ValueError(f"max_speed_mps must be > 0, got {max_speed_mps}")
    step_m = float(max_speed_mps) * period
    clip = float((np.abs(xy) > step_m * (1 + 1e-6)).mean()) if xy.size else 0.0
    return {
        "max_speed_mps": float(max_speed_mps),
        "origin": origin,
        "sample_period_s": period,
        "step_m": step_m,
        "clip_fraction": clip,
        "label_speed_p50_mps": float(np.median(speed)) if speed.size else 0.0,
        "label_speed_max_mps": float(speed.max()) if speed.size else 0.0,
        "steps": int(len(xy)),
    }


def cost_valid_share(cost_raw: Sequence[np.ndarray], valid: Sequence[np.ndarray]) -> float:
    """Share of the anchors' waypoint costs that are known (IMU window covered), 0 when there are none."""
    known = total = 0
    for raw, v in zip(cost_raw, valid):
        r = np.asarray(raw)[np.asarray(v, bool)]
        known += int(np.isfinite(r).sum())
        total += r.size
    return known / total if total else 0.0


def point_drop(offsets: Sequence[np.ndarray], max_points: int) -> dict[str, float]:
    """What capping every scan at ``max_points`` drops: ``{max, mean, capped_scans, dropped_fraction}``."""
    counts = np.concatenate([np.diff(np.asarray(o, np.int64)) for o in offsets]) if offsets else np.zeros(0, np.int64)
    counts = counts[counts > 0]
    if counts.size == 0:
        return {"max": 0, "mean": 0.0, "capped_scans": 0.0, "dropped_fraction": 0.0}
    over = np.maximum(counts - int(max_points), 0)
    return {"max": int(counts.max()), "mean": float(counts.mean()), "capped_scans": float((over > 0).mean()),
            "dropped_fraction": float(over.sum() / counts.sum())}


def stored_action_normalisation(manifest: Mapping[str, Any], waypoints: Sequence[np.ndarray],
                                valid: Sequence[np.ndarray], where: str) -> dict[str, Any]:
    """The manifest's ``label_stats.action``, or (datasets written before it existed) the same figures
    derived now from the stored labels, with a warning naming the dataset."""
    stats = (manifest.get("label_stats") or {}).get("action")
    if stats:
        return dict(stats)
    source_speed = (manifest.get("source") or {}).get("max_speed_mps")
    stats = action_normalisation(waypoints, valid, float(manifest.get("rate_hz", 4.0)),
                                 int(manifest.get("waypoint_spacing", 1)), source_speed)
    log.warning("%s: the manifest predates per-platform waypoint normalisation; using max speed %.2f m/s (%s) "
                "from its labels. Re-run `mammoth-data preprocess` to store it", where, stats["max_speed_mps"],
                stats["origin"])
    return stats
