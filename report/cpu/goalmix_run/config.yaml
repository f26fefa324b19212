experiment_name: mammoth
table: table1
seed: 0
deterministic: false
ckpt_path: null
init_from: null
finetune: false
finetune_share: 0.1667
validate_only: false
preemption_signals:
- SIGUSR2
model:
  modalities:
  - rgb
  - thermal
  - lidar
  - velocity
  context: 4
  horizon: 8
  embed_dim: 256
  num_samples: 8
  dedup_frames: true
  channels_last: true
  frozen:
  - goal_encoder
  action:
    from_data: true
    step_m: 0.3
    clip_warning: 0.001
    standardise: true
    sample_clip: 4.0
    platforms:
      sim: 0.3
    center:
    - 0.7579899957632125
    - 0.023363835682033478
    spread:
    - 0.160482941826956
    - 0.17800294549139134
  encoders:
    rgb:
      _target_: mammoth.models.encoders.image.EfficientNetEncoder
      in_channels: 3
      embed_dim: 256
      image_size: 96
      channels_last: true
      pretrained_path: null
    thermal:
      _target_: mammoth.models.encoders.image.EfficientNetEncoder
      in_channels: 1
      embed_dim: 256
      image_size: 96
      channels_last: true
      pretrained_path: null
    lidar:
      _target_: mammoth.models.encoders.pointpillars.PointPillarsEncoder
      embed_dim: 256
      voxel_size:
      - 0.32
      - 0.32
      - 4.0
      x_range:
      - 0.0
      - 25.6
      y_range:
      - -17.92
      - 17.92
      z_range:
      - -2.0
      - 2.0
      pillar_channels: 64
      backbone_channels:
      - 64
      - 128
      - 256
      train_pillars: folded
      pool: spatial
      pool_channels: 32
      channels_last: true
      pretrained_path: /work/main/.cache/mammoth/sim-25ca2f811c54/readouts/lidar-29dcfc627b1f.pt
    velocity:
      _target_: mammoth.models.encoders.velocity.FourierVelocityEncoder
      embed_dim: 256
      num_frequencies: null
      max_speed: 10.0
      resolution: 0.05
      hidden: 256
    depth:
      _target_: mammoth.models.encoders.image.EfficientNetEncoder
      in_channels: 1
      embed_dim: 256
      image_size: 96
      channels_last: true
      pretrained_path: null
  goal:
    _target_: mammoth.models.encoders.image.EfficientNetEncoder
    in_channels: 6
    embed_dim: 256
    image_size: 96
    channels_last: true
    pretrained_path: /work/main/.cache/mammoth/sim-7392e713c719/readouts/goal-f02258df8b8c.pt
  fusion:
    type: moe
    depth: 4
    heads: 4
    hidden: 1024
    dropout: 0.1
    pooling: mean
    num_experts: 16
    top_k: 4
    noisy_gating: true
    noise_eps: 0.01
    router_init_std: 1.0
    router_init: matched
    segment_min_pairs: 1024
    router: per_modality
    gating: laplace
  heuristic: true
  ranking: consensus
  masking:
    mode: independent
    joint_modalities:
    - rgb
    - lidar
    - velocity
    joint_p: 0.5
    allow_all: false
    independent:
      thermal: 0.2
    goal_p: 0.5
  head:
    _target_: mammoth.models.heads.generative.DDPMHead
    num_train_timesteps: 10
    beta_schedule: squaredcos_cap_v2
    clip_sample: true
    down_dims:
    - 64
    - 128
    - 256
    kernel_size: 5
    n_groups: 8
    step_embed_dim: 256
    cond_predict_scale: true
loss:
  alpha: 0.01
  beta: 0.99
  lambda_aux: 1.0
  lambda_plan: 1.0
  plan_hidden: 256
  lambda_geometry: 0.0
  geometry_target:
    sectors: 24
    fov_deg: 180.0
    max_range_m: 12.0
    obstacle_height_m: 0.15
    ground_radius_m: 4.0
    ground_percentile: 20.0
  geometry_count_scale: 8.0
  diffusion_context_grad: 1.0
optim:
  lr: 0.001
  weight_decay: 0.01
  betas:
  - 0.9
  - 0.999
  implementation: fused
  warmup_fraction: 0.05
  min_lr_ratio: 0.0
  schedule_clock: steps_or_time
