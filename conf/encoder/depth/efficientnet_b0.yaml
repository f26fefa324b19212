# @package model.encoders.depth
# FlowNav's depth-prior token (used only when `depth` is in model.modalities).
_target_: mammoth.models.encoders.image.EfficientNetEncoder
in_channels: 1
embed_dim: ${model.embed_dim}
image_size: 96
channels_last: ${model.channels_last}   # NHWC convolutions: same maths, faster on CPU
pretrained_path: null
