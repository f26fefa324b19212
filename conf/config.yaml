# Root config of `python train.py`. Every paper row is an `experiment=` file that overrides these defaults.
defaults:
  - _self_
  - paths: default
  - encoder/rgb: efficientnet_b0
  - encoder/thermal: efficientnet_b0
  - encoder/lidar: pointpillars
  - encoder/velocity: fourier
  - encoder/depth: efficientnet_b0
  - encoder/goal: nomad
  - fusion: moe
  - router: per_modality
  - gating: laplace
  - heuristic: "on"
  - masking: paper
  - head: diffusion
  - data: sim
  - trainer: cpu
  - logger: csv
  - callbacks: default
  - experiment: null
  - scale: paper             # after experiment: smoke shrinks every row's schedule alike
  - optional local: default   # conf/local/default.yaml (git-ignored) for machine-specific overrides

experiment_name: mammoth     # names the run; W&B tags/groups are derived from it
table: null                  # which paper table a run belongs to (W&B group); set by make targets / sweeps
seed: 0
deterministic: false
ckpt_path: null              # resume a run: ckpt_path=.../checkpoints/last.ckpt
init_from: null              # fine-tune from a checkpoint's (EMA) policy weights (the *_ft rows)
finetune: false            # the *_ft rows set this; they then require init_from
finetune_share: null       # step-budget scales (cpu, demo): *_ft rows train this share of trainer.max_steps
validate_only: false
preemption_signals: [SIGUSR2]  # handled like SIGTERM (save last.ckpt, exit 143): what submitit/SLURM send before the time limit

model:
  modalities: [rgb, thermal, lidar, velocity]
  context: 4                 # 3 past + current observation per modality (Implementation Details)
  horizon: 8                 # waypoints per trajectory
  embed_dim: 256             # token size of every encoder
  num_samples: 8             # trajectories sampled per step, ranked by predicted cost
  dedup_frames: true         # encode a frame that several samples' context windows share once (batch frame_key;
                             # data.frame_groups makes batches of such samples). Same tokens and gradients with
                             # eval-mode encoders; in training BatchNorm then counts each distinct frame once
  channels_last: true        # the image encoders and the BEV CNN run in NHWC memory layout: the same function to
                             # float32 rounding; a cpu-recipe training step took 0.87x the time (make bench:
                             # training rows *_contiguous are false). Checkpoints load into either layout
  frozen: []                 # policy parts kept fixed in training, BatchNorm statistics included (e.g. [goal_encoder]
                             # after goal_warm_start); [] = the paper's end-to-end training
  action:                    # waypoint normalisation per platform, as NoMaD (mammoth.models.actions)
    from_data: true          # divide each dataset's steps by its own platform's max speed x waypoint period
                             # (stored in its manifest); step_m then becomes the first training dataset's
    step_m: 0.3              # metres per waypoint step that map to +-1 = max speed x waypoint period; the
                             # decode scale the checkpoint carries (sim: env.max_speed 1.2 m/s x 0.25 s).
                             # Used for every dataset when from_data is false
    clip_warning: 0.001      # warn when more than this share of label steps exceeds +-1 (clipped)
    standardise: false       # true: standardise the (x, y) displacements per axis with the training labels' mean and
                             # std (center/spread, set at train start, carried by the checkpoint); false = NoMaD's
                             # [-1, 1] scaling, in which a turn is a faint signal against the diffusion noise
    sample_clip: 4.0         # standardised: samples are clipped at this many standard deviations per axis (within the
                             # label bounds); 4 keeps 98.9% of the lateral and 99.1% of the forward label steps of the
                             # reactive plan data (the slowest: 0.44 m/s)

loss:
  alpha: 1.0e-4              # distance-loss weight (NoMaD's)
  beta: 0.99                 # diffusion vs MoE-balance split
  lambda_aux: 1.0            # scale of CV^2(importance) + CV^2(load)
  lambda_plan: 0.0           # training-only plan regression from the fused context (0 = the paper's loss;
                             # the cpu recipe sets it: see mammoth.training.module.plan_head)
  plan_hidden: 256
  lambda_geometry: 0.0       # training-only regression of each LiDAR token's scan geometry (0 = the paper's loss;
                             # see mammoth.training.module.geometry_head)
  geometry_target:           # the scan features it regresses (mammoth.evaluation.scan_geometry.GeometrySettings)
    sectors: 24              # azimuth sectors over the field of view
    fov_deg: 180.0
    max_range_m: 12.0        # nearest-obstacle range per sector, capped here (also its unit scale)
    obstacle_height_m: 0.15  # above the local ground: lower points are terrain
    ground_radius_m: 4.0     # the local ground is a low percentile of the points this close
    ground_percentile: 20.0
  geometry_count_scale: 8.0  # unit scale of the log point counts (log1p of a 3,000-point scan)
  diffusion_context_grad: 1.0  # share of the denoising loss's gradient that reaches the encoders (1 = the paper's
                               # loss, 0 = the head trains on a detached context; see the cpu recipe)

optim:
  lr: 1.0e-4                 # paper
  weight_decay: 0.01
  betas: [0.9, 0.999]
  implementation: fused      # AdamW: fused | foreach | for_loop (same update to fp32 rounding; fused is fewest kernels)
  warmup_fraction: 0.05      # linear warm-up over this share of all steps, then cosine decay
  min_lr_ratio: 0.0
  schedule_clock: steps      # steps: the schedule spans trainer.max_steps (the paper) | steps_or_time: or the share of
                             # trainer.max_time spent, where further (a slower machine still ends at the floor)

validation:
  explore: true              # a second, goal-masked pass per validation batch: val/explore_ade, the turn agreement
                             # (sign of the last waypoint's lateral offset where the label turns) and its correlation
  turn_threshold_m: 0.3      # |lateral offset of the label's last waypoint| that counts as a turn (as mammoth-data explain)
  explore_subsets: []        # modality subsets, each a further goal-masked pass keeping only those sensors
                             # (val/explore_*_lidar_velocity, ...): which sensors carry the turn. Subsets a row's
                             # policy lacks a sensor of are skipped

ema:
  enabled: true
  decay: 0.999

lidar_warm_start:            # fit the PointPillars encoder on single scans before training (mammoth.training.warm_start)
  enabled: false             # the paper trains every encoder end to end from the start; scale=cpu turns this on
  steps: 250
  batch_size: 64
  lr: 1.0e-3
  weight_decay: 1.0e-4
  eval_every: 250
  dataset: null              # null: every dataset the run trains on (e.g. the expert's + a DAgger round's); a path: that one
  cache_dir: null            # null: <first dataset>/../readouts, keyed by the datasets, the encoder and these settings

goal_warm_start:             # fit the goal encoder on the temporal distance alone before training (mammoth.training.goal_warm_start)
  enabled: false             # the paper trains every encoder end to end from the start
  steps: 1000                # a fresh goal encoder reached held-out r 0.56-0.58 after 900-1,000 such steps (2 seeds)
  lr: 1.0e-3                 # peak: cosine decay to 0 over the steps
  weight_decay: 1.0e-2
  eval_every: 250
  eval_batches: 30           # held-out batches scored (the run's validation loader)
  cache_dir: null            # null: <first dataset>/../readouts, keyed by the datasets, data settings, encoder and these

hydra:
  run:
    dir: ${paths.root_dir}/outputs/${experiment_name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${paths.root_dir}/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:job.num}_${experiment_name}
  job:
    chdir: false
