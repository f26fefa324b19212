# @package _global_
# Same code path at laptop-CPU scale: minutes, not hours. Numbers from it are labelled "smoke".
trainer:
  max_epochs: 2
  limit_val_batches: 4
data:
  batch_size: 8
