# W&B sweep for Table IV training runs (architectural ablations).
# Same grid locally:
#   python train.py -m experiment=ablation/experts_8,ablation/experts_32,ablation/top2,ablation/top8,ablation/softmax_gating,ablation/joint_router,mammoth table=table4 logger=wandb
# ablation/pretrained needs local EfficientNet-B0 weights (MAMMOTH_EFFICIENTNET_WEIGHTS=/path/efficientnet_b0.pth).
program: train.py
method: grid
name: table4
command:
  - ${env}
  - ${interpreter}
  - ${program}
  - ${args_no_hyphens}
parameters:
  experiment:
    values: [ablation/pretrained, ablation/experts_8, ablation/experts_32, ablation/top2, ablation/top8,
             ablation/softmax_gating, ablation/joint_router, mammoth]
  table: {value: table4}
  logger: {value: wandb}
  trainer: {value: gpu}