validation:
  explore: true
  turn_threshold_m: 0.3
  explore_subsets:
  - - lidar
    - velocity
  - - rgb
    - thermal
ema:
  enabled: true
  decay: 0.999
lidar_warm_start:
  enabled: true
  steps: 250
  batch_size: 64
  lr: 0.001
  weight_decay: 0.0001
  eval_every: 250
  dataset: /work/main/.cache/mammoth/sim-25ca2f811c54/dataset
  cache_dir: null
goal_warm_start:
  enabled: true
  steps: 1000
  lr: 0.001
  weight_decay: 0.01
  eval_every: 250
  eval_batches: 30
  cache_dir: null
paths:
  root_dir: .
  cache_dir: ./.cache/mammoth
  data_dir: ./data
  output_dir: /work/main/runs/goalmix/run
data:
  _target_: mammoth.data.datamodule.MammothDataModule
  datasets:
  - path: /work/main/.cache/mammoth/sim-7392e713c719/dataset
    weight: 1.0
  prepare:
    _target_: mammoth.sim.embedded.ensure_embedded_dataset
    _partial_: true
    cache_dir: ./.cache/mammoth
    minutes: 40.0
    worlds: 24
    recovery: dart
    expert_goals: reactive_left
    labels: plan
    lidar_points: 6000
    rgb_width: 160
    rgb_height: 120
    thermal_width: 160
    thermal_height: 120
  batch_size: 16
  num_workers: 0
  context: 4
  horizon: 8
  context_spacing: 2
  goal:
    min_goal_distance: 0
    max_goal_distance: 20
    negative_mining: true
  split_seed: 0
  val_fraction: 0.15
  split_unit: shard
  max_points: 6000
  include_depth: false
  samples_per_epoch: null
  turn_weight: 3.0
  turn_scale_m: 0.5
  val_samples: 320
  frame_groups: 1
  verify: true
  pin_memory: false
  persistent_workers: false
  drop_last: true
  seed: 0
trainer:
  _target_: lightning.Trainer
  accelerator: cpu
  devices: 1
  max_epochs: -1
  precision: 32-true
  gradient_clip_val: 1.0
  log_every_n_steps: 10
  deterministic: false
  default_root_dir: /work/main/runs/goalmix/run
  num_sanity_val_steps: 0
  enable_progress_bar: true
  fast_dev_run: false
  max_steps: 800
  limit_train_batches: 1.0
  limit_val_batches: 1.0
  val_check_interval: 150
  check_val_every_n_epoch: null
  accumulate_grad_batches: 1
  use_distributed_sampler: false
  max_time: 00:00:47:00
logger:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: /work/main/runs/goalmix/run
  name: csv
callbacks:
  checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: /work/main/runs/goalmix/run/checkpoints
    filename: best-{epoch:02d}
    monitor: val/ade
    mode: min
    save_top_k: 1
    save_last: false
  resume:
    _target_: mammoth.training.resume.ResumeState
  last:
    _target_: mammoth.training.resume.AtomicLastCheckpoint
    dirpath: /work/main/runs/goalmix/run/checkpoints
    every_n_train_steps: 50
  lr_monitor:
    _target_: lightning.pytorch.callbacks.LearningRateMonitor
    logging_interval: step
  expert_load:
    _target_: mammoth.training.callbacks.ExpertLoadWriter
    path: /work/main/runs/goalmix/run/expert_load.json
  explore_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: /work/main/runs/goalmix/run/checkpoints
    filename: best-explore-{step}
    monitor: val/explore_lateral_r
    mode: max
    save_top_k: 1
    save_last: false
  head_stage:
    _target_: mammoth.training.head_stage.HeadStage
    checkpoint_path: /work/main/runs/goalmix/run/checkpoints/last.ckpt
    report_path: /work/main/runs/goalmix/run/head_stage.json
    enabled: true
    steps: 1500
    batch_size: 64
    lr: 0.003
    weight_decay: 0.01
    warmup_fraction: 0.05
    mask_draws: 4
    train_batches: 60
    standardise: true
    num_samples: 8
    turn_threshold_m: 0.3
    seed: 0
