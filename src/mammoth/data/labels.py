"""Labels from odometry and IMU: runs, local-frame waypoints and the PSD traversability cost.

All functions work on whole arrays of resampled samples (no per-sample Python loops).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.signal import welch


@dataclass
class LabelConfig:
    """Settings for waypoint and cost labels (mirrored by ``preprocess.labels`` in the data configs)."""

    #: where waypoints come from: ``odometry`` (the robot's driven future, paper) or ``plan`` (the driver's
    #: intended path at the sample time, a topic map's ``plan`` topic: :func:`plan_waypoints`)
    source: str = "odometry"
    #: future waypoints per sample (paper: 8)
    num_waypoints: int = 8
    #: samples between consecutive waypoints (1 = one waypoint per resampled frame, as NoMaD does)
    waypoint_spacing: int = 1
    #: a forward speed (along the heading) below minus this, in m/s, counts as driving backwards
    max_backward_speed: float = 0.1
    #: a step faster than this (m/s) is an odometry jump and splits the run
    max_speed: float = 15.0
    #: a gap between odometry messages longer than this (s) splits the run
    max_odom_gap_s: float = 0.5
    #: length (s) of the IMU window centred on the time the robot passes a waypoint
    cost_window_s: float = 1.0
    #: band (Hz) of the vertical-acceleration PSD that is integrated; the top is capped at Nyquist
    cost_band_hz: tuple[float, float] = (1.0, 30.0)
    #: Welch segment length in seconds (64 samples at 200 Hz). A fixed duration, not a fixed sample
    #: count, keeps the frequency resolution, and so the cost, the same at every IMU rate: 64 samples
    #: would be 2.1 s at 30 Hz, longer than the window (see :func:`psd_plan`)
    cost_segment_s: float = 0.32
    #: fewest samples per Welch segment; a slower IMU gets longer segments (and a window of >= 2 of them)
    cost_min_nperseg: int = 6
    #: a vertical axis whose mean specific force is this far (relative) from |g| is not gravity's
    gravity_tolerance: float = 0.2
    #: a window needs at least this fraction of its expected IMU samples, else the cost is unknown
    cost_min_coverage: float = 0.8
    #: percentiles of log10 band power mapped to cost 0 and 1 (robust per-platform statistics)
    cost_percentiles: tuple[float, float] = (5.0, 95.0)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> LabelConfig:
        """Build from a (Hydra/YAML) mapping; tuples may come as lists."""
        data = dict(data or {})
        for key in ("cost_band_hz", "cost_percentiles"):
            if key in data:
                data[key] = tuple(float(v) for v in data[key])
        return cls(**data)


# -------------------------------------------------------------------------------------------- odometry
@dataclass
class ResampledOdometry:
    """Odometry on the sample grid."""

    xy: np.ndarray          # float64 [n,2] position (interpolated)
    yaw: np.ndarray         # float64 [n] heading incl. the platform yaw offset
    speed: np.ndarray       # float32 [n] norm of the linear twist of the nearest message
    valid: np.ndarray       # bool [n] pose known (bracketing messages close enough)
    speed_valid: np.ndarray  # bool [n] a message within tolerance gave the speed


def resample_odometry(
    odom_t: np.ndarray, odom: np.ndarray, sample_t: np.ndarray, tolerance_s: float, max_gap_s: float,
    yaw_offset: float, yaw_fn: Any,
) -> ResampledOdometry:
    """Interpolate pose onto ``sample_t`` (ns) and take the speed from the nearest message.

    ``odom`` is ``[m,13]`` as :func:`mammoth.data.bags.decoders.decode_odometry` returns it and
    ``odom_t`` its sorted stamps in ns. Pose is linear between the two bracketing messages when they
    are at most ``max_gap_s`` apart; yaw is unwrapped first so interpolation does not jump at +-pi.
    """
    n = len(sample_t)
    if len(odom_t) == 0:
        z = np.zeros(n, bool)
        return ResampledOdometry(np.zeros((n, 2)), np.zeros(n), np.zeros(n, np.float32), z, z.copy())
    t = (odom_t - odom_t[0]) * 1e-9
    s = (sample_t - odom_t[0]) * 1e-9
    yaw = np.unwrap(yaw_fn(odom[:, 3:7])) + yaw_offset
    xy = np.stack([np.interp(s, t, odom[:, 0]), np.interp(s, t, odom[:, 1])], axis=1)
    yaw_s = np.interp(s, t, yaw)
    hi = np.clip(np.searchsorted(t, s), 0, len(t) - 1)
    lo = np.clip(hi - 1, 0, len(t) - 1)
    exact = np.isclose(t[hi], s, atol=1e-9)
    bracket_ok = (t[lo] <= s) & (t[hi] >= s) & ((t[hi] - t[lo]) <= max_gap_s)
    valid = bracket_ok | exact
    near = np.where(np.abs(t[hi] - s) < np.abs(t[lo] - s), hi, lo)
    speed = np.linalg.norm(odom[near, 7:10], axis=1).astype(np.float32)
    speed_valid = np.abs(t[near] - s) <= tolerance_s
    yaw_s = (yaw_s + np.pi) % (2 * np.pi) - np.pi
    return ResampledOdometry(xy, yaw_s, speed, valid, speed_valid)


def segment_runs(xy: np.ndarray, yaw: np.ndarray, valid: np.ndarray, dt: float, cfg: LabelConfig,
                 breaks: np.ndarray | None = None) -> np.ndarray:
    """Run id per sample (``-1`` = excluded) splitting where pose is unknown, the robot drives backwards
    or the odometry jumps. A sample is excluded when pose is unknown or the robot reverses from it.
    ``breaks[i]`` forces a new run at sample ``i`` (e.g. where the sample grid skips a time gap)."""
    n = len(xy)
    run = np.full(n, -1, np.int32)
    if n == 0:
        return run
    step = np.diff(xy, axis=0)                       # [n-1]
    heading = np.stack([np.cos(yaw[:-1]), np.sin(yaw[:-1])], axis=1)
    forward = (step * heading).sum(axis=1) / dt
    dist = np.linalg.norm(step, axis=1)
    jump = np.zeros(n, bool)                         # jump[i]: break between i-1 and i
    jump[1:] = dist > cfg.max_speed * dt
    if breaks is not None:
        jump |= breaks
    reversing = np.zeros(n, bool)                    # motion across a break says nothing about direction
    reversing[:-1] = (forward < -cfg.max_backward_speed) & ~jump[1:]
    keep = valid & ~reversing
    new_run = keep & (np.r_[True, ~keep[:-1]] | jump)
    ids = np.cumsum(new_run) - 1
    run[keep] = ids[keep]
    return run


def local_waypoints(xy: np.ndarray, yaw: np.ndarray, run: np.ndarray, cfg: LabelConfig) -> tuple[np.ndarray, np.ndarray]:
    """Future positions in each sample's robot frame (x forward, y left) and whether they exist.

    Waypoint ``i`` (1-based) of sample ``k`` is the position at sample ``k + i * spacing``; it is valid
    only when all of them lie in the same run as ``k``.
    """
    n, h, sp = len(xy), cfg.num_waypoints, cfg.waypoint_spacing
    offsets = sp * np.arange(1, h + 1)
    idx = np.arange(n)[:, None] + offsets[None, :]   # [n,h]
    inside = idx < n
    idx_c = np.minimum(idx, n - 1)
    same_run = (run[idx_c] == run[:, None]) & inside & (run[:, None] >= 0)
    valid = same_run.all(axis=1)
    d = xy[idx_c] - xy[:, None, :]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
    local[~valid] = 0.0
    return local.astype(np.float32), valid


def plan_waypoints(plan_ns: np.ndarray, plans: np.ndarray, sample_ns: np.ndarray, tolerance_ns: int, period_ns: int,
                   cfg: LabelConfig) -> tuple[np.ndarray, np.ndarray]:
    """Waypoints from a logged intended path (``labels.source: plan``) and whether they exist.

    Sample ``k`` takes the plan message stamped nearest to it (at most ``tolerance_ns`` away); waypoint
    ``i`` (1-based) is that plan's position ``i * spacing`` sample periods after the plan's own first pose,
    interpolated over the poses' stamps and expressed in the frame of that first pose (x forward, y left),
    so that the label is the decision made at the sample time, not where the robot later went.

    Args:
        plan_ns: sorted stamps of the ``m`` plan messages (ns).
        plans: ``[m, P, 4]`` poses per message: (stamp ns, x, y, yaw incl. the platform's yaw offset); a
            message with fewer poses is padded by repeating its last one.
        sample_ns: the sample grid (ns).
        tolerance_ns: nearest-message tolerance.
        period_ns: sample period (ns).
        cfg: the label settings (waypoint count and spacing).
    """
    n, h = len(sample_ns), cfg.num_waypoints
    if len(plan_ns) == 0 or n == 0:
        return np.zeros((n, h, 2), np.float32), np.zeros(n, bool)
    hi = np.clip(np.searchsorted(plan_ns, sample_ns), 0, len(plan_ns) - 1)
    lo = np.clip(hi - 1, 0, len(plan_ns) - 1)
    j = np.where(np.abs(plan_ns[hi] - sample_ns) < np.abs(plan_ns[lo] - sample_ns), hi, lo)
    near = np.abs(plan_ns[j] - sample_ns) <= tolerance_ns
    p = plans[j]                                                     # [n,P,4]
    t = (p[:, :, 0] - p[:, :1, 0]) * 1e-9                            # seconds from the plan's start
    q = (cfg.waypoint_spacing * np.arange(1, h + 1) * period_ns * 1e-9)[None, :]  # [1,h]
    covered = near & (t[:, -1] >= q[0, -1] - 1e-6)
    # segment of each query time: the last pose stamped at or before it
    seg = np.clip((t[:, None, :] <= q[:, :, None] + 1e-9).sum(axis=2) - 1, 0, p.shape[1] - 2)  # [n,h]
    rows = np.arange(n)[:, None]
    t0, t1 = t[rows, seg], t[rows, seg + 1]
    a = np.clip((q - t0) / np.maximum(t1 - t0, 1e-9), 0.0, 1.0)[..., None]
    xy = p[rows, seg, 1:3] * (1 - a) + p[rows, seg + 1, 1:3] * a      # [n,h,2]
    d = xy - p[:, :1, 1:3]
    c, s = np.cos(p[:, 0, 3])[:, None], np.sin(p[:, 0, 3])[:, None]
    local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
    local[~covered] = 0.0
    return local.astype(np.float32), covered


# -------------------------------------------------------------------------------------------- cost
def vertical_axis(acc: np.ndarray, axis: str) -> np.ndarray:
    """Pick the vertical component of ``[m,3]`` accelerations; ``axis`` is one of x,y,z,-x,-y,-z."""
    sign = -1.0 if axis.startswith("-") else 1.0
    return sign * acc[:, "xyz".index(axis[-1])]


@dataclass(frozen=True)
class PsdPlan:
    """How the cost PSD is computed at one IMU rate (stored in each shard's metadata)."""

    imu_rate_hz: float
    nperseg: int            # Welch segment length in samples
    window_samples: int     # IMU samples per cost window
    window_s: float         # the window actually used (s)
    adapted: str            # "segment" (segment from the rate, window as configured) or "window" (grown)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for the manifest."""
        return {"imu_rate_hz": round(self.imu_rate_hz, 3), "nperseg": self.nperseg,
                "window_samples": self.window_samples, "window_s": round(self.window_s, 4),
                "segment_s": round(self.nperseg / self.imu_rate_hz, 4), "adapted": self.adapted}


def psd_plan(fs: float, cfg: LabelConfig) -> PsdPlan:
    """Welch segment and window lengths for an IMU at ``fs`` Hz.

    The segment spans ``cfg.cost_segment_s`` at any rate (64 samples at 200 Hz, 10 at 30 Hz), so the
    frequency resolution and hence the band power do not depend on the rate. Below
    ``cfg.cost_min_nperseg`` samples per segment the segment is that long instead, and the window
    grows to hold two segments, so Welch still averages.
    """
    nper = max(cfg.cost_min_nperseg, round(cfg.cost_segment_s * fs))
    win = round(cfg.cost_window_s * fs)
    adapted = "segment"  # the segment length always follows the rate; the window only when too short
    if win < 2 * nper:
        win, adapted = 2 * nper, "window"
    return PsdPlan(float(fs), int(nper), int(win), win / fs, adapted)


def band_power(imu_t: np.ndarray, acc_v: np.ndarray, centres_t: np.ndarray, cfg: LabelConfig) -> np.ndarray:
    """Welch-PSD band power of vertical acceleration in a window around each centre time (ns).

    The IMU stream is put on a uniform grid at its median rate, each window gets a Welch PSD
    (constant detrend, so gravity and bias drop out) and the PSD is integrated over
    ``cfg.cost_band_hz`` capped at Nyquist. The result is the acceleration variance in that band,
    in (m/s^2)^2; NaN where the window lacks IMU coverage. The stream is handled in pieces split at
    gaps longer than a window, so a bogus far-away stamp cannot blow up the uniform grid.
    """
    out = np.full(len(centres_t), np.nan)
    if len(imu_t) < 8 or len(centres_t) == 0:
        return out
    dts = np.diff(imu_t) * 1e-9
    pos = dts[dts > 0]
    if len(pos) == 0:
        return out
    fs = 1.0 / float(np.median(pos))
    cuts = np.nonzero(dts > psd_plan(fs, cfg).window_s)[0] + 1
    for seg in np.split(np.arange(len(imu_t)), cuts):
        if len(seg) < 8:
            continue
        t0, t1 = imu_t[seg[0]], imu_t[seg[-1]]
        sel = np.nonzero((centres_t >= t0) & (centres_t <= t1))[0]
        if len(sel):
            out[sel] = _band_power_piece(imu_t[seg], acc_v[seg], centres_t[sel], fs, cfg)
    return out


def _band_power_piece(imu_t: np.ndarray, acc_v: np.ndarray, centres_t: np.ndarray, fs: float,
                      cfg: LabelConfig) -> np.ndarray:
    out = np.full(len(centres_t), np.nan)
    t = (imu_t - imu_t[0]) * 1e-9
    grid = np.arange(0.0, t[-1] + 0.5 / fs, 1.0 / fs)
    sig = np.interp(grid, t, acc_v)
    plan = psd_plan(fs, cfg)
    win = plan.window_samples
    if win < 4 or win > len(sig):
        return out
    c = (centres_t - imu_t[0]) * 1e-9
    starts = np.round(c * fs).astype(np.int64) - win // 2
    inside = (starts >= 0) & (starts + win <= len(sig))
    # coverage: real IMU samples inside the window, so interpolation over a dropout is not trusted
    lo_t, hi_t = c - 0.5 * plan.window_s, c + 0.5 * plan.window_s
    count = np.searchsorted(t, hi_t) - np.searchsorted(t, lo_t)
    covered = count >= cfg.cost_min_coverage * win
    ok = inside & covered
    if not ok.any():
        return out
    windows = sliding_window_view(sig, win)[starts[ok]]
    f, pxx = welch(windows, fs=fs, nperseg=plan.nperseg, detrend="constant", axis=-1)
    lo, hi = cfg.cost_band_hz[0], min(cfg.cost_band_hz[1], fs / 2.0)
    band = (f >= lo) & (f <= hi)
    if band.sum() < 2:
        return out
    out[ok] = np.trapezoid(pxx[:, band], f[band], axis=-1)
    return out


def waypoint_band_power(bp: np.ndarray, valid: np.ndarray, cfg: LabelConfig) -> np.ndarray:
    """Raw cost per waypoint ``[n,N]``: the band power at the sample where the robot passes it."""
    n, h, sp = len(bp), cfg.num_waypoints, cfg.waypoint_spacing
    idx = np.minimum(np.arange(n)[:, None] + sp * np.arange(1, h + 1)[None, :], max(n - 1, 0))
    out = bp[idx] if n else np.zeros((0, h))
    out = np.where(valid[:, None], out, np.nan)
    return out.astype(np.float32)


def cost_statistics(raw: np.ndarray, cfg: LabelConfig) -> dict[str, Any] | None:
    """Per-platform normalisation: percentiles of log10 band power over every known waypoint cost."""
    vals = raw[np.isfinite(raw) & (raw > 0)]
    if vals.size == 0:
        return None
    logs = np.log10(vals)
    lo, hi = np.percentile(logs, cfg.cost_percentiles)
    if hi - lo < 1e-6:
        hi = lo + 1e-6
    return {
        "method": "log10_percentile",
        "percentiles": list(cfg.cost_percentiles),
        "log10_low": float(lo),
        "log10_high": float(hi),
        "band_hz": list(cfg.cost_band_hz),
        "window_s": cfg.cost_window_s,
        "count": int(vals.size),
        "median_band_power": float(np.median(vals)),
    }


def normalise_cost(raw: np.ndarray, stats: Mapping[str, Any] | None, unknown: float = 0.0) -> np.ndarray:
    """Map raw band power to [0,1] with :func:`cost_statistics`; unknown (NaN) costs become ``unknown``."""
    raw = np.asarray(raw, dtype=np.float64)
    if stats is None:
        return np.full(raw.shape, unknown, np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        logs = np.log10(np.maximum(raw, 1e-30))
        c = (logs - stats["log10_low"]) / (stats["log10_high"] - stats["log10_low"])
    c = np.clip(c, 0.0, 1.0)
    return np.where(np.isfinite(raw), c, unknown).astype(np.float32)
