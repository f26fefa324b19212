# @package _global_
# CPU recipe (issue 12): one MAMMOTH training that learns to drive on 2 CPU cores in at most 60 minutes of
# training wall time, with the paper's architecture. Everything reduced to fit is a value here (the report
# header repeats them):
#   data    40 min of simulated expert driving over 24 training worlds (paper: 9 h of robot logs), a third at
#           night in every biome, recorded with DART recovery bursts (data.prepare.recovery=dart; `none` = the expert's own
#           driving only); 6,000-ray LiDAR scans (paper: 48,000; the closed-loop env scans 6,000 rays too) and
#           160x120 cameras (the env's) resized to the paper's 96x96.
#   driver  the recording driver steers by the free rays inside the LiDAR's view and, where both sides are
#           about as free, turns left (data.prepare.expert_goals=reactive_left, sim/embedded.py EXPERT_GOALS), so
#           every turn is one the current scan shows; its labels are its own plan from the state reached
#           (data.prepare.labels=plan), standardised per axis (model.action.standardise=true), and turning
#           samples are drawn up to 4x as often (data.turn_weight=3). This applies to every row at this scale
#           (the GNM stand-in's driver too); the paper's uniform draw is data.turn_weight=0. What was tried
#           before and did not drive (REPRODUCE.md): the planner driving ahead (expert_goals=ahead, odometry
#           labels: CR no better than straight), the reactive driver preferring the side it turned last
#           (expert_goals=reactive: its side is in no input) and reactive_left from a random LiDAR start
#           (CR 2.42 [1.61, 3.50] day / 2.67 [1.82, 3.80] night vs straight 1.98 [1.25, 2.97]).
#   lidar   lidar_warm_start (mammoth.training.warm_start): before training, the policy's PointPillars encoder
#           is fitted alone on single scans of the training worlds to the same labels (250 steps, ~6 min,
#           cached by dataset and settings) and MAMMOTH's LiDAR encoder starts from it. With it and the head
#           stage, MAMMOTH drove better than straight: CR 0.86 [0.41, 1.57] day / 0.68 [0.29, 1.34] night at
#           56 m/min against straight 1.98 [1.25, 2.97], untrained 0.59 [0.24, 1.21] at 15 m/min (an
#           unstandardised config's; this config's untrained policy drives at 52 m/min, CR 2.68 [1.82, 3.80])
#           and expert 0.17 [0.02, 0.60] (REPRODUCE.md, "A learned policy that drives"; that run: a 500-step readout and
#           900 training steps, the five commands this stage replaces). That was one good draw: this recipe
#           as one command, on a fresh draw of the same data settings (2026-12-23, 628 steps before max_time on
#           a slower host), did not drive: CR 2.41 [1.60, 3.48] day / 1.89 [1.19, 2.87] night, its readout 1.03
#           [0.53, 1.79], against straight 1.98 [1.25, 2.97], this config's untrained 2.68 [1.82, 3.80] and the
#           expert 0.08 [0.00, 0.46] on that host (REPRODUCE.md, "The recipe as one command ..."). Nor did that
#           draw with 900 steps on a step clock (2.59 [1.75, 3.70] / 2.15 [1.39, 3.18]): the draw, not the step count,
#           separates the runs (REPRODUCE.md, "Steps or data?"). Rows without a PointPillars encoder
#           (NoMaD) skip it; *_ft rows take their weights from init_from.
#   goal    goal_warm_start: before training, the goal encoder is fitted alone on the temporal distance (1,000
#           steps, 9.2 min on the 2-core AMD EPYC host, cached), then kept fixed (model.frozen=[goal_encoder],
#           weights and BatchNorm statistics) with loss.alpha=0.01 (NoMaD: 1e-4). Trained end to end, the goal
#           encoder lost the distance within 150 steps (the final head's held-out r: 0.05); frozen, 0.54, and on
#           the validation worlds CR 1.03 [0.53, 1.80] exploring by day against the plain recipe's 1.62 [0.98,
#           2.54] (p 0.28), untrained 4.19 [3.09, 5.55], straight 2.24 [1.46, 3.28], expert 0.00 [0.00, 0.31];
#           nav SR 6/12 against 5/12, untrained 2/12, straight 6/12, expert 12/12 (pre-registered: report/cpu/alpha_run/
#           PREREG.md, amendment 6; REPRODUCE.md, "A frozen goal encoder keeps the distance", "The frozen goal
#           encoder joins the recipe"). That run trained 900 steps on a step clock; this recipe's shorter clock
#           (max_time 47 min) is not yet measured with it.
#   split   whole worlds held out for validation (data.split_unit=shard), so val/* measures unseen worlds.
#   loss    + a training-only plan regression from the fused context (loss.lambda_plan, see
#           mammoth.training.module.plan_head): without it the denoising loss alone collapsed the context
#           to a constant within this budget (masking every sensor left val ADE unchanged); lr 1e-3 (paper
#           1e-4, for its many epochs) so that ~1,100 steps from scratch can move the encoders.
#   steps   a fixed optimizer-step budget (the cosine schedule needs its length up front) sized from the
#           measured training throughput; trainer.max_time is the hard cap (see budget).
#   val     every 150 steps on 320 held-out samples, goal-conditioned and goal-masked (also with only LiDAR +
#           velocity and only the cameras kept); checkpoints/best-explore-* keeps the step whose goal-masked
#           turns correlate best with the labels (tables drive last.ckpt). `mammoth-probe RUN_DIR` then says
#           whether the fused context carries the turn that the heads fail to express.
#   heads   callbacks.head_stage: after the schedule, the diffusion and distance heads train alone on the frozen
#           EMA encoders' cached contexts of 60 training batches (mammoth.training.head_stage, 1,500 steps,
#           ~3.5 min), which last.ckpt then holds. On the readout-started run it took the chosen sample's
#           held-out r from 0.14 to 0.33 and the day CR from 2.67 to 0.86; on a random-start run it gained
#           nothing (REPRODUCE.md, "Head stage").
#   budget  warm starts + training + head stage <= 60 min on the host max_steps was sized on: trainer.max_time
#           47 min (51 before the goal warm start, ~4 min there: its 9.2 min here / the 2.5x below), max_steps
#           800. On a slower host max_time stops training first and the schedule follows the
#           clock (optim.schedule_clock=steps_or_time); the warm start and head stage then take longer too (on a
#           2-core AMD EPYC host the 250-step readout took 13.9 min, 2.5x its time on the host above).
#   ranking model.ranking=consensus (the sample nearest the samples' mean) for every row at this scale, chosen on
#           the closed-loop validation worlds by a rule written down before they were driven: over three
#           checkpoints x day and night (6 worlds x 2 min each) consensus drove at 0.97 [0.75, 1.23] collisions
#           per min against the cost ranking's 2.17 [1.84, 2.54], ratio 0.45 [0.33, 0.60], fewer collisions in
#           26 of 36 world pairs and more in 3, at the same speed (56.1 / 56.5 m/min); straight on the same
#           worlds 2.24 [1.46, 3.28], expert 0.00 [0.00, 0.31] (the untrained policy was not driven there)
#           (REPRODUCE.md, "The ranking chosen on validation worlds"). The tables still drive MAMMOTH with the paper's cost ranking as row
#           mammoth@cost (eval setting rankings in mammoth.evaluation.tables.SCALES). Rows without the cost head
#           (heuristic=off, NoMaD) rank by consensus too, so every comparison is like for like and claim (d)
#           measures what the cost head does to training. Earlier, on the test worlds (all seen before the
#           choice, so they cannot make it): over the three readout-started runs the cost ranking
#           drove at CR 1.95 by day / 1.57 by night, no better than straight (1.98 [1.25, 2.97]), and its runs
#           differed beyond noise; consensus at 1.05 [0.74, 1.45] / 0.62 [0.39, 0.94], runs alike, against the
#           untrained policy's 2.68 [1.82, 3.80] and the expert's 0.08 [0.00, 0.46] (REPRODUCE.md, "Which
#           sample drives"). A fresh checkpoint (seed-1 readout) then drove at 0.85 [0.41, 1.56] day / 0.93 night
#           with consensus, 1.46 / 1.03 with cost; its pre-registered test (day upper end below straight's lower
#           1.25) failed ("A fresh draw driven both ways"), so the choice went to the validation worlds.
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
    expert_goals: reactive_left
    labels: plan            # the recording driver's intended path; `odometry`: the driven future (sim/embedded.py LABELS)
    lidar_points: 6000
    rgb_width: 160
    rgb_height: 120
    thermal_width: 160
    thermal_height: 120
