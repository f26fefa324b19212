# @package _global_
# NoMaD-FT (Table I): the GNM-trained NoMaD (paper: the authors' released weights; here the nomad row's checkpoint,
# trained on the GNM-format stand-in corpus, or the released nomad.pth when a user has it) fine-tuned for 5
# epochs on the robot data, the simulator's embedded dataset (paper: 30 epochs on GNM data + 5 on the robot's).
defaults:
  - nomad
  - override /data: sim         # the robot data (nomad trains on GNM-format data only)
experiment_name: nomad_ft
finetune: true             # needs init_from=path/to/the/nomad/checkpoint.ckpt (make table1 passes the nomad row's)
trainer:
  max_epochs: 5
