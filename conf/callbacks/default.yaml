checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "best-{epoch:02d}"
  monitor: val/ade
  mode: min
  save_top_k: 1
  save_last: true
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
expert_load:
  _target_: mammoth.training.callbacks.ExpertLoadWriter
  path: ${paths.output_dir}/expert_load.json
