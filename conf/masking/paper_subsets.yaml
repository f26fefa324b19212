# @package model.masking
# The other reading of Implementation Details (mammoth's default before issue 14): with p = 0.5 one of the
# non-empty subsets of {RGB, LiDAR, velocity} is dropped, each equally likely, the subset of all three excluded
# (allow_all: false), so each modality is dropped 25% of the time; thermal independently with p = 0.2; goal 0.5.
mode: subsets
joint_modalities: [rgb, lidar, velocity]
joint_p: 0.5
allow_all: false
independent: {thermal: 0.2}
goal_p: 0.5
