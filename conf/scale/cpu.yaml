# @package _global_
# CPU recipe (issue 12): one MAMMOTH training that learns to drive on 2 CPU cores in at most 60 minutes of
# training wall time, with the paper's architecture. Everything reduced to fit is a value here (the report
# header repeats them):
#   data    40 min of simulated expert driving over 24 training worlds (paper: 9 h of robot logs), a third at
#           night in every biome, recorded with DART recovery bursts (data.prepare.recovery=dart; `none` = the expert's own
#           driving only); 6,000-ray LiDAR scans (paper: 48,000; the closed-loop env scans 6,000 rays too) and
#           160x120 cameras (the env's) resized to the paper's 96x96.
#   driver  the recording expert drives ahead through free space (data.prepare.expert_goals=ahead: a goal
#           8 m along its heading, moved on half-way there) instead of to random far goals, whose detours
#           no sensor can explain, planning without the random cost field, re-aiming after each DART
#           burst, turning to the side whose ray runs free the longer and straightening its grid paths
#           (see sim/embedded.py EXPERT_GOALS); turning samples are drawn up to 4x as often (data.turn_weight=3), so the
#           anchors where the expert turns for an obstacle are not drowned by straight driving. Both apply
#           to every row at this scale (the GNM stand-in's driver too); the paper's uniform draw is
#           data.turn_weight=0, the random-goal driver data.prepare.expert_goals=random. The planner-free
#           data.prepare.expert_goals=reactive (free rays inside the LiDAR's view only) drives the eval worlds
#           without a collision at 2 Hz, but a policy trained on its data drove no better than driving straight:
#           CR 2.49 [1.67, 3.58] day / 2.24 [1.46, 3.28] night vs straight 1.98 [1.25, 2.97], untrained 0.59
#           [0.24, 1.21], expert 0.17 [0.02, 0.60] (REPRODUCE.md, "A recording driver ..."). Its plans as labels
#           (data.prepare.labels=plan) with standardised displacements (model.action.standardise=true) drove no
#           better: CR 2.85 [1.96, 4.00] day / 2.94 [2.03, 4.11] night against the same references (straight 1.98,
#           untrained 0.59, expert 0.17); the plan head predicted no turn on the training data either
#           (REPRODUCE.md, "Labels from the driver's plan ..."). That driver prefers the side it turned last, which
#           no input shows: a CNN on the scan learnt when it turns, not to which side (mammoth-scan-ceiling).
#           expert_goals=reactive_left fixes the side; trained on it: CR 2.42 [1.61, 3.50] day / 2.67 [1.82, 3.80]
#           night against the same references (straight 1.98, untrained 0.59, expert 0.17), still no better
#           than straight (REPRODUCE.md, "The side of a turn ...").
#           On the same data a single-scan readout (mammoth-scan-ceiling --net pointpillars --save-model,
#           the policy's LiDAR encoder + an MLP, 11 min) drives: CR 0.34 [0.09, 0.87] at 57 m/min against
#           straight 1.98 [1.25, 2.97], untrained 0.59 [0.24, 1.21] (15 m/min), expert 0.17 [0.02, 0.60]
#           (REPRODUCE.md, "A learned policy that drives"). MAMMOTH with its LiDAR encoder started from that
#           readout (model.encoders.lidar.pretrained_path) and a head stage drove better than straight: CR 0.86
#           [0.41, 1.57] day / 0.68 [0.29, 1.34] night at 56 m/min against the same references (straight
#           1.98, untrained 0.59 at 15 m/min, expert 0.17). Not yet this recipe's default: the
#           readout needs the data first (see REPRODUCE.md for the five commands).
#   split   whole worlds held out for validation (data.split_unit=shard), so val/* measures unseen worlds.
#   loss    + a training-only plan regression from the fused context (loss.lambda_plan, see
#           mammoth.training.module.plan_head): without it the denoising loss alone collapsed the context
#           to a constant within this budget (masking every sensor left val ADE unchanged); lr 1e-3 (paper
#           1e-4, for its many epochs) so that ~1,100 steps from scratch can move the encoders.
#   steps   a fixed optimizer-step budget (the cosine schedule needs its length up front) sized from the
#           measured training throughput; trainer.max_time is the hard 60-minute cap.
#   val     every 150 steps on 320 held-out samples, goal-conditioned and goal-masked (also with only LiDAR +
#           velocity and only the cameras kept); checkpoints/best-explore-* keeps the step whose goal-masked
#           turns correlate best with the labels (tables drive last.ckpt). `mammoth-probe RUN_DIR` then says
#           whether the fused context carries the turn that the heads fail to express.
#   heads   callbacks.head_stage (off: enabled=false): after the schedule, the diffusion and distance heads
#           train alone on the frozen EMA encoders' cached contexts (mammoth.training.head_stage), which
#           last.ckpt then holds. It did not make the heads read a turn (REPRODUCE.md, "Head stage").
#   fusion  mean pooling and the paper's loss, as in every row: model.fusion.pooling=readout took the context's
#           turn from ridge r 0.22 to 0.01; loss.lambda_geometry=1.0 (LiDAR tokens regress their scan's sector
#           geometry) took it to 0.04 and left the closed loop as it was (REPRODUCE.md, "Readout pooling").
data:
  batch_size: 16
  max_points: 6000
  split_unit: shard
  val_fraction: 0.15
  turn_weight: 3.0
  turn_scale_m: 0.5
  val_samples: 320          # spread over every held-out world (the split is read world after world)
  prepare:
    minutes: 40.0
    worlds: 24
    recovery: dart
    expert_goals: ahead
    labels: odometry        # the driven future; `plan`: the recording driver's intended path (sim/embedded.py LABELS)
    lidar_points: 6000
    rgb_width: 160
    rgb_height: 120
    thermal_width: 160
    thermal_height: 120
