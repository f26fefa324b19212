# @package model.fusion
# NoMaD's observation/goal transformer (Sridhar et al.; their NoMaD_ViNT): context tokens + goal token with a
# fixed sinusoidal position encoding, 4 pre-norm encoder layers, 4 heads, GELU, feed-forward 4x the token size,
# dropout 0.1, no final norm, mean over the tokens that take part. No readout token, no learned type/time
# embeddings (mammoth.models.nomad).
type: nomad
depth: 4
heads: 4
hidden: 1024
dropout: 0.1
