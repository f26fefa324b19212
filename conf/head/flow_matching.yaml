# @package model.head
# FlowNav: conditional flow matching, Euler integration with 10 steps.
_target_: mammoth.models.heads.generative.FlowMatchingHead
num_integration_steps: 10
time_scale: 100.0
down_dims: [64, 128, 256]
kernel_size: 5
n_groups: 8
step_embed_dim: 256
cond_predict_scale: true     # FiLM learns a scale and a bias (NoMaD: false, a bias only; experiment=nomad)
