# @package model.encoders.lidar
# PointPillars on 4-channel points (Implementation Details): 0.32 x 0.32 x 4.0 m voxels, 80 x 112 grid.
_target_: mammoth.models.encoders.pointpillars.PointPillarsEncoder
embed_dim: ${model.embed_dim}
voxel_size: [0.32, 0.32, 4.0]
x_range: [0.0, 25.6]
y_range: [-17.92, 17.92]
z_range: [-2.0, 2.0]
pillar_channels: 64
backbone_channels: [64, 128, 256]
# Training-time pillar net: "folded" (BatchNorm statistics from the decorated points' covariance, winners-only
# backward of the per-pillar max; same function and gradients to float32 rounding, ~2x faster pillars) or
# "decorated" (Lang et al.'s net as written, the reference the tests compare against).
train_pillars: folded
# "This produces a BEV feature map that is subsequently distilled into a vector representation" (the paper
# does not say how). spatial: a 1x1 convolution to pool_channels, then the 14 x 10 map flattened into the
# 256-d projection, so the token keeps where each obstacle lies; global: max and mean over the grid (this
# project's choice before issue 12), translation-invariant, so left and right obstacles give nearly the same
# token unless the pillar net encodes the side itself.
pool: spatial
pool_channels: 32
channels_last: ${model.channels_last}   # NHWC BEV CNN: same maths, faster on CPU
# Optional warm start of this encoder: a scan readout of it (`mammoth-scan-ceiling DATASET --net pointpillars
# --save-model FILE.pt`, the encoder trained on single scans to the same labels) or a state dict of it.
pretrained_path: null
