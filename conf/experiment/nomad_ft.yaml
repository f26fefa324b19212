# @package _global_
# NoMaD-FT (Table I): NoMaD fine-tuned from a checkpoint for 5 epochs (paper: 30 from scratch + 5).
defaults:
  - nomad
experiment_name: nomad_ft
finetune: true             # needs init_from=path/to/a/nomad-or-flownav/checkpoint.ckpt
trainer:
  max_epochs: 5
