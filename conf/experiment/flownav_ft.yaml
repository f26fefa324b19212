# @package _global_
# FlowNav-FT (Table I): the GNM-trained FlowNav (paper: the released weights; here the flownav row's checkpoint,
# trained on the GNM-format stand-in corpus) fine-tuned for 5 epochs on the robot data (the embedded dataset,
# whose depth camera gives the prior as in the flownav row).
defaults:
  - flownav
  - override /data: sim         # the robot data (flownav trains on GNM-format data only)
experiment_name: flownav_ft
finetune: true             # needs init_from=path/to/the/flownav/checkpoint.ckpt (make table1 passes the flownav row's)
trainer:
  max_epochs: 5
