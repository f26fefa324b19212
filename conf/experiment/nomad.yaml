# @package _global_
# NoMaD (Table I) as its authors built it (visualnav-transformer, config nomad.yaml): RGB only; GroupNorm
# EfficientNet-B0 observation and goal encoders; 4-layer transformer over 4 context tokens + the goal token with
# a sinusoidal position encoding and no readout token; 1-D U-Net with kernel 3 and a bias-only FiLM
# (cond_predict_scale=False); DDPM over (x, y), T = 10; no modality dropout, goal masked with p = 0.5.
# init_from= also takes the authors' own checkpoint format (their NoMaD state dict, e.g. the released nomad.pth).
defaults:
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
