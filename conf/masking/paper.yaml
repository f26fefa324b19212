# @package model.masking
# Implementation Details: RGB, LiDAR and velocity masked with p=0.5 spread equally over their masking
# combinations (the one dropping all three excluded); thermal independently with p=0.2; goal with p=0.5.
joint_modalities: [rgb, lidar, velocity]
joint_p: 0.5
allow_all: false
independent: {thermal: 0.2}
goal_p: 0.5
