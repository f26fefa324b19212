# @package model.goal
# NoMaD's goal encoder: the GroupNorm EfficientNet-B0 of the observations on the current frame stacked with
# the goal image (6 channels).
_target_: mammoth.models.nomad.NoMaDEfficientNet
in_channels: 6
embed_dim: ${model.embed_dim}
image_size: 96
dropout: 0.2
drop_connect: 0.2
