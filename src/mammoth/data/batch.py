"""The batch contract between every data source and the policy.

Every datamodule (bag-derived datasets, the GNM/NoMaD importer, the simulator's embedded data and the
synthetic test data) yields dictionaries with these keys. ``B`` is the batch size, ``K`` the context
length (4 in the paper: 3 past + current observation), ``N`` the number of future waypoints (8).

Images are uint8 so that loaders move a quarter of the bytes; the encoders convert and normalise.

========================  ===================  ==================================================
key                       dtype / shape        meaning
========================  ===================  ==================================================
``rgb``                   uint8 [B,K,3,H,W]    RGB context frames (H=W=96), oldest first
``thermal``               uint8 [B,K,1,H,W]    thermal LWIR frames normalised per source to 0..255
``depth``                 uint8 [B,K,1,H,W]    optional depth prior (FlowNav), 0..255 over range
``depth_available``       bool [B,K]           with ``depth``: the frame has a depth image
``lidar_points``          float32 [P,4]        x, y, z, intensity of every kept point, flattened
``lidar_frame``           int64 [P]            which context frame a point belongs to: b*K + k
``frame_key``             int64 [B,K]          optional: one id per recorded frame (-1: none), equal
                                               where context windows share a frame, whose sensor
                                               data is then identical (the policy encodes it once)
``velocity``              float32 [B,K,1]      ego speed (norm of the twist), m/s
``available``             bool [B,M,K]         data-side availability per modality and frame
``goal_rgb``              uint8 [B,3,H,W]      goal image
``goal_available``        bool [B]             a goal image exists for this sample
``waypoints``             float32 [B,N,2]      future positions in the current robot frame, m
``cost``                  float32 [B,N]        traversability heuristic per waypoint in [0, 1]
``cost_valid``            bool [B,N]           the cost is known (IMU window covered); unknown costs
                                               read 0 and are left out of the cost loss
``action_scale``          float32 [B]          the platform's step scale, m (max speed x waypoint
                                               period): waypoint steps are divided by it
``distance``              float32 [B]          temporal distance to the goal, in samples
``action_valid``          bool [B]             the waypoints are a valid action label
                                               (False for negatives drawn from other runs)
========================  ===================  ==================================================

``M`` indexes :data:`MODALITIES` in that order. A modality with ``available`` False for a frame is
masked by the policy exactly as if modality dropout had removed it.
"""

from __future__ import annotations

from typing import Mapping

import torch

#: Perception/proprioception modalities, in the order used by every mask tensor.
MODALITIES: tuple[str, ...] = ("rgb", "thermal", "lidar", "velocity")

IMAGE_KEYS: dict[str, int] = {"rgb": 3, "thermal": 1, "depth": 1}

REQUIRED_KEYS: tuple[str, ...] = (
    "rgb",
    "thermal",
    "lidar_points",
    "lidar_frame",
    "velocity",
    "available",
    "goal_rgb",
    "goal_available",
    "waypoints",
    "cost",
    "cost_valid",
    "action_scale",
    "distance",
    "action_valid",
)


class BatchError(ValueError):
    """A batch does not follow the contract above."""


def validate_batch(batch: Mapping[str, torch.Tensor], context: int, horizon: int) -> None:
    """Check keys, dtypes and shapes of a batch; raise :class:`BatchError` naming the first problem."""
    missing = [k for k in REQUIRED_KEYS if k not in batch]
    if missing:
        raise BatchError(f"batch is missing keys {missing}; see mammoth.data.batch for the contract")
    b = batch["waypoints"].shape[0]

    def expect(key: str, dtype: torch.dtype, shape: tuple[int | None, ...]) -> None:
        t = batch[key]
        if t.dtype != dtype:
            raise BatchError(f"batch['{key}'] has dtype {t.dtype}, expected {dtype}")
        if t.dim() != len(shape) or any(s is not None and s != d for s, d in zip(shape, t.shape)):
            raise BatchError(f"batch['{key}'] has shape {tuple(t.shape)}, expected {shape} (None = any)")

    for key, ch in IMAGE_KEYS.items():
        if key in batch:
            expect(key, torch.uint8, (b, context, ch, None, None))
    expect("goal_rgb", torch.uint8, (b, 3, None, None))
    expect("lidar_points", torch.float32, (None, 4))
    expect("lidar_frame", torch.int64, (batch["lidar_points"].shape[0],))
    expect("velocity", torch.float32, (b, context, 1))
    expect("available", torch.bool, (b, len(MODALITIES), context))
    expect("goal_available", torch.bool, (b,))
    expect("waypoints", torch.float32, (b, horizon, 2))
    expect("cost", torch.float32, (b, horizon))
    expect("cost_valid", torch.bool, (b, horizon))
    expect("action_scale", torch.float32, (b,))
    if "depth_available" in batch:
        expect("depth_available", torch.bool, (b, context))
    if "frame_key" in batch:
        expect("frame_key", torch.int64, (b, context))
    if bool((batch["action_scale"] <= 0).any()):
        raise BatchError("batch['action_scale'] must be > 0 (platform max speed x waypoint period, m)")
    expect("distance", torch.float32, (b,))
    expect("action_valid", torch.bool, (b,))
    frames = batch["lidar_frame"]
    if frames.numel() and (int(frames.min()) < 0 or int(frames.max()) >= b * context):
        raise BatchError(f"batch['lidar_frame'] must lie in [0, {b * context}), got {int(frames.max())}")

