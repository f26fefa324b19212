# Datasets already processed for GNM/ViNT/NoMaD, imported with `mammoth-data import-gnm` (RGB only;
# thermal, LiDAR and velocity unavailable; cost unknown -> 0, flagged in the manifest).
_target_: mammoth.data.datamodule.MammothDataModule
datasets:
  - path: ${paths.data_dir}/gnm
    weight: 1.0
prepare: null
batch_size: 100
num_workers: 4
context: ${model.context}
horizon: ${model.horizon}
context_spacing: 2           # frames between context frames: 2 at the 4 Hz dataset rate = 0.5 s, the policy's 2 Hz step (paper),
                             # so a deployed context (one frame per step) spans the same 1.5 s as in training
goal:
  min_goal_distance: 0
  max_goal_distance: 20
  negative_mining: true
split_seed: 0
val_fraction: 0.2
max_points: 48000            # LiDAR points per scan: the paper's 48,000; a recipe may lower it (the log says how many it drops)
include_depth: false         # true adds the FlowNav depth key; every dataset must then store depth
samples_per_epoch: null
verify: true
pin_memory: false
persistent_workers: false
drop_last: true
seed: ${seed}               # sampling order (epoch-seeded, resumable)
