# @package model.encoders.thermal
# Pretrained ImageNet stem averaged over RGB to one channel.
_target_: mammoth.models.encoders.image.EfficientNetEncoder
in_channels: 1
embed_dim: ${model.embed_dim}
image_size: 96
channels_last: ${model.channels_last}   # NHWC convolutions: same maths, faster on CPU
pretrained_path: ${oc.env:MAMMOTH_EFFICIENTNET_WEIGHTS,${paths.root_dir}/weights/efficientnet_b0.pth}
