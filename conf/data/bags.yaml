# Your robot's bags, preprocessed with `mammoth-data preprocess BAGS --source NAME --out DIR`.
# Paper setup: TartanDrive 2.0 + an in-house thermal dataset, each split 80/20, mixed by weight.
_target_: mammoth.data.datamodule.MammothDataModule
datasets:
  - path: ${paths.data_dir}/tartandrive2
    weight: 1.0
  - path: ${paths.data_dir}/thermal_robot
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
split_unit: block            # block: 10 s blocks of every bag (paper) | shard: whole bags held out (unseen worlds)
max_points: 48000            # LiDAR points per scan: the paper's 48,000; a recipe may lower it (the log says how many it drops)
include_depth: false         # true adds the FlowNav depth key; every dataset must then store depth
samples_per_epoch: null
verify: true
pin_memory: false
persistent_workers: false
drop_last: true
seed: ${seed}               # sampling order (epoch-seeded, resumable)
