# @package model.fusion
# Dense transformer (Modified-NoMaD / NoMaD): self-attention + dense MLP, same depth and width.
type: transformer
depth: 4
heads: 4
hidden: 1024
dropout: 0.1
pooling: mean               # context: mean of the valid fused tokens (NoMaD's, kept by the paper) or readout (the
                            # never-masked readout token's state, which attention can weigh by sensor)
