# @package _global_
# FlowNav (Table I): NoMaD + a depth-prior token + conditional flow matching, RGB only.
defaults:
  - override /fusion: transformer
  - override /heuristic: "off"
  - override /masking: none
  - override /head: flow_matching
experiment_name: flownav
model:
  modalities: [rgb, depth]
trainer:
  max_epochs: 30            # paper: baselines trained 30 epochs from scratch
data:
  include_depth: true       # the depth key; every dataset must store depth (training refuses one without)
