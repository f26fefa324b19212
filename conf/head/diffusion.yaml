# @package model.head
# DDPM with the cosine (squaredcos_cap_v2) schedule and T=10; 1-D conditional U-Net (Implementation Details).
_target_: mammoth.models.heads.generative.DDPMHead
num_train_timesteps: 10
beta_schedule: squaredcos_cap_v2
clip_sample: true
down_dims: [64, 128, 256]
kernel_size: 5
n_groups: 8
step_embed_dim: 256
cond_predict_scale: true     # FiLM learns a scale and a bias (NoMaD: false, a bias only; experiment=nomad)
