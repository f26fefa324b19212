# @package _global_
# FlowNav-FT (Table I): FlowNav fine-tuned from a checkpoint for 5 epochs.
defaults:
  - flownav
experiment_name: flownav_ft
init_from: ???
trainer:
  max_epochs: 5
