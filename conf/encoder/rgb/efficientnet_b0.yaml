# @package model.encoders.rgb
# EfficientNet-B0 trained from scratch at 96x96 (paper default).
_target_: mammoth.models.encoders.image.EfficientNetEncoder
in_channels: 3
embed_dim: ${model.embed_dim}
image_size: 96
channels_last: ${model.channels_last}   # NHWC convolutions: same maths, faster on CPU
pretrained_path: null
