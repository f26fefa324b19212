# @package model.fusion
# Classic linear-softmax gating (Table IV "Softmax gating").
gating: softmax
