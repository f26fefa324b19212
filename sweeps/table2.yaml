# W&B sweep for Table II: one MAMMOTH checkpoint evaluated with each single modality missing, day and night.
# Same grid locally:
#   mammoth-eval -m checkpoint=runs/paper/mammoth/checkpoints/last.ckpt table=table2 lighting=day,night \
#     'missing=[rgb],[thermal],[lidar],[velocity],[]' wandb=true scale_label=paper
program: mammoth-eval
method: grid
name: table2
command:
  - ${env}
  - ${program}
  - ${args_no_hyphens}
parameters:
  checkpoint: {value: runs/paper/mammoth/checkpoints/last.ckpt}
  table: {value: table2}
  lighting: {values: [day, night]}
  missing: {values: ["[rgb]", "[thermal]", "[lidar]", "[velocity]", "[]"]}
  wandb: {value: true}
  scale_label: {value: paper}
  worlds: {value: 5}
  minutes: {value: 2.4}
