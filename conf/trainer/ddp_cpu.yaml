# DDP over CPU processes (gloo): `trainer=ddp_cpu trainer.devices=2`. Same code path as trainer=ddp on GPUs;
# tests/framework/test_ddp.py checks it trains, checkpoints, resumes and matches a 1-process run.
defaults:
  - cpu
  - _self_
accelerator: cpu
devices: 2
strategy: ddp_find_unused_parameters_true  # unchosen experts, unavailable modalities and the dropped goal get no
                                           # gradient in a step: plain ddp would fail waiting for them
precision: 32-true
sync_batchnorm: false        # torch's SyncBatchNorm is GPU-only: BatchNorm statistics are per rank here
