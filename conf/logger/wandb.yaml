# Weights & Biases. Offline by default (no network here): `wandb sync outputs/**/wandb/offline-run-*` later.
_target_: lightning.pytorch.loggers.WandbLogger
project: mammoth
name: ${experiment_name}
group: ${oc.select:table,${experiment_name}}
job_type: train

offline: ${oc.env:MAMMOTH_WANDB_OFFLINE,true}
save_dir: ${paths.output_dir}
log_model: false
