# @package model.fusion
# Dense transformer (Modified-NoMaD / NoMaD): self-attention + dense MLP, same depth and width.
type: transformer
depth: 4
heads: 4
hidden: 1024
dropout: 0.1
