# @package model.encoders.rgb
# NoMaD's observation encoder: EfficientNet-B0 (efficientnet_pytorch layout, TF "same" padding) with every
# BatchNorm replaced by GroupNorm (16 channels per group), classifier dropout 0.2, linear 1280 -> token.
_target_: mammoth.models.nomad.NoMaDEfficientNet
in_channels: 3
embed_dim: ${model.embed_dim}
image_size: 96
dropout: 0.2
drop_connect: 0.2
