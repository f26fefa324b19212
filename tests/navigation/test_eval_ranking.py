"""mammoth-eval's ``ranking=``: a checkpoint drives with another candidate choice, checked by name."""

from __future__ import annotations

import pytest
import torch

from mammoth.evaluation.evaluate import load_driver
from mammoth.models.policy import MammothPolicy


def test_a_checkpoint_drives_with_the_ranking_asked_for(checkpoint):
    own = load_driver(checkpoint)
    assert isinstance(own, MammothPolicy) and own.ranking == "cost"
    policy = load_driver(checkpoint, "consensus")
    assert policy.ranking == "consensus"
    t = torch.arange(1, 9, dtype=torch.float32)
    cands = torch.stack([torch.stack([t, k * t / 8], -1) for k in (0.0, 0.5, 2.0)])[None]
    costs = torch.tensor([[[0.0] * 8, [1.0] * 8, [0.5] * 8]])
    assert policy.rank(cands, costs).tolist() == [1] and own.rank(cands, costs).tolist() == [0]
    with pytest.raises(ValueError, match="allowed"):
        load_driver(checkpoint, "cheapest")
