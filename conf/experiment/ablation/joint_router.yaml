# @package _global_
# Table IV "Joint router": one router for every token.
defaults:
  - override /router: joint
experiment_name: ablation_joint_router
