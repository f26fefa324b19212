# @package hydra.sweeper
# Optuna search over the paper's ablation axes (`pip install 'mammoth[optuna]'`); train.main returns val/ade:
#   python train.py -m hydra/sweeper=mammoth_optuna scale=smoke hydra.sweeper.n_trials=8
# Each axis is a config group or key the Table IV rows already use (tests/framework/test_cluster.py composes every
# choice), so any trial is a valid row; add `hydra/launcher=mammoth_slurm` to run the trials as SLURM jobs.
defaults:
  - optuna
  - _self_
direction: minimize
study_name: mammoth_ablation
storage: null                # e.g. sqlite:///optuna.db to share a study across launches
n_trials: 16
n_jobs: 1                    # trials launched at a time (the launcher's parallelism)
params:
  router: choice(per_modality, joint)
  gating: choice(laplace, softmax)
  model.fusion.num_experts: choice(8, 16, 32)
  model.fusion.top_k: choice(2, 4, 8)
  heuristic: choice("on", "off")
