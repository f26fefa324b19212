# Closed-loop evaluation grid for Table I (run once per trained row's checkpoint).
#   mammoth-eval -m checkpoint=runs/paper/<row>/checkpoints/last.ckpt table=table1 task=explore lighting=day,night wandb=true
#   mammoth-eval checkpoint=runs/paper/<row>/checkpoints/last.ckpt table=table1 task=nav lighting=day wandb=true
program: mammoth-eval
method: grid
name: eval_table1
command:
  - ${env}
  - ${program}
  - ${args_no_hyphens}
parameters:
  checkpoint: {values: [runs/paper/nomad/checkpoints/last.ckpt, runs/paper/nomad_ft/checkpoints/last.ckpt,
                        runs/paper/flownav/checkpoints/last.ckpt, runs/paper/flownav_ft/checkpoints/last.ckpt,
                        runs/paper/concat_fusion/checkpoints/last.ckpt, runs/paper/modified_nomad/checkpoints/last.ckpt,
                        runs/paper/mammoth_no_heuristic/checkpoints/last.ckpt, runs/paper/mammoth/checkpoints/last.ckpt]}
  table: {value: table1}
  task: {value: explore}
  lighting: {values: [day, night]}
  wandb: {value: true}
  scale_label: {value: paper}
  worlds: {value: 5}
  minutes: {value: 8.0}
