# DEFAULT data: the simulator's embedded dataset (built on first use by mammoth.sim, cached).
_target_: mammoth.data.datamodule.MammothDataModule
datasets: []                 # prepare returns the embedded dataset path(s); add more {path, weight} to mix
prepare:
  _target_: mammoth.sim.embedded.ensure_embedded_dataset
  _partial_: true            # called in prepare_data(), not when the config is instantiated
  cache_dir: ${paths.cache_dir}
batch_size: 100              # paper
num_workers: 0               # on 2 CPU cores the main process loads fastest (benchmarks/bench_data.py)
context: ${model.context}
horizon: ${model.horizon}
context_spacing: 2           # frames between context frames: 2 at the 4 Hz dataset rate = 0.5 s, the policy's 2 Hz step (paper),
                             # so a deployed context (one frame per step) spans the same 1.5 s as in training
goal:                        # NoMaD goal sampling
  min_goal_distance: 0
  max_goal_distance: 20      # goals up to 20 frames ahead
  negative_mining: true      # plus one "negative" outcome: a goal from another run (action_valid false)
split_seed: 0
val_fraction: 0.2            # 80/20 per dataset (paper); stored in each dataset folder
split_unit: block            # block: 10 s blocks of every bag (paper) | shard: whole bags held out (unseen worlds)
max_points: 48000            # LiDAR points per scan: the paper's 48,000; a recipe may lower it (the log says how many it drops)
include_depth: false         # true adds the FlowNav depth key; every dataset must then store depth
samples_per_epoch: null      # null = size of all training splits
turn_weight: 0.0             # 0 = uniform draw (paper); > 0 draws turning samples more often (MammothDataModule)
turn_scale_m: 1.0            # lateral offset of the last waypoint at which the turn weight saturates
val_samples: null            # validate on this many held-out samples spread evenly over the split (null = all;
                             # trainer.limit_val_batches alone would keep the first held-out worlds only)
frame_groups: 1              # 1 = independent draws (paper); g > 1: batches of groups of g neighbouring anchors whose
                             # shared context frames are encoded once (model.dedup_frames): faster steps, fewer draws
verify: true                 # sha256 checks on open (fast path when unchanged)
pin_memory: false
persistent_workers: false
drop_last: true
seed: ${seed}               # sampling order (epoch-seeded, resumable)
