# @package model.goal
# NoMaD's goal encoder: the current RGB frame stacked with the goal image (6 channels).
_target_: mammoth.models.encoders.image.EfficientNetEncoder
in_channels: 6
embed_dim: ${model.embed_dim}
image_size: 96
channels_last: ${model.channels_last}   # NHWC convolutions: same maths, faster on CPU
pretrained_path: null
