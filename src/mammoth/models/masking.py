"""Modality dropout ("mask-and-ignore") and goal masking.

Paper, Implementation Details: RGB, 3D pointcloud and velocity are masked with p = 0.5 "distributed in equal
proportion across all masking combinations"; thermal with p = 0.2. We read this as: with probability
``joint.p`` one of the non-empty subsets of the joint group is dropped, each subset equally likely. The subset
that drops the whole group is excluded by default (``allow_all: false``) so a training sample never loses
RGB, LiDAR and velocity at once; every other modality has an independent Bernoulli. Goal masking (NoMaD)
removes the goal token with ``goal_p`` (0.5) to train exploration mode.
"""

from __future__ import annotations

import itertools
from typing import Mapping, Sequence

import torch


class ModalityDropout:
    """Samples which modalities to drop for each training sample.

    Args:
        modalities: the policy's modalities, in token order.
        joint_modalities: the group masked jointly (paper: rgb, lidar, velocity).
        joint_p: probability that one subset of the group is dropped.
        allow_all: whether the subset that removes the whole group may be drawn.
        independent: per-modality independent drop probabilities (paper: thermal 0.2).
        goal_p: probability that the goal token is masked.
    """

    def __init__(
        self,
        modalities: Sequence[str],
        joint_modalities: Sequence[str] = (),
        joint_p: float = 0.0,
        allow_all: bool = False,
        independent: Mapping[str, float] | None = None,
        goal_p: float = 0.5,
    ) -> None:
        independent = dict(independent or {})
        for name, p in [("joint.p", joint_p), ("goal_p", goal_p), *((f"independent.{k}", v) for k, v in independent.items())]:
            if not 0.0 <= float(p) <= 1.0:
                raise ValueError(f"model.masking.{name}={p} is not a probability in [0, 1]")
        self.modalities = list(modalities)
        # Modalities the policy does not have are simply not dropped (e.g. thermal for RGB-only NoMaD).
        self.joint = [m for m in joint_modalities if m in self.modalities]
        self.joint_p, self.goal_p = float(joint_p), float(goal_p)
        self.independent = {m: float(p) for m, p in independent.items() if m in self.modalities}
        n = len(self.joint)
        subsets = [c for r in range(1, n + 1) for c in itertools.combinations(range(n), r)]
        if not allow_all:
            subsets = [c for c in subsets if len(c) < n]
        table = torch.zeros(len(subsets), len(self.modalities), dtype=torch.bool)
        for i, subset in enumerate(subsets):
            for j in subset:
                table[i, self.modalities.index(self.joint[j])] = True
        self.subsets = table  # [num_subsets, M]

    def sample(self, batch_size: int, device: torch.device | str = "cpu", generator: torch.Generator | None = None):
        """Return ``(drop [B, M] bool, goal_drop [B] bool)``."""
        drop = torch.zeros(batch_size, len(self.modalities), dtype=torch.bool)
        if self.joint_p > 0 and len(self.subsets):
            hit = torch.rand(batch_size, generator=generator) < self.joint_p
            choice = torch.randint(len(self.subsets), (batch_size,), generator=generator)
            drop |= self.subsets[choice] & hit.unsqueeze(1)
        for m, p in self.independent.items():
            drop[:, self.modalities.index(m)] |= torch.rand(batch_size, generator=generator) < p
        goal_drop = torch.rand(batch_size, generator=generator) < self.goal_p
        return drop.to(device), goal_drop.to(device)
