# @package _global_
# Modified-NoMaD (Table I): all modalities and the heuristic, dense transformer fusion.
defaults:
  - override /fusion: transformer
experiment_name: modified_nomad
