# @package model.fusion
# One router per modality over a shared expert pool (FuseMoE).
router: per_modality
