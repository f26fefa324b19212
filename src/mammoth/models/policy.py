"""The MAMMOTH policy: per-modality encoders -> tokens -> fusion -> diffusion head + distance head.

Token layout (``S = len(modalities) * K + goal + 1``): ``K`` context tokens for every modality in order,
the goal token (NoMaD-style: current RGB frame stacked with the goal image), and a learned readout token
that is never masked, so attention always has a key and pooling a token even when every input is gone.
Every token gets a modality embedding and context tokens a time embedding. The NoMaD baseline
(``experiment=nomad``) turns both off (``readout=False``, ``token_embed=False``): its fusion adds a fixed
position encoding instead (:mod:`mammoth.models.nomad`).

Only frames that take part are encoded: a masked or unavailable frame is never fed to its encoder and its
token is excluded from attention, routing, load statistics and pooling. Changing its input therefore changes
nothing (tested with a max abs difference of exactly 0). A frame that several samples' context windows share
(same ``frame_key``) is encoded once and its token copied (``dedup_frames``): the same tokens and gradients
with encoders in eval mode; in training, BatchNorm's batch statistics then count each distinct frame once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import torch
from torch import nn

from mammoth.data.batch import MODALITIES
from mammoth.models.actions import ActionCodec
from mammoth.models.fusion.transformer import FusionOutput
from mammoth.models.ranking import check_ranking, choose

#: Modalities a policy may use: the dataset's four plus FlowNav's depth prior (present iff ``depth`` is in the batch).
POLICY_MODALITIES: tuple[str, ...] = (*MODALITIES, "depth")
IMAGE_MODALITIES = ("rgb", "thermal", "depth")


@dataclass
class Prediction:
    """What the policy proposes for each observation in a batch."""

    trajectories: torch.Tensor  # [B, S, T, 2] metres, robot frame
    costs: torch.Tensor | None  # [B, S, T] predicted traversability, None without the heuristic
    chosen_index: torch.Tensor  # [B]
    chosen: torch.Tensor  # [B, T, 2]
    distance: torch.Tensor  # [B] predicted temporal distance to the goal (meaningful in goal mode)
    expert_counts: torch.Tensor | None  # [layers, routers, experts]


def distance_mlp(embed_dim: int) -> nn.Sequential:
    """The temporal-distance head: an MLP ``[.., D] -> [.., 1]`` narrowing by 4 and 4 again (NoMaD's)."""
    return nn.Sequential(
        nn.Linear(embed_dim, embed_dim // 4), nn.ReLU(), nn.Linear(embed_dim // 4, embed_dim // 16), nn.ReLU(),
        nn.Linear(embed_dim // 16, 1),
    )


def distinct_frames(frame_key: torch.Tensor | None, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Which of the kept context slots ``idx`` (flat ``b * K + k``) to encode, and how to copy their tokens
    back: ``(src, copy)`` with ``tokens[idx] = encoded[src][copy]``, ``src`` the first slot of each distinct
    ``frame_key`` (slots keyed -1 count as distinct). ``copy`` is None when every frame is distinct (or
    there are no keys): then ``src`` is ``idx`` itself."""
    if frame_key is None or idx.numel() < 2:
        return idx, None
    keys = frame_key.reshape(-1)[idx]
    # slots without a key get unique negative ids, so they are never merged with each other
    keys = torch.where(keys >= 0, keys, -1 - torch.arange(keys.numel(), device=keys.device))
    uniq, copy = torch.unique(keys, return_inverse=True)
    if uniq.numel() == keys.numel():
        return idx, None
    first = torch.full((uniq.numel(),), keys.numel(), dtype=torch.long, device=keys.device)
    first.scatter_reduce_(0, copy, torch.arange(keys.numel(), device=keys.device), reduce="amin")
    return idx[first], copy


class MammothPolicy(nn.Module):
    """Multi-modal goal-masked generative navigation policy (also NoMaD/FlowNav/baselines by config)."""

    def __init__(
        self,
        modalities: list[str],
        encoders: Mapping[str, nn.Module],
        goal_encoder: nn.Module | None,
        fusion: nn.Module,
        head: nn.Module,
        codec: ActionCodec,
        embed_dim: int,
        context: int,
        horizon: int,
        ranking: str,
        router_ids: torch.Tensor,
        readout: bool = True,
        token_embed: bool = True,
        dedup_frames: bool = True,
        frozen: Sequence[str] = (),
    ) -> None:
        super().__init__()
        unknown = [m for m in modalities if m not in POLICY_MODALITIES]
        if unknown:
            raise ValueError(f"model.modalities has unknown modality {unknown}; allowed: {list(POLICY_MODALITIES)}")
        check_ranking(ranking, codec.heuristic)
        self.modalities = list(modalities)
        self.encoders = nn.ModuleDict({m: encoders[m] for m in modalities})
        self.goal_encoder = goal_encoder
        self.fusion, self.head, self.codec = fusion, head, codec
        self.embed_dim, self.context, self.horizon, self.ranking = embed_dim, context, horizon, ranking
        self.has_readout, self.token_embed = readout, token_embed
        self.dedup_frames = dedup_frames
        n_types = len(modalities) + 2  # + goal + readout
        self.type_embed = nn.Parameter(torch.randn(n_types, embed_dim) * 0.02) if token_embed else None
        self.time_embed = nn.Parameter(torch.randn(context, embed_dim) * 0.02) if token_embed else None
        self.readout = nn.Parameter(torch.randn(embed_dim) * 0.02) if readout else None
        self.distance_head = distance_mlp(embed_dim)
        self.register_buffer("router_ids", router_ids[: self.num_tokens], persistent=False)
        self.frozen = self._freeze(frozen)

    def _freeze(self, names: Sequence[str]) -> list[str]:
        """Fix the named parts (``goal_encoder``, ``encoders.lidar``, ...): no gradient, and BatchNorm
        statistics kept as they are: eval mode from the start, since Lightning's loops keep each module's own
        mode and never call ``train()`` on the whole model, and :meth:`train` leaves them in it."""
        for name in names:
            try:  # get_submodule raises AttributeError for a missing name and for an absent (None) part alike
                part = self.get_submodule(name)
            except AttributeError:
                parts = [n for n, _ in self.named_children() if n != "encoders"] + [f"encoders.{m}" for m in self.modalities]
                raise ValueError(f"model.frozen names {name!r}, which this policy does not have; parts: {parts}") from None
            part.requires_grad_(False).eval()
        return list(names)

    def train(self, mode: bool = True) -> "MammothPolicy":
        super().train(mode)
        for name in self.frozen:
            self.get_submodule(name).eval()
        return self

    def _ref(self) -> torch.Tensor:
        """A parameter giving the dtype and device new token tensors take."""
        return self.distance_head[0].weight

    # ---------------------------------------------------------------------------------------- masks
    @property
    def num_tokens(self) -> int:
        return len(self.modalities) * self.context + 1 + int(self.has_readout)

    def subset_rows(self, subset: list[str] | tuple[str, ...]) -> torch.Tensor:
        """``[1, M, 1]`` bool: which modality rows of a keep mask ``[B, M, K]`` belong to ``subset``."""
        return torch.tensor([m in subset for m in self.modalities]).view(1, -1, 1)

    def availability(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Data-side availability ``[B, M_policy, K]`` for this policy's modalities.

        Depth (FlowNav's prior) has no row in ``available``: it is available where ``depth_available`` says
        so, everywhere when a ``depth`` tensor comes without that key, and nowhere when the batch has no
        depth at all (the depth tokens are then masked, never read as an all-zero image)."""
        avail = batch["available"]
        cols = []
        for m in self.modalities:
            if m == "depth":
                if "depth_available" in batch:
                    cols.append(batch["depth_available"].to(torch.bool))
                elif "depth" in batch:
                    cols.append(torch.ones_like(avail[:, 0]))
                else:
                    cols.append(torch.zeros_like(avail[:, 0]))
            else:
                cols.append(avail[:, MODALITIES.index(m)])
        return torch.stack(cols, dim=1)

    # ---------------------------------------------------------------------------------------- encode
    def encode_frames(self, m: str, batch: Mapping[str, torch.Tensor], keep: torch.Tensor) -> torch.Tensor:
        """Encode the kept frames of modality ``m``; ``keep [B, K]`` -> tokens ``[B, K, D]`` (zeros elsewhere).

        Frames are encoded independently of each other, which is what lets the runtime cache them, and a
        frame kept in several context slots (equal ``frame_key``) only once.
        """
        b, k = keep.shape
        idx = keep.reshape(-1).nonzero(as_tuple=True)[0]
        out = self._ref().new_zeros(b * k, self.embed_dim)
        src, copy = distinct_frames(batch.get("frame_key") if self.dedup_frames else None, idx)
        enc = self.encoders[m]
        if m in IMAGE_MODALITIES:
            enc_out = enc(batch[m].flatten(0, 1)[src])
        elif m == "velocity":
            enc_out = enc(batch["velocity"].reshape(b * k, -1)[src])
        elif m == "lidar":
            remap = torch.full((b * k,), -1, dtype=torch.long, device=keep.device)
            remap[src] = torch.arange(src.numel(), device=keep.device)
            point_frame = remap[batch["lidar_frame"]]
            sel = point_frame >= 0
            enc_out = enc(batch["lidar_points"][sel], point_frame[sel], src.numel())
        else:  # pragma: no cover - guarded in __init__
            raise KeyError(m)
        enc_out = enc_out.to(out.dtype)
        out[idx] = enc_out if copy is None else enc_out[copy]
        return out.view(b, k, self.embed_dim)

    def encode_goal(
        self, current_rgb: torch.Tensor, goal_rgb: torch.Tensor, current_keep: torch.Tensor, goal_keep: torch.Tensor
    ) -> torch.Tensor:
        """NoMaD-style goal token from the current RGB frame stacked with the goal image -> ``[B, D]``.

        A masked current frame is zeroed so that it cannot leak in through the goal encoder.
        """
        goal_tok = self._ref().new_zeros(goal_rgb.shape[0], self.embed_dim)
        idx = goal_keep.nonzero(as_tuple=True)[0]
        if self.goal_encoder is not None and idx.numel():
            current = current_rgb * current_keep.view(-1, 1, 1, 1).to(current_rgb.dtype)
            stacked = torch.cat([current, goal_rgb], dim=1)[idx]
            goal_tok[idx] = self.goal_encoder(stacked).to(goal_tok.dtype)
        return goal_tok

    def assemble(
        self, frame_tokens: list[torch.Tensor], goal_tok: torch.Tensor, keep: torch.Tensor, goal_keep: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Add type/time embeddings, append goal and readout tokens -> ``(tokens [B, S, D], valid [B, S])``."""
        b = keep.shape[0]
        n = len(self.modalities)
        if self.type_embed is not None:
            parts = [tok + self.type_embed[i] + self.time_embed for i, tok in enumerate(frame_tokens)]
            parts.append((goal_tok + self.type_embed[n]).unsqueeze(1))
        else:
            parts = [*frame_tokens, goal_tok.unsqueeze(1)]
        valid = [keep[:, i] for i in range(n)]
        valid.append(goal_keep.unsqueeze(1))
        if self.readout is not None:
            ro = self.readout + self.type_embed[n + 1] if self.type_embed is not None else self.readout
            parts.append(ro.expand(b, 1, -1))
            valid.append(torch.ones(b, 1, dtype=torch.bool, device=keep.device))
        return torch.cat(parts, dim=1), torch.cat(valid, dim=1)

    def effective_goal_keep(self, batch: Mapping[str, torch.Tensor], goal_keep: torch.Tensor) -> torch.Tensor:
        """The goal token takes part only if requested, available, and the policy has a goal encoder."""
        if self.goal_encoder is None:
            return torch.zeros_like(goal_keep)
        return goal_keep & batch["goal_available"]

    def encode_all_frames(self, batch: Mapping[str, torch.Tensor], keep: torch.Tensor) -> list[torch.Tensor]:
        """Frame tokens ``[B, K, D]`` of every modality for the keep mask ``[B, M, K]``."""
        return [self.encode_frames(m, batch, keep[:, i]) for i, m in enumerate(self.modalities)]

    def _with_goal(self, batch: Mapping[str, torch.Tensor], frame_tokens: list[torch.Tensor], keep: torch.Tensor,
                   goal_keep: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        goal_keep = self.effective_goal_keep(batch, goal_keep)
        if "rgb" in self.modalities:
            current_keep = keep[:, self.modalities.index("rgb"), -1]
        else:
            current_keep = torch.ones_like(goal_keep)
        goal_tok = self.encode_goal(batch["rgb"][:, -1], batch["goal_rgb"], current_keep, goal_keep)
        return self.assemble(frame_tokens, goal_tok, keep, goal_keep)

    def condition(self, batch: Mapping[str, torch.Tensor], keep: torch.Tensor, goal_keep: torch.Tensor) -> FusionOutput:
        """Fused context ``[B, D]`` (and MoE statistics) for the given keep masks."""
        return self.fuse(batch, self.encode_all_frames(batch, keep), keep, goal_keep)

    def fuse(self, batch: Mapping[str, torch.Tensor], frame_tokens: list[torch.Tensor], keep: torch.Tensor,
             goal_keep: torch.Tensor) -> FusionOutput:
        """Fuse already encoded ``frame_tokens`` (:meth:`encode_all_frames`) under ``keep [B, M, K]``, which
        may keep fewer frames than were encoded: a frame's token does not depend on the others, so a subset
        of sensors is fused without encoding anything again."""
        return self.fusion(*self._with_goal(batch, frame_tokens, keep, goal_keep), self.router_ids)

    # ---------------------------------------------------------------------------------------- heads
    def rank(self, waypoints: torch.Tensor, costs: torch.Tensor | None) -> torch.Tensor:
        """Index ``[B]`` of the chosen candidate under ``model.ranking`` (:func:`mammoth.models.ranking.choose`)."""
        return choose(self.ranking, waypoints, costs)

    @torch.no_grad()
    def predict(
        self,
        batch: Mapping[str, torch.Tensor],
        keep: torch.Tensor,
        goal_keep: torch.Tensor,
        num_samples: int = 8,
        noise: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        action_scale: torch.Tensor | None = None,
    ) -> Prediction:
        """Sample ``num_samples`` trajectories per observation, rank them and predict the goal distance.

        Trajectories are decoded with the checkpoint's platform step scale (``codec.step_m``), or with
        ``action_scale [B]`` (each sample's own platform, as validation on a multi-platform mix does)."""
        fused = self.condition(batch, keep, goal_keep)
        return self.predict_from_context(fused, num_samples, noise, generator, action_scale)

    def predict_from_context(self, fused: FusionOutput, num_samples: int, noise=None, generator=None,
                             action_scale: torch.Tensor | None = None) -> Prediction:
        z = self.head.sample(fused.context, num_samples, noise=noise, generator=generator)
        waypoints, costs = self.codec.decode(z, action_scale)
        b = z.shape[0]
        chosen_index = self.rank(waypoints, costs)
        chosen = waypoints[torch.arange(b, device=z.device), chosen_index]
        distance = self.distance_head(fused.context).squeeze(-1)
        return Prediction(waypoints, costs, chosen_index, chosen, distance, fused.expert_counts)
