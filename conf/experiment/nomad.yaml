# @package _global_
# NoMaD (Table I) as its authors built it (visualnav-transformer, config nomad.yaml): RGB only; GroupNorm
# EfficientNet-B0 observation and goal encoders; 4-layer transformer over 4 context tokens + the goal token with
# a sinusoidal position encoding and no readout token; 1-D U-Net with kernel 3 and a bias-only FiLM
# (cond_predict_scale=False); DDPM over (x, y), T = 10; no modality dropout, goal masked with p = 0.5.
# init_from= also takes the authors' own checkpoint format (their NoMaD state dict, e.g. the released nomad.pth).
# Data: GNM-format data only, as the released model was trained on the GNM datasets. Here that is the project's
# stand-in corpus (data=gnm_standin: simulator driving in worlds the robot data and the evaluation never use, RGB
# only, cost unknown); `data=gnm` trains on real GNM datasets imported with `mammoth-data import-gnm` instead.
# This run stands in for the released weights that nomad_ft fine-tunes.
defaults:
  - override /data: gnm_standin   # GNM-format data only (the -FT row fine-tunes on the robot data)
  - override /fusion: nomad
  - override /encoder/rgb: nomad_efficientnet
  - override /encoder/goal: nomad_vint
  - override /heuristic: "off"
  - override /masking: none
experiment_name: nomad
model:
  modalities: [rgb]
  head:
    kernel_size: 3            # diffusion_policy's ConditionalUnet1D default, which NoMaD does not override
    cond_predict_scale: false
trainer:
  max_epochs: 30            # paper: baselines trained 30 epochs from scratch
