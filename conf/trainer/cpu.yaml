_target_: lightning.Trainer
accelerator: cpu
devices: 1
max_epochs: 20               # paper
precision: 32-true          # exact; bf16-mixed = bf16 autocast on AMX cores (pillars, BatchNorm stats, optimizer stay fp32)
gradient_clip_val: 1.0
log_every_n_steps: 10
deterministic: ${deterministic}
default_root_dir: ${paths.output_dir}
num_sanity_val_steps: 0
enable_progress_bar: true
fast_dev_run: false
max_steps: -1
limit_train_batches: 1.0
limit_val_batches: 1.0
val_check_interval: 1.0
check_val_every_n_epoch: 1
accumulate_grad_batches: 1
use_distributed_sampler: false  # mammoth.data.sampling.EpochSeededSampler splits by DDP rank itself (exact resume)