model:
  ranking: consensus        # paper (and scale=paper): cost; see "ranking" above
  frozen: [goal_encoder]    # the warm-started goal encoder stays as fitted; see "goal" above
  action:
    standardise: true       # per-axis displacement statistics of the training data (the checkpoint carries them)
goal_warm_start:
  enabled: true             # see "goal" above
lidar_warm_start:
  enabled: true
  steps: 250                # the 500-step readout's held-out r peaked at step 250 (0.528; 0.501 at 500)
loss:
  alpha: 0.01               # NoMaD 1e-4: the distance loss's gradient then reaches the fusion (see "goal" above)
  lambda_plan: 1.0
  # The paper's loss gradient (1.0), as in report/cpu (a48d455). The 8a1b884 run trained with 0.0, the diffusion head on a
  # detached context, because the 06dbed1 run's context carried no turn (its plan head's lateral end: std
  # 0.03 m vs the labels' 0.24, r 0.04 on held-out worlds) while a LiDAR encoder alone learnt one in 600 steps
  # (r 0.39). It did not help: no different in closed loop, and on LiDAR + velocity alone the full loss and
  # the plan loss learn the same in 250 steps (r 0.150 vs 0.144).
  diffusion_context_grad: 1.0
optim:
  lr: 1.0e-3
  schedule_clock: steps_or_time   # on a host slower than the one max_steps was sized on, max_time stops the run
                                  # first (earlier runs stopped at 853 and 750 of their steps, mid-decay); the
                                  # schedule then follows the clock and still ends at its floor
