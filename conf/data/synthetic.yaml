# SYNTHETIC random data for tests only (mammoth.data.synthetic): not a dataset, never the default.
_target_: mammoth.data.synthetic.SyntheticDataModule
context: ${model.context}
horizon: ${model.horizon}
batch_size: 4
num_workers: 0
train_size: 16
val_size: 8
image_size: 96
points_per_scan: 256
thermal_available: 0.5
include_depth: true
seed: ${seed}
