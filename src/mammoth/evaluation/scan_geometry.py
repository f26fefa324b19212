"""A reference for the context probe: how much of the label's turn the LiDAR scans' plain geometry explains.

For every context frame of a batch the scan is reduced to hand-made features: per azimuth sector of the
front half-plane, the range of the nearest obstacle point (a point between ``obstacle_height_m`` and
``obstacle_max_height_m`` above the frame's local ground: lower is terrain, higher the canopy the robot drives
under) and the log of the number of such points. A readout fitted on these features of
the training samples and scored on the held-out worlds says what a LiDAR encoder *could* hand the heads,
with nothing learnt end to end: the current scan alone, and the policy's whole context window (whose
changes from scan to scan show the robot's motion relative to the obstacles, e.g. a DART perturbation the
label then corrects). A learned context that scores well below this reference has not learnt what its
sensors show; a reference near 0 says the labels are not explained by what the sensors see.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import torch


@dataclass(frozen=True)
class GeometrySettings:
    """The hand-made scan features (metres; sectors split the azimuth range ``[-fov/2, fov/2]`` evenly)."""

    sectors: int = 24
    fov_deg: float = 180.0
    max_range_m: float = 12.0  # obstacles farther than this count as none (range = max_range_m)
    obstacle_height_m: float = 0.15  # above the local ground, below it is terrain
    # and below this: higher returns are the canopy (which the LiDAR sees, but the robot drives under)
    obstacle_max_height_m: float = 1.5
    ground_radius_m: float = 4.0  # the ground height is a low percentile of the points this close
    ground_percentile: float = 20.0

    def __post_init__(self) -> None:
        if self.sectors < 1 or not 0 < self.fov_deg <= 360 or self.max_range_m <= 0:
            raise ValueError(f"bad scan geometry settings {self}: sectors >= 1, 0 < fov_deg <= 360, max_range_m > 0")

    @property
    def per_frame(self) -> int:
        """Features per scan: one range and one count per sector."""
        return 2 * self.sectors


def height_above_ground(points: torch.Tensor, settings: GeometrySettings) -> torch.Tensor:
    """Each return's height ``[P]`` above the scan's local ground: the ``ground_percentile`` of the returns
    within ``ground_radius_m`` (of all returns when fewer than 20 are that close). ``points`` is ``[P >= 1, >=3]``."""
    near = torch.hypot(points[:, 0], points[:, 1]) < settings.ground_radius_m
    z_ground = points[near, 2] if int(near.sum()) >= 20 else points[:, 2]
    return points[:, 2] - torch.quantile(z_ground.float(), settings.ground_percentile / 100.0)


def scan_features(points: torch.Tensor, settings: GeometrySettings) -> torch.Tensor:
    """One scan ``[P, >=3]`` (x forward, y left, z up; robot frame) -> ``[2 * sectors]``: the nearest
    obstacle's range per sector (``max_range_m`` where there is none), then ``log1p`` of its point count."""
    s = settings
    ranges = torch.full((s.sectors,), s.max_range_m)
    counts = torch.zeros(s.sectors)
    if points.shape[0] == 0:
        return torch.cat([ranges, counts])
    xy_range = torch.hypot(points[:, 0], points[:, 1])
    half = math.radians(s.fov_deg) / 2
    azimuth = torch.atan2(points[:, 1], points[:, 0])
    height = height_above_ground(points, s)
    obstacle = ((height > s.obstacle_height_m) & (height < s.obstacle_max_height_m) & (xy_range < s.max_range_m)
                & (azimuth.abs() < half))
    if bool(obstacle.any()):
        sector = ((azimuth[obstacle] + half) / (2 * half) * s.sectors).long().clamp(0, s.sectors - 1)
        ranges = ranges.scatter_reduce(0, sector, xy_range[obstacle].float(), reduce="amin")
        counts = torch.log1p(torch.bincount(sector, minlength=s.sectors).float())
    return torch.cat([ranges, counts])


def batch_geometry(batch: Mapping[str, torch.Tensor], context: int, settings: GeometrySettings) -> torch.Tensor:
    """Scan features of every context frame plus the current speed: ``[B, context * 2 * sectors + 1]``,
    oldest frame first, the current scan last (``[:, -(2 * sectors + 1):-1]``). A frame without a scan
    (unavailable LiDAR) gets the features of an empty one."""
    frames = batch["velocity"].shape[0] * context
    owner = batch["lidar_frame"]
    points = batch["lidar_points"]
    order = torch.argsort(owner, stable=True)
    counts = torch.bincount(owner, minlength=frames).tolist()
    per_frame = [scan_features(p, settings) for p in torch.split(points[order], counts)]
    feats = torch.stack(per_frame).view(-1, context * settings.per_frame)
    speed = batch["velocity"].reshape(-1, context)[:, -1:].float()
    return torch.cat([feats, speed], 1)


def current_scan_columns(context: int, settings: GeometrySettings) -> torch.Tensor:
    """Column indices of :func:`batch_geometry`'s current scan and the speed (the one-frame reference)."""
    start = (context - 1) * settings.per_frame
    return torch.arange(start, context * settings.per_frame + 1)
