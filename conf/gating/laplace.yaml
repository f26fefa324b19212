# @package model.fusion
# Logits are minus the Euclidean distance between a token and each expert centre.
gating: laplace
