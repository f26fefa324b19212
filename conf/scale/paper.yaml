# @package _global_
# The paper's schedule: batch 100 and the epochs each experiment sets (20 for MAMMOTH; 30 + 5 for the
# NoMaD/FlowNav rows). Meant for a GPU: add trainer=gpu.
data:
  batch_size: 100
