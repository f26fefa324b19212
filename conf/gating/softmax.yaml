# @package model.fusion
# Classic linear-softmax gating (Table IV "Softmax gating"). Its router starts with the Laplace router's gate
# entropy (model.fusion.router_init: matched, conf/fusion/moe.yaml), so the row differs from MAMMOTH in the gating only.
gating: softmax
