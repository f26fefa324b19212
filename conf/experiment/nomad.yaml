# @package _global_
# NoMaD (Table I): RGB only, dense transformer, DDPM over (x, y), no modality dropout.
defaults:
  - override /fusion: transformer
  - override /heuristic: "off"
  - override /masking: none
experiment_name: nomad
model:
  modalities: [rgb]
trainer:
  max_epochs: 30            # paper: baselines trained 30 epochs from scratch
