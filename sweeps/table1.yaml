# W&B sweep for Table I training runs: `wandb sweep sweeps/table1.yaml`, then `wandb agent <id>`.
# Same grid locally:  python train.py -m experiment=nomad,flownav,concat_fusion,modified_nomad,mammoth_no_heuristic,mammoth table=table1 logger=wandb
# The *_ft rows need init_from (their base run's checkpoint), so they run after this grid:
#   python train.py experiment=nomad_ft init_from=runs/paper/nomad/checkpoints/last.ckpt table=table1 logger=wandb
# `make table1` does all of it, including the closed-loop evaluation (sweeps/eval_table1.yaml).
program: train.py
method: grid
name: table1
command:
  - ${env}
  - ${interpreter}
  - ${program}
  - ${args_no_hyphens}
parameters:
  experiment:
    values: [nomad, flownav, concat_fusion, modified_nomad, mammoth_no_heuristic, mammoth]
  table: {value: table1}
  logger: {value: wandb}
  trainer: {value: gpu}
