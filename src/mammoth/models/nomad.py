"""NoMaD (Sridhar et al., 2024) as its authors built it, as parts of a :class:`~mammoth.models.policy.MammothPolicy`.

``experiment=nomad`` assembles the authors' architecture from these parts (written for mammoth from the
published design, not copied):

* :class:`NoMaDEfficientNet`: EfficientNet-B0 in the layout of the ``efficientnet_pytorch`` package NoMaD
  uses (TensorFlow "same" padding, swish, squeeze-excitation, drop-connect), every BatchNorm replaced by a
  GroupNorm of 16 channels per group, global average pool, dropout 0.2 (the classifier's, kept in training)
  and a linear projection 1280 -> 256: the observation encoder (3 channels) and the goal encoder (current
  frame stacked with the goal image, 6 channels).
* :class:`NoMaDFusion`: the context tokens and the goal token, in that order, plus a fixed sinusoidal position
  encoding, 4 pre-norm transformer encoder layers (4 heads, GELU, feed-forward 4x, dropout 0.1, no final
  norm), the goal token masked as a key in exploration mode, mean over the tokens that take part. No
  readout token and no learned type/time embeddings.
* the 1-D U-Net with kernel 3 and a bias-only FiLM (``cond_predict_scale=False``) and the 3-layer distance
  MLP are mammoth's own :class:`~mammoth.models.heads.unet1d.ConditionalUnet1D` and ``distance_head``.

:func:`nomad_to_policy_state` converts the authors' checkpoint format (the state dict of their
``NoMaD(vision_encoder, noise_pred_net, dist_pred_net)``) into this policy's keys; ``init_from=`` accepts such
a file. ``tests/framework/test_nomad_reference.py`` checks equal outputs against the authors' code.

Inputs: mammoth feeds uint8 frames; NoMaD's data pipeline feeds ImageNet-normalised floats. The encoder
applies that normalisation itself, so the same pixels give the same features.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Mapping

import torch
from torch import nn
from torch.nn import functional as F

from mammoth.models.fusion.transformer import FusionOutput

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)

#: EfficientNet-B0 stages: (expansion, kernel, stride, in channels, out channels, repeats).
B0_STAGES: tuple[tuple[int, int, int, int, int, int], ...] = (
    (1, 3, 1, 32, 16, 1),
    (6, 3, 2, 16, 24, 2),
    (6, 5, 2, 24, 40, 2),
    (6, 3, 2, 40, 80, 3),
    (6, 5, 1, 80, 112, 3),
    (6, 5, 2, 112, 192, 4),
    (6, 3, 1, 192, 320, 1),
)


def _group_norm(channels: int, per_group: int = 16) -> nn.GroupNorm:
    """NoMaD's BatchNorm replacement: ``channels // 16`` groups."""
    return nn.GroupNorm(max(1, channels // per_group), channels)


class SameConv2d(nn.Conv2d):
    """Conv2d with TensorFlow "same" padding (extra row/column at the bottom/right when the total is odd).

    For a 96x96 input every stride-2 layer sees an even size, where this equals ``efficientnet_pytorch``'s
    padding precomputed for 224 px (total ``k - 2`` at stride 2, ``k - 1`` at stride 1).
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pads = []
        for size, k, s in ((x.shape[-1], self.kernel_size[1], self.stride[1]), (x.shape[-2], self.kernel_size[0], self.stride[0])):
            total = max((math.ceil(size / s) - 1) * s + k - size, 0)
            pads += [total // 2, total - total // 2]
        if any(pads):
            x = F.pad(x, pads)
        return F.conv2d(x, self.weight, self.bias, self.stride, 0, self.dilation, self.groups)


class MBConv(nn.Module):
    """Mobile inverted bottleneck with squeeze-excitation (GroupNorm variant) and drop-connect on the skip."""

    def __init__(self, expand: int, kernel: int, stride: int, c_in: int, c_out: int, drop_rate: float) -> None:
        super().__init__()
        mid = c_in * expand
        self.expand = SameConv2d(c_in, mid, 1, bias=False) if expand != 1 else None
        self.expand_norm = _group_norm(mid) if expand != 1 else None
        self.depthwise = SameConv2d(mid, mid, kernel, stride=stride, groups=mid, bias=False)
        self.depthwise_norm = _group_norm(mid)
        squeezed = max(1, int(c_in * 0.25))
        self.se_reduce = nn.Conv2d(mid, squeezed, 1)
        self.se_expand = nn.Conv2d(squeezed, mid, 1)
        self.project = SameConv2d(mid, c_out, 1, bias=False)
        self.project_norm = _group_norm(c_out)
        self.residual = stride == 1 and c_in == c_out
        self.drop_rate = drop_rate

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = x
        if self.expand is not None:
            h = F.silu(self.expand_norm(self.expand(h)))
        h = F.silu(self.depthwise_norm(self.depthwise(h)))
        s = self.se_expand(F.silu(self.se_reduce(F.adaptive_avg_pool2d(h, 1))))
        h = self.project_norm(self.project(torch.sigmoid(s) * h))
        if not self.residual:
            return h
        if self.training and self.drop_rate > 0:
            # drop the whole branch per sample, rescaled to keep the expectation
            keep = 1.0 - self.drop_rate
            h = h * torch.floor(keep + torch.rand(h.shape[0], 1, 1, 1, dtype=h.dtype, device=h.device)) / keep
        return h + x


class NoMaDEfficientNet(nn.Module):
    """NoMaD's image encoder: GroupNorm EfficientNet-B0 -> average pool -> dropout -> linear to ``embed_dim``.

    Args:
        in_channels: 3 (observation encoder) or 6 (goal encoder: current frame stacked with the goal image).
        embed_dim: token size (NoMaD's ``encoding_size``, 256).
        image_size: frames of another size are resized to it (NoMaD: 96).
        dropout: the dropout before the projection (EfficientNet-B0's classifier dropout, 0.2).
        drop_connect: the largest drop-connect rate, reached linearly over the 16 blocks (0.2).
    """

    def __init__(self, in_channels: int = 3, embed_dim: int = 256, image_size: int = 96, dropout: float = 0.2,
                 drop_connect: float = 0.2) -> None:
        super().__init__()
        self.in_channels, self.image_size = in_channels, image_size
        self.stem = SameConv2d(in_channels, 32, 3, stride=2, bias=False)
        self.stem_norm = _group_norm(32)
        specs = [(e, k, s if r == 0 else 1, ci if r == 0 else co, co)
                 for e, k, s, ci, co, n in B0_STAGES for r in range(n)]
        self.blocks = nn.ModuleList(
            [MBConv(*spec, drop_rate=drop_connect * i / len(specs)) for i, spec in enumerate(specs)]
        )
        self.head_conv = SameConv2d(320, 1280, 1, bias=False)
        self.head_norm = _group_norm(1280)
        self.dropout = nn.Dropout(dropout)
        self.proj = nn.Linear(1280, embed_dim)
        reps = (in_channels + 2) // 3
        self.register_buffer("mean", torch.tensor(_IMAGENET_MEAN * reps)[:in_channels].view(1, -1, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_IMAGENET_STD * reps)[:in_channels].view(1, -1, 1, 1), persistent=False)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised images ``[N, C, H, W]`` -> pooled features ``[N, 1280]``."""
        h = F.silu(self.stem_norm(self.stem(x)))
        for block in self.blocks:
            h = block(h)
        h = F.silu(self.head_norm(self.head_conv(h)))
        return F.adaptive_avg_pool2d(h, 1).flatten(1)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """``[N, C, H, W]`` uint8 (or float in [0, 1]) frames -> ``[N, embed_dim]`` tokens."""
        if images.shape[0] == 0:
            return images.new_zeros((0, self.proj.out_features), dtype=self.proj.weight.dtype)
        x = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
        if x.shape[-1] != self.image_size or x.shape[-2] != self.image_size:
            x = F.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False)
        return self.proj(self.dropout(self.features((x - self.mean) / self.std)))


def sinusoidal_positions(length: int, dim: int) -> torch.Tensor:
    """``[length, dim]`` transformer position encoding: sin on even, cos on odd channels."""
    pos = torch.arange(length, dtype=torch.float32).unsqueeze(1)
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    table = torch.zeros(length, dim)
    table[:, 0::2] = torch.sin(pos * freq)
    table[:, 1::2] = torch.cos(pos * freq)
    return table


class NoMaDFusion(nn.Module):
    """NoMaD's observation/goal transformer over the policy's tokens (context frames, then the goal token).

    Args:
        dim: token size (256).
        num_tokens: tokens per sample (context + goal: 5 for NoMaD's context of 4 frames).
        depth, heads, hidden, dropout: 4 layers, 4 heads, feed-forward 1024, dropout 0.1 (NoMaD's).
    """

    def __init__(self, dim: int, num_tokens: int, depth: int = 4, heads: int = 4, hidden: int = 1024,
                 dropout: float = 0.1) -> None:
        super().__init__()
        self.register_buffer("positions", sinusoidal_positions(num_tokens, dim), persistent=False)
        layer = nn.TransformerEncoderLayer(dim, heads, hidden, dropout, activation="gelu", batch_first=True,
                                           norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False)
        self.uses_moe = False

    def forward(self, tokens: torch.Tensor, valid: torch.Tensor, router_ids: torch.Tensor | None = None) -> FusionOutput:
        """``tokens [B, S, D]``, ``valid [B, S]`` -> mean of the encoded valid tokens ``[B, D]``."""
        # A row with no valid token at all would make attention NaN: let it attend everywhere, then pool nothing.
        any_valid = valid.any(dim=1, keepdim=True)
        attend = valid | ~any_valid
        x = self.encoder(tokens + self.positions[: tokens.shape[1]], src_key_padding_mask=~attend)
        w = valid.unsqueeze(-1).to(x.dtype)
        context = (x * w).sum(1) / w.sum(1).clamp_min(1.0)
        return FusionOutput(context, tokens.new_zeros(()), None)


# ------------------------------------------------------------------------------------------ checkpoints
_EFFNET_RULES = (
    (r"_conv_stem\.", "stem."), (r"_bn0\.", "stem_norm."), (r"_conv_head\.", "head_conv."), (r"_bn1\.", "head_norm."),
)
_BLOCK_RULES = (
    ("_expand_conv", "expand"), ("_bn0", "expand_norm"), ("_depthwise_conv", "depthwise"), ("_bn1", "depthwise_norm"),
    ("_se_reduce", "se_reduce"), ("_se_expand", "se_expand"), ("_project_conv", "project"), ("_bn2", "project_norm"),
)
_UNET_RULES = (
    (r"^diffusion_step_encoder\.", "step_embed."),
    (r"^down_modules\.(\d+)\.2\.conv\.", r"down.\1.2."),
    (r"^up_modules\.(\d+)\.2\.conv\.", r"up.\1.2."),
    (r"^down_modules\.", "down."), (r"^up_modules\.", "up."), (r"^mid_modules\.", "mid."),
    (r"\.blocks\.0\.block\.", ".block1."), (r"\.blocks\.1\.block\.", ".block2."),
    (r"\.cond_encoder\.", ".film."), (r"\.residual_conv\.", ".skip."),
    (r"^final_conv\.0\.block\.", "final.0."), (r"^final_conv\.1\.", "final.1."),
)


class NoMaDCheckpointError(ValueError):
    """A file that is not (or does not fit) a NoMaD state dict."""


def _effnet_key(key: str) -> str | None:
    """An ``efficientnet_pytorch`` key -> :class:`NoMaDEfficientNet`'s; ``None`` for the unused classifier."""
    if key.startswith("_fc."):
        return None
    m = re.match(r"_blocks\.(\d+)\.(\w+)\.(.+)$", key)
    if m:
        names = dict(_BLOCK_RULES)
        if m.group(2) not in names:
            raise NoMaDCheckpointError(f"unknown EfficientNet block entry {key!r}")
        return f"blocks.{m.group(1)}.{names[m.group(2)]}.{m.group(3)}"
    for pattern, repl in _EFFNET_RULES:
        if re.match(pattern, key):
            return re.sub(pattern, repl, key, count=1)
    raise NoMaDCheckpointError(f"unknown EfficientNet entry {key!r}")


def is_nomad_state(state: Mapping[str, torch.Tensor]) -> bool:
    """Whether a state dict is in the authors' ``NoMaD(vision_encoder, noise_pred_net, dist_pred_net)`` format."""
    keys = [k[len("module."):] if k.startswith("module.") else k for k in state]
    return any(k.startswith("vision_encoder.") for k in keys) and any(k.startswith("noise_pred_net.") for k in keys)


def nomad_to_policy_state(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The authors' NoMaD state dict -> the state dict of ``experiment=nomad``'s policy.

    Dropped: the fixed position-encoding buffer, the template ``sa_layer`` their transformer was copied from and
    EfficientNet's ImageNet classifier (``_fc``), none of which their forward pass uses.
    Raises :class:`NoMaDCheckpointError` on an entry it cannot place.
    """
    out: dict[str, torch.Tensor] = {}
    for raw, value in state.items():
        key = raw[len("module."):] if raw.startswith("module.") else raw  # saved from DataParallel
        new: str | None
        if key.startswith("vision_encoder."):
            sub = key[len("vision_encoder."):]
            if sub.startswith("obs_encoder."):
                new = _effnet_key(sub[len("obs_encoder."):])
                new = None if new is None else "encoders.rgb." + new
            elif sub.startswith("goal_encoder."):
                new = _effnet_key(sub[len("goal_encoder."):])
                new = None if new is None else "goal_encoder." + new
            elif sub.startswith("compress_obs_enc."):
                new = "encoders.rgb.proj." + sub[len("compress_obs_enc."):]
            elif sub.startswith("compress_goal_enc."):
                new = "goal_encoder.proj." + sub[len("compress_goal_enc."):]
            elif sub.startswith("sa_encoder."):
                new = "fusion.encoder." + sub[len("sa_encoder."):]
            elif sub.startswith(("positional_encoding.", "sa_layer.")):
                new = None  # the fixed position table; the template layer nn.TransformerEncoder copied (unused)
            else:
                raise NoMaDCheckpointError(f"unknown vision-encoder entry {key!r}")
        elif key.startswith("noise_pred_net."):
            new = key[len("noise_pred_net."):]
            for pattern, repl in _UNET_RULES:
                new = re.sub(pattern, repl, new)
            new = "head.net." + new
        elif key.startswith("dist_pred_net.network."):
            new = "distance_head." + key[len("dist_pred_net.network."):]
        else:
            raise NoMaDCheckpointError(f"unknown NoMaD entry {key!r}")
        if new is not None:
            out[new] = value
    return out


def load_nomad_checkpoint(path: str | Path) -> dict[str, torch.Tensor]:
    """Read an authors' NoMaD checkpoint (e.g. their released ``nomad.pth``) -> policy state dict."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"NoMaD checkpoint {path} does not exist")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state and not is_nomad_state(state):
        state = state["state_dict"]
    if not isinstance(state, dict) or not is_nomad_state(state):
        raise NoMaDCheckpointError(f"{path} is not a NoMaD state dict (no 'vision_encoder.*' / 'noise_pred_net.*' keys)")
    return nomad_to_policy_state(state)
