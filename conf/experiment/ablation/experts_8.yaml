# @package _global_
# Table IV "Experts = 8".
experiment_name: ablation_experts_8
model:
  fusion:
    num_experts: 8
