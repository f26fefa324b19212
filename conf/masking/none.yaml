# @package model.masking
# No modality dropout (NoMaD/FlowNav); goal masking stays, it is what gives exploration mode.
mode: independent          # see conf/masking/paper.yaml (no joint group here: the two modes agree)
joint_modalities: []
joint_p: 0.0
allow_all: false
independent: {}
goal_p: 0.5
