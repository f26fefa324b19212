# @package _global_
# `make demo`: the CPU recipe (conf/scale/cpu.yaml) shortened so that data generation, training and the closed-
# loop evaluation fit in 30 minutes on a fresh 2-core machine: 12 minutes of DART-perturbed driving over 12
# worlds and a 12-minute training budget. Same architecture, data layout and code path as scale=cpu.
defaults:
  - cpu
data:
  prepare:
    minutes: 12.0
    worlds: 12
trainer:
  max_steps: 220            # 0.32 it/s measured on an idle 2-core machine (2026-12-15): 12 min = ~230 steps
  max_time: "00:00:12:00"
  val_check_interval: 200
  limit_val_batches: 10
callbacks:
  head_stage:
    steps: 1000             # if enabled: the recipe's 4,000 took 17 min on 2 cores, 1,000 take ~4
