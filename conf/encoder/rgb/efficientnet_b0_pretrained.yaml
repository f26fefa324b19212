# @package model.encoders.rgb
# The "Pretrained" ablation (Table IV): torchvision ImageNet weights read from a LOCAL file (no download).
_target_: mammoth.models.encoders.image.EfficientNetEncoder
in_channels: 3
embed_dim: ${model.embed_dim}
image_size: 96
channels_last: ${model.channels_last}   # NHWC convolutions: same maths, faster on CPU
pretrained_path: ${oc.env:MAMMOTH_EFFICIENTNET_WEIGHTS,${paths.root_dir}/weights/efficientnet_b0.pth}
