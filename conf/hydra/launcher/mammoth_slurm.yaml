# @package hydra.launcher
# SLURM through hydra-submitit-launcher (`pip install 'mammoth[slurm]'`), one job per multirun point:
#   python train.py -m hydra/launcher=mammoth_slurm hydra.launcher.partition=<partition> experiment=nomad,mammoth
# Pre-emption: submitit asks SLURM for SIGUSR2 `signal_delay_s` seconds before the time limit
# (sbatch --signal=USR2@<delay>); training treats the signals in `preemption_signals` (conf/config.yaml, SIGUSR2)
# exactly like SIGTERM: last.ckpt at the end of the current step, exit 143, resume with ckpt_path=.
# For DDP on one node set tasks_per_node and gpus_per_node to trainer.devices (Lightning reads SLURM's tasks).
defaults:
  - submitit_slurm
  - _self_
timeout_min: 1440            # 24 h per job; the paper schedule fits on one GPU
tasks_per_node: 1
gpus_per_node: 1
cpus_per_task: 8             # DataLoader workers + the main process
mem_gb: 64
signal_delay_s: 120          # seconds between SIGUSR2 and the time limit: enough for one step and a checkpoint
max_num_timeout: 0           # no automatic requeue: submitit would restart from scratch, not from last.ckpt
