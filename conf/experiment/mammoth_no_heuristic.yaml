# @package _global_
# MAMMOTH w/o heuristic (Table I): the diffusion head models (x, y) only.
defaults:
  - override /heuristic: "off"
experiment_name: mammoth_no_heuristic
