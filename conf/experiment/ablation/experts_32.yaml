# @package _global_
# Table IV "Experts = 32".
experiment_name: ablation_experts_32
model:
  fusion:
    num_experts: 32
