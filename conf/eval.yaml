# Config of `mammoth-eval` (closed-loop evaluation in held-out simulator worlds).
defaults:
  - _self_
  - paths: default
  - navigation: default
  - optional local: default

checkpoint: ???              # a mammoth training checkpoint (its EMA weights drive)
experiment_name: null        # default: the run folder of the checkpoint
ranking: null                # which candidate drives: null = the checkpoint's model.ranking; cost | first | consensus
                             # (given: results row <experiment>@<ranking>, beside the checkpoint's own; also
                             # with experiment_name, so one name serves a sweep over rankings)
table: null                  # results group (W&B group too): table1 ... table4
scale_label: smoke           # written into the results so the report labels small-scale numbers
task: explore                # explore (CR, UB) | nav (SR along an expert route)
lighting: day                # day | night
missing: []                  # sensors that produce nothing, e.g. [rgb] or [thermal,lidar]
degraded: {}                 # simulator fault specs, e.g. {lidar: {mode: noise, std: 0.1}}
switches: []                 # mid-run faults, e.g. [{at_s: 30, modality: rgb, mode: missing}]
split: test                  # test: every reported figure | val: choose rankings, checkpoints, recipes in closed
                             # loop on other held-out worlds (results under results_dir/split-val/)
worlds: 3                    # held-out worlds per condition (paper: 5 environments)
world_offset: 0
biome: null                  # null: the test split's biome cycle (cluttered forest, leafy, clear trail)
minutes: 2.0                 # autonomous minutes per exploration run (paper: 40 per condition, 12 for ablations)
nav_max_seconds: 120.0       # time limit of a navigation run
seed: 0
strip_frames: 6              # camera frames in each run's strip.png (0: none)
video: true                  # run.mp4 per run (H.264): the RGB view with the drawn trajectories
video_fps: 4.0               # playback rate of run.mp4
video_every: 1               # one video frame every this many control steps
video_width: 320             # video width in pixels (height follows the camera's aspect)
workers: 1                   # worlds driven at once, one process each (the cpu tables use 2: one per core)
progress: null               # progress bar of simulated seconds: null = only on a terminal, true, false
sim_overrides: {}            # simulator config overrides (conf/sim/default.yaml keys)
reuse: true                  # keep finished runs (run.json) instead of driving them again
results_dir: ${paths.root_dir}/results/${scale_label}
wandb: false                 # also log the summary to W&B (job_type=eval, group=table)
wandb_offline: ${oc.decode:${oc.env:MAMMOTH_WANDB_OFFLINE,true}}   # MAMMOTH_WANDB_OFFLINE=false goes online

hydra:
  run:
    dir: ${paths.root_dir}/outputs/eval/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${paths.root_dir}/multirun/eval/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:job.num}
  job:
    chdir: false
