# @package model.encoders.velocity
# Fourier features of the speed norm, then an MLP (IRisPath's encoding).
_target_: mammoth.models.encoders.velocity.FourierVelocityEncoder
embed_dim: ${model.embed_dim}
num_frequencies: 16
max_speed: 3.0
hidden: 256
