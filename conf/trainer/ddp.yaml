defaults:
  - cpu
  - _self_
accelerator: gpu
devices: -1
strategy: ddp_find_unused_parameters_true  # unchosen experts, unavailable modalities and the dropped goal get no
                                           # gradient in a step: plain ddp would fail waiting for them
precision: bf16-mixed
sync_batchnorm: true
