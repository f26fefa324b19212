# @package model.masking
# No modality dropout (NoMaD/FlowNav); goal masking stays, it is what gives exploration mode.
joint_modalities: []
joint_p: 0.0
allow_all: false
independent: {}
goal_p: 0.5
