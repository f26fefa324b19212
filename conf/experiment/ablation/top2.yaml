# @package _global_
# Table IV "Top-2".
experiment_name: ablation_top2
model:
  fusion:
    top_k: 2
