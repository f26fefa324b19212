# @package _global_
# FlowNav (Table I): NoMaD + a depth-prior token + conditional flow matching, RGB only.
# Data: as nomad, GNM-format data only (the released FlowNav was trained on the GNM datasets): the stand-in corpus.
# Depth: FlowNav computes its prior from the RGB with a depth network; the simulator rows use the simulator's depth
# camera registered to the RGB camera instead, on the robot data (flownav_ft) and here alike. The GNM format has
# no depth, so the stand-in corpus exports that camera as an extension (depth/<i>.png per trajectory; data.prepare.
# depth follows data.include_depth); real GNM imports (data=gnm) have none, and training refuses them.
defaults:
  - override /fusion: transformer
  - override /heuristic: "off"
  - override /masking: none
  - override /head: flow_matching
  - override /data: gnm_standin   # GNM-format data only (the -FT row fine-tunes on the robot data)
experiment_name: flownav
model:
  modalities: [rgb, depth]
trainer:
  max_epochs: 30            # paper: baselines trained 30 epochs from scratch
data:
  include_depth: true       # the depth key; every dataset must store depth (training refuses one without)
