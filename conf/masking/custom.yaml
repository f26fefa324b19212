# @package model.masking
# Independent per-modality drop probabilities; edit or override, e.g. model.masking.independent.lidar=0.3
mode: independent          # see conf/masking/paper.yaml (no joint group here: the two modes agree)
joint_modalities: []
joint_p: 0.0
allow_all: false
independent: {rgb: 0.3, thermal: 0.2, lidar: 0.3, velocity: 0.3}
goal_p: 0.5
