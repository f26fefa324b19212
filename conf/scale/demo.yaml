# @package _global_
# `make demo`: the CPU recipe (conf/scale/cpu.yaml) shortened so that data generation, training and the closed-
# loop evaluation fit in 30 minutes on a fresh 2-core machine: 12 minutes of DART-perturbed driving over 12
# worlds and a 12-minute training budget. Same architecture, data layout and code path as scale=cpu.
defaults:
  - cpu
# It keeps the recipe's earlier driver and LiDAR start (ahead driver, odometry labels, random LiDAR start, no
# head stage, a goal encoder trained end to end with NoMaD's alpha), which its 30-minute budget was measured
# with: the reactive_left data, the LiDAR warm start (~6 min), the goal warm start and freeze (~4-9 min) and the
# head stage (~3.5 min) of scale=cpu are not yet timed inside it.
data:
  prepare:
    minutes: 12.0
    worlds: 12
    expert_goals: ahead
    labels: odometry
model:
  action:
    standardise: false
  frozen: []
loss:
  alpha: 1.0e-4
goal_warm_start:
  enabled: false
lidar_warm_start:
  enabled: false
trainer:
  max_steps: 220            # 0.32 it/s measured on an idle 2-core machine (2026-12-15): 12 min = ~230 steps
  max_time: "00:00:12:00"
  val_check_interval: 200
  limit_val_batches: 10
callbacks:
  head_stage:
    enabled: false
    train_batches: null
    steps: 1000             # if enabled: the recipe's 4,000 took 17 min on 2 cores, 1,000 take ~4
