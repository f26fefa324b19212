# @package _global_
# NoMaD-FT (Table I): NoMaD fine-tuned from a checkpoint for 5 epochs (paper: 30 from scratch + 5).
defaults:
  - nomad
experiment_name: nomad_ft
init_from: ???              # a mammoth checkpoint of the nomad experiment (e.g. its last.ckpt)
trainer:
  max_epochs: 5
