# Weights & Biases. Offline by default (no network here): `wandb sync outputs/**/wandb/offline-run-*` later.
# MAMMOTH_WANDB_OFFLINE=false goes online (oc.decode turns the text into a bool; "false" alone is truthy).
_target_: lightning.pytorch.loggers.WandbLogger
project: mammoth
name: ${experiment_name}
group: null                  # null: the table (`table=`) when set, else experiment_name (training/wandb_run.py)
job_type: train

offline: ${oc.decode:${oc.env:MAMMOTH_WANDB_OFFLINE,true}}
save_dir: ${paths.output_dir}
log_model: false
