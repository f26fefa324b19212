# @package model.fusion
# MAMMOTH: 4 layers of self-attention (4 heads) + sparse MoE, 16 experts, top-4 (Implementation Details).
type: moe
depth: 4
heads: 4
hidden: 1024                # expert hidden width (4x the token size, as a transformer FFN)
dropout: 0.1
pooling: mean               # context: mean of the valid fused tokens (NoMaD's, kept by the paper) or readout (the
                            # never-masked readout token's state, which attention can weigh by sensor)
num_experts: 16
top_k: 4
noisy_gating: true          # Shazeer's noisy top-k, training only
noise_eps: 0.01
router_init_std: 1.0        # random, never zero, so experts start untied
router_init: matched        # matched: softmax projections start with the Laplace gate entropy (std 1.0 -> 0.054 at
                            # 256-d), so Table IV's softmax row compares gatings, not a near-hard top-1 router
                            # (top-1 gate 0.92 with a shared std) against a soft one (0.38); shared: the old setting
segment_min_pairs: 1024     # (token, expert) pairs from which per-expert matmuls beat the padded batch (CPU crossover)
router: per_modality        # overwritten by the router group
gating: laplace             # overwritten by the gating group
