# @package model.masking
# Implementation Details: "RGB, 3D pointcloud and velocity are masked with p = 0.5 distributed in equal proportion
# across all masking combinations", thermal with p = 0.2, the goal with p = 0.5.
# Read literally (mode: independent): each of RGB, LiDAR and velocity is dropped with p = 0.5 on its own, which is
# exactly what makes all 8 combinations equally likely (1/8 each); a sample keeps at least one of the four
# modalities (when all three are dropped, thermal is spared: its rate becomes 0.2 - 0.2/8 = 0.175).
# Why this and not the other reading (masking=paper_subsets: p = 0.5 spread over the 6 proper subsets, each
# modality dropped 25% of the time): there "masked with p = 0.5" would not be any modality's drop rate.
mode: independent
joint_modalities: [rgb, lidar, velocity]
joint_p: 0.5
allow_all: false            # used by mode=subsets only
independent: {thermal: 0.2}
goal_p: 0.5
