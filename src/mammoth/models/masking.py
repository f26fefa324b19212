"""Modality dropout ("mask-and-ignore") and goal masking.

Paper, Implementation Details: RGB, 3D pointcloud and velocity are masked with p = 0.5 "distributed in equal
proportion across all masking combinations"; thermal with p = 0.2. Two readings, chosen by ``mode``:

* ``independent`` (the literal reading, ``conf/masking/paper.yaml``): each modality of the joint group is
  dropped with ``joint_p`` on its own, so with 0.5 all ``2^n`` combinations are equally likely. At least one
  modality is always kept: when the group is dropped whole and the other modalities are dropped too, one of
  those others (thermal) is spared, which leaves the group's combinations exactly uniform; a policy with no
  other modality never draws the whole-group combination (the remaining ``2^n - 1`` stay equally likely).
* ``subsets`` (``conf/masking/paper_subsets.yaml``): with probability ``joint_p`` one of the non-empty
  subsets of the group is dropped, each equally likely, the whole group excluded unless ``allow_all``; each
  modality's marginal drop rate is then 0.25, not 0.5.

Every modality outside the group has an independent Bernoulli (``independent``). Goal masking (NoMaD) removes
the goal token with ``goal_p`` (0.5) to train exploration mode; the goal does not count as a kept modality.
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
        mode: ``"independent"`` or ``"subsets"`` (module docstring).
    """

    MODES = ("independent", "subsets")

    @classmethod
    def from_config(cls, modalities: Sequence[str], cfg: Mapping) -> "ModalityDropout":
        """From a ``model.masking`` config; configs written before ``mode`` existed meant ``subsets``."""
        return cls(modalities, cfg["joint_modalities"], cfg["joint_p"], cfg["allow_all"], cfg["independent"],
                   cfg["goal_p"], cfg.get("mode", "subsets"))

    def __init__(
        self,
        modalities: Sequence[str],
        joint_modalities: Sequence[str] = (),
        joint_p: float = 0.0,
        allow_all: bool = False,
        independent: Mapping[str, float] | None = None,
        goal_p: float = 0.5,
        mode: str = "subsets",
    ) -> None:
        if mode not in self.MODES:
            raise ValueError(f"model.masking.mode={mode!r}; allowed {list(self.MODES)}")
        self.mode = mode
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
        if (mode == "independent" and self.joint_p >= 1.0 and self.joint and not self.independent
                and len(self.joint) == len(self.modalities)):
            raise ValueError("model.masking.joint_p=1 with mode=independent would drop every modality of this policy")

    def sample(self, batch_size: int, device: torch.device | str = "cpu", generator: torch.Generator | None = None):
        """Return ``(drop [B, M] bool, goal_drop [B] bool)``."""
        if self.mode == "independent":
            return self._sample_independent(batch_size, device, generator)
        drop = torch.zeros(batch_size, len(self.modalities), dtype=torch.bool)
        if self.joint_p > 0 and len(self.subsets):
            hit = torch.rand(batch_size, generator=generator) < self.joint_p
            choice = torch.randint(len(self.subsets), (batch_size,), generator=generator)
            drop |= self.subsets[choice] & hit.unsqueeze(1)
        for m, p in self.independent.items():
            drop[:, self.modalities.index(m)] |= torch.rand(batch_size, generator=generator) < p
        goal_drop = torch.rand(batch_size, generator=generator) < self.goal_p
        return drop.to(device), goal_drop.to(device)

    def _sample_independent(self, batch_size: int, device, generator: torch.Generator | None):
        """The literal reading: independent Bernoullis, at least one modality kept (see the module docstring)."""
        drop = torch.zeros(batch_size, len(self.modalities), dtype=torch.bool)
        joint_cols = torch.tensor([self.modalities.index(j) for j in self.joint], dtype=torch.long)
        other_cols = torch.tensor([self.modalities.index(o) for o in self.independent], dtype=torch.long)
        # a modality in neither group is never dropped, so it alone keeps every sample non-empty
        never_dropped = len(self.modalities) > len(set(self.joint) | set(self.independent))
        if len(joint_cols) and self.joint_p > 0:
            drop[:, joint_cols] = torch.rand(batch_size, len(joint_cols), generator=generator) < self.joint_p
            whole = drop[:, joint_cols].all(1)
            while not never_dropped and not len(other_cols) and whole.any():
                # nothing else to keep: redraw whole-group rows (the other combinations stay equally likely)
                rows = whole.nonzero(as_tuple=True)[0]
                redraw = torch.rand(len(rows), len(joint_cols), generator=generator) < self.joint_p
                drop[rows.unsqueeze(1), joint_cols] = redraw
                whole = drop[:, joint_cols].all(1)
        for col, p in zip(other_cols.tolist(), self.independent.values()):
            drop[:, col] = torch.rand(batch_size, generator=generator) < p
        if not never_dropped and len(other_cols):
            everything = drop.all(1)
            # spare one of the other modalities (uniformly), so the group's combinations stay uniform
            spare = other_cols[torch.randint(len(other_cols), (batch_size,), generator=generator)]
            rows = everything.nonzero(as_tuple=True)[0]
            drop[rows, spare[rows]] = False
        goal_drop = torch.rand(batch_size, generator=generator) < self.goal_p
        return drop.to(device), goal_drop.to(device)
