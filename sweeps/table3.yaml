# W&B sweep for Table III: RGB alone and RGB + one modality (the others missing), day and night.
# Same grid locally:
#   mammoth-eval -m checkpoint=runs/paper/mammoth/checkpoints/last.ckpt table=table3 lighting=day,night \
#     'missing=[thermal,lidar,velocity],[lidar,velocity],[thermal,velocity],[thermal,lidar],[]' wandb=true scale_label=paper
program: mammoth-eval
method: grid
name: table3
command:
  - ${env}
  - ${program}
  - ${args_no_hyphens}
parameters:
  checkpoint: {value: runs/paper/mammoth/checkpoints/last.ckpt}
  table: {value: table3}
  lighting: {values: [day, night]}
  missing: {values: ["[thermal,lidar,velocity]", "[lidar,velocity]", "[thermal,velocity]", "[thermal,lidar]", "[]"]}
  wandb: {value: true}
  scale_label: {value: paper}
  worlds: {value: 5}
  minutes: {value: 2.4}
