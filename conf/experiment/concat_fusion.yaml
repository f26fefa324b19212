# @package _global_
# Concat-fusion (Table I): the MoE backbone swapped for concatenation + MLP.
defaults:
  - override /fusion: concat
experiment_name: concat_fusion
