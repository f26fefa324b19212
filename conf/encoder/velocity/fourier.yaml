# @package model.encoders.velocity
# Fourier features of the speed norm, then an MLP (IRisPath's encoding). The octaves 2^j pi / max_speed run
# from the speed range down to `resolution` (8 octaves here, top 40 rad per m/s): the old fixed 16 octaves
# reached 3.4e4 rad per m/s, i.e. features that flip sign every 0.1 mm/s and only alias odometry noise.
_target_: mammoth.models.encoders.velocity.FourierVelocityEncoder
embed_dim: ${model.embed_dim}
num_frequencies: null        # null = from the range below; a number overrides (older checkpoints: 16)
max_speed: 10.0              # m/s: the top of the speed range (ATV platforms reach 5-8 m/s, the simulator 1.2)
resolution: 0.05             # m/s: the finest speed difference the features resolve
hidden: 256