finetune_share: 0.1667     # *_ft rows fine-tune for 1/6 of the budget: the paper's 5 epochs after 30 on GNM data
trainer:
  max_epochs: -1
  max_steps: 800            # 51 min at the 0.27 it/s of the last cpu runs (900 steps took 55.8 min); fp32 (bf16-mixed is slower on these CPUs: make bench). 0.32 it/s at batch 16 (5.1 samples/s) on one idle 2-core
                            # machine, 0.20-0.25 it/s (3.2-4.0 samples/s) on another (2026-12-15: stopped at 853); 0.23-0.28 it/s on a third (2026-12-17, report/cpu: stopped at 750 with val every 150 steps)
  max_time: "00:00:47:00"   # + the warm starts (~6 + ~4 min) and the head stage (~3.5 min): 60 min in all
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
    enabled: true
    steps: 1500             # toy check (tests/framework/test_head_stage.py): 300 steps learn nothing, 1,000 learn the turn
    batch_size: 64
    lr: 3.0e-3
    weight_decay: 0.01
    warmup_fraction: 0.05
    mask_draws: 4           # training masks per cached sample (the paper's modality / goal masking)
    train_batches: 60       # contexts of 60 training batches x 4 mask draws (null: one pass over the training loader)
    standardise: true       # fold a per-dimension standardisation of the context into the fusion's last affine
    num_samples: ${model.num_samples}
    turn_threshold_m: ${validation.turn_threshold_m}
    seed: ${seed}