loss:
  lambda_plan: 1.0
  # The paper's loss gradient (1.0), as in report/cpu (a48d455). The 8a1b884 run trained with 0.0, the diffusion head on a
  # detached context, because the 06dbed1 run's context carried no turn (its plan head's lateral end: std
  # 0.03 m vs the labels' 0.24, r 0.04 on held-out worlds) while a LiDAR encoder alone learnt one in 600 steps
  # (r 0.39). It did not help: no different in closed loop, and on LiDAR + velocity alone the full loss and
  # the plan loss learn the same in 250 steps (r 0.150 vs 0.144).
  diffusion_context_grad: 1.0
optim:
  lr: 1.0e-3
finetune_share: 0.1667     # *_ft rows fine-tune for 1/6 of the budget: the paper's 5 epochs after 30 on GNM data
trainer:
  max_epochs: -1
  max_steps: 900            # fp32 (bf16-mixed is slower on these CPUs: make bench). 0.32 it/s at batch 16 (5.1 samples/s) on one idle 2-core
                            # machine, 0.20-0.25 it/s (3.2-4.0 samples/s) on another (2026-12-15: stopped at 853); 0.23-0.28 it/s on a third (2026-12-17, report/cpu: stopped at 750 with val every 150 steps)
  max_time: "00:01:00:00"
  val_check_interval: 150   # six held-out checks, each a goal pass and a goal-masked pass (val/explore_*), so the
  check_val_every_n_epoch: null   # curve shows whether a turn is learnt and then lost
  limit_val_batches: 1.0    # all of data.val_samples
validation:
  explore_subsets: [[lidar, velocity], [rgb, thermal]]   # does each sensor family carry the turn inside the fused model
callbacks:
  explore_checkpoint:       # the checkpoint whose goal-masked lateral offsets correlate best with held-out labels
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    filename: "best-explore-{step}"
    monitor: val/explore_lateral_r
    mode: max
    save_top_k: 1
    save_last: false
  head_stage:               # after the schedule: the heads alone on the frozen (EMA) encoders' cached contexts
    _target_: mammoth.training.head_stage.HeadStage   # (mammoth.training.head_stage; also `mammoth-head-stage RUN_DIR`)
    checkpoint_path: ${paths.output_dir}/checkpoints/last.ckpt
    report_path: ${paths.output_dir}/head_stage.json
    enabled: false          # measured 2026-12-18 (report/cpu/REPRODUCE.md, "Head stage"): 26 min on 2 cores, no
                            # held-out turn gained (goal-masked r -0.03 -> -0.01); on for the next experiments
    steps: 4000             # toy check (tests/framework/test_head_stage.py): 300 steps learn nothing, 1,000 learn the turn
    batch_size: 64
    lr: 3.0e-3
    weight_decay: 0.01
    warmup_fraction: 0.05
    mask_draws: 4           # training masks per cached sample (the paper's modality / goal masking)
    train_batches: null     # null: one pass over the training loader
    standardise: true       # fold a per-dimension standardisation of the context into the fusion's last affine
    num_samples: ${model.num_samples}
    turn_threshold_m: ${validation.turn_threshold_m}
    seed: ${seed}
