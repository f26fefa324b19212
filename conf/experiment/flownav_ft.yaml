# @package _global_
# FlowNav-FT (Table I): FlowNav fine-tuned from a checkpoint for 5 epochs.
defaults:
  - flownav
experiment_name: flownav_ft
finetune: true             # needs init_from=path/to/a/nomad-or-flownav/checkpoint.ckpt
trainer:
  max_epochs: 5
