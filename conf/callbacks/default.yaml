# ResumeState must run before AtomicLastCheckpoint so the saved batch count includes the current batch.
checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "best-{epoch:02d}"
  monitor: val/ade
  mode: min
  save_top_k: 1
  save_last: false         # last.ckpt is written atomically by `last` below
resume:
  _target_: mammoth.training.resume.ResumeState
last:
  _target_: mammoth.training.resume.AtomicLastCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  every_n_train_steps: 50
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
expert_load:
  _target_: mammoth.training.callbacks.ExpertLoadWriter
  path: ${paths.output_dir}/expert_load.json
