"""EfficientNet-B0 image encoders (RGB, thermal, depth and the NoMaD-style goal encoder)."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn
from torchvision.models import efficientnet_b0

# ImageNet statistics: the convention EfficientNet-B0 was pretrained with; harmless when training from scratch.
_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


#: format tag of a goal encoder fitted by ``mammoth.training.goal_warm_start`` (the whole encoder's state)
GOAL_WARM_START_FORMAT = "mammoth-goal-warm-start-1"


class PretrainedWeightsError(FileNotFoundError):
    """The local pretrained-weights file is missing or does not fit EfficientNet-B0."""


def _load_local_weights(net: nn.Module, path: str | Path) -> None:
    """Load torchvision EfficientNet-B0 weights from a local file (no hub download happens here)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise PretrainedWeightsError(
            f"pretrained weights file {path} does not exist; download torchvision's "
            "efficientnet_b0 state dict once on a machine with internet and point `pretrained_path` at it"
        )
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    features = {k[len("features."):]: v for k, v in state.items() if k.startswith("features.")}
    if not features:
        raise PretrainedWeightsError(f"{path} holds no 'features.*' tensors: not an EfficientNet-B0 state dict")
    first = "0.0.weight"
    target = net.features.state_dict()[first]
    if first in features and features[first].shape[1] != target.shape[1]:
        # Adapt the stem to a different channel count: average over the pretrained RGB filters and tile.
        w = features[first].mean(dim=1, keepdim=True)
        features[first] = w.repeat(1, target.shape[1], 1, 1) * (3.0 / target.shape[1])
    missing, unexpected = net.features.load_state_dict(features, strict=False)
    if missing or unexpected:
        raise PretrainedWeightsError(f"{path} does not fit EfficientNet-B0: missing {missing[:3]}, unexpected {unexpected[:3]}")


def _fitted_encoder_state(path: str | Path) -> dict | None:
    """The blob of a goal encoder fitted by the goal warm start, or None for any other weights file."""
    path = Path(path).expanduser()
    if not path.is_file():
        return None  # _load_local_weights names the missing file
    blob = torch.load(path, map_location="cpu", weights_only=True)
    return blob if isinstance(blob, dict) and blob.get("format") == GOAL_WARM_START_FORMAT else None


class EfficientNetEncoder(nn.Module):
    """EfficientNet-B0 features -> global average pool -> linear projection to one ``embed_dim`` token.

    Args:
        in_channels: 3 for RGB, 1 for thermal/depth, 6 for the goal encoder (current frame stacked with goal).
        embed_dim: token size (256 in the paper).
        pretrained_path: optional local torchvision EfficientNet-B0 state dict (the "Pretrained" ablation), or
            a whole encoder fitted by ``mammoth.training.goal_warm_start`` (its own format, loaded as is).
        image_size: the side images are resized to when they arrive at another size (96 in the paper).
        channels_last: run the convolutions in NHWC memory layout (``model.channels_last``): the same function
            to float32 rounding, faster on CPU (``make bench``: the training rows' ``_contiguous`` variants).
    """

    def __init__(
        self,
        in_channels: int = 3,
        embed_dim: int = 256,
        pretrained_path: str | None = None,
        image_size: int = 96,
        channels_last: bool = False,
    ) -> None:
        super().__init__()
        net = efficientnet_b0(weights=None)
        if in_channels != 3:
            stem = net.features[0][0]
            net.features[0][0] = nn.Conv2d(
                in_channels, stem.out_channels, stem.kernel_size, stem.stride, stem.padding, bias=False
            )
        fitted = _fitted_encoder_state(pretrained_path) if pretrained_path else None
        if pretrained_path and fitted is None:
            _load_local_weights(net, pretrained_path)
        self.features = net.features
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.proj = nn.Linear(1280, embed_dim)
        self.in_channels = in_channels
        self.image_size = image_size
        reps = (in_channels + 2) // 3
        mean = torch.tensor(_IMAGENET_MEAN * reps)[:in_channels] if in_channels != 1 else torch.tensor([0.5])
        std = torch.tensor(_IMAGENET_STD * reps)[:in_channels] if in_channels != 1 else torch.tensor([0.25])
        self.register_buffer("mean", mean.view(1, -1, 1, 1), persistent=False)
        self.register_buffer("std", std.view(1, -1, 1, 1), persistent=False)
        if fitted is not None:
            self._load_fitted(pretrained_path, fitted)
        self.channels_last = bool(channels_last)
        if self.channels_last:  # loading weights later copies into these strides, so the layout stays
            self.features.to(memory_format=torch.channels_last)

    def _load_fitted(self, path: str | Path, blob: dict) -> None:
        """Load a whole fitted encoder (stem, features, projection); one of another shape is refused by name."""
        theirs = (int(blob.get("in_channels", -1)), int(blob.get("embed_dim", -1)))
        if theirs != (self.in_channels, self.proj.out_features):
            raise PretrainedWeightsError(f"{path}: a fitted encoder of {theirs[0]} channels and {theirs[1]}-d tokens, "
                                         f"not {self.in_channels} and {self.proj.out_features}")
        self.load_state_dict(blob["state_dict"])

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Encode ``[N, C, H, W]`` uint8 (or float in [0, 1]) images into ``[N, embed_dim]`` tokens."""
        if images.shape[0] == 0:
            return images.new_zeros((0, self.proj.out_features), dtype=self.proj.weight.dtype)
        x = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
        if x.shape[-1] != self.image_size or x.shape[-2] != self.image_size:
            x = nn.functional.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False)
        x = (x - self.mean) / self.std
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.proj(self.pool(self.features(x)).flatten(1))
