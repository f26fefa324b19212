# @package _global_
# Table IV "Softmax gating".
defaults:
  - override /gating: softmax
experiment_name: ablation_softmax_gating
