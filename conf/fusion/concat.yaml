# @package model.fusion
# Concat-fusion baseline: concatenate every token and mix them with an MLP.
type: concat
hidden: 1024
dropout: 0.1
