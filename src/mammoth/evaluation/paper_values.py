"""The paper's published numbers, typed in from its Tables I-IV (the only hand-entered figures in reports).

Source: Kotian, Subramanyan, Sundaram, "MAMMOTH: A Multi-Modal End-to-End Policy for Off-Road Mobility
Robust to Missing Modality" (../shared/seed/000_cbf7435178e18c5b.txt). ``None`` marks the cells the paper
leaves empty ("-": RGB-only baselines were not run at night, the pretrained encoder not at night).
Units: CR collisions per minute, UB undesirable behaviours (mean count), SR share of goal-reaching runs.
"""

from __future__ import annotations

SOURCE = "MAMMOTH paper (Kotian et al.), Tables I-IV"

# Table I: experiment -> (day CR, day UB, night CR, night UB, day SR)
TABLE1: dict[str, tuple] = {
    "nomad": (1.3, 1.0, None, None, 0.17),
    "nomad_ft": (2.1, 1.7, None, None, 0.20),
    "flownav": (2.0, 2.7, None, None, 0.10),
    "flownav_ft": (1.8, 2.5, None, None, 0.12),
    "concat_fusion": (1.7, 1.6, 1.7, 2.1, 0.14),
    "modified_nomad": (1.6, 1.7, 1.5, 1.3, 0.25),
    "mammoth_no_heuristic": (1.2, 1.9, 1.3, 2.0, 0.33),
    "mammoth": (0.7, 0.6, 0.8, 0.75, 0.33),
}

# Table II: missing modality -> (day CR, day UB, night CR, night UB)
TABLE2: dict[str, tuple] = {
    "rgb": (1.1, 1.0, 0.8, 1.5),
    "thermal": (0.8, 1.0, 0.5, 1.25),
    "lidar": (1.2, 1.5, 0.9, 1.0),
    "velocity": (0.75, 0.75, 0.9, 1.0),
    "none": (0.7, 0.6, 0.8, 0.75),
}

# Table III: available modalities -> (day CR, day UB, night CR, night UB)
TABLE3: dict[str, tuple] = {
    "rgb": (1.5, 1.7, 1.7, 1.2),
    "rgb+thermal": (1.5, 0.8, 1.5, 1.0),
    "rgb+lidar": (0.7, 1.0, 0.7, 1.7),
    "rgb+velocity": (1.6, 1.0, 1.9, 1.7),
    "all": (0.7, 0.6, 0.8, 0.75),
}

# Table IV: experiment -> (day CR, day UB, night CR, night UB)
TABLE4: dict[str, tuple] = {
    "ablation_pretrained": (1.3, 1.0, None, None),
    "ablation_experts_8": (0.8, 1.3, 0.9, 1.8),
    "ablation_experts_32": (1.3, 1.2, 1.1, 1.2),
    "ablation_top2": (1.5, 1.3, 1.8, 1.5),
    "ablation_top8": (1.2, 0.8, 1.4, 1.5),
    "ablation_softmax_gating": (1.0, 0.8, 1.2, 0.75),
    "ablation_joint_router": (1.3, 1.8, 1.3, 1.8),
    "mammoth": (0.7, 0.6, 0.8, 0.75),
}
