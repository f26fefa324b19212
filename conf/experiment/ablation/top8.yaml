# @package _global_
# Table IV "Top-8".
experiment_name: ablation_top8
model:
  fusion:
    top_k: 8
