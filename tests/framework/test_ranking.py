"""model.ranking: which candidate a policy drives, the same in the eager policy and the config check."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mammoth.models.ranking import RANKINGS, check_ranking, choose, pick


def test_consensus_picks_the_candidate_nearest_the_mean_not_the_cheapest():
    # three candidates turning left by 0.0, 0.4 and 1.0 m; the mean turns by 0.4667: the middle one is nearest
    t = torch.arange(1, 9, dtype=torch.float32)
    cands = torch.stack([torch.stack([t, side * t / 8], -1) for side in (0.0, 0.4, 1.0)])[None]  # [1, 3, 8, 2]
    costs = torch.tensor([[[0.1] * 8, [0.9] * 8, [0.5] * 8]])
    assert choose("consensus", cands, costs).tolist() == [1]
    assert choose("cost", cands, costs).tolist() == [0]
    assert choose("first", cands, costs).tolist() == [0]
    assert choose("cost", cands, None).tolist() == [0]  # no cost channel: sample 0
    assert torch.equal(pick("consensus", cands, costs), cands[:, 1])  # the candidate itself, [B, T, 2]
    two = torch.cat([cands, cands.flip(1)])  # per row: the middle candidate either way round
    assert torch.equal(pick("consensus", two, None), cands[:, 1].expand(2, -1, -1))


def _spread(cands: torch.Tensor) -> torch.Tensor:
    """Each candidate's squared distance to the candidates' mean, [B, N] (float64: no rounding ties)."""
    c = cands.double()
    return ((c - c.mean(1, keepdim=True)) ** 2).sum((-1, -2))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(3, 9), st.integers(1, 3))
def test_consensus_chooses_the_most_central_candidate_whatever_the_order_or_offset(seed, n, b):
    g = torch.Generator().manual_seed(seed)
    cands = torch.randn(b, n, 8, 2, generator=g)
    shuffled = cands[:, torch.randperm(n, generator=g)]
    moved = shuffled + torch.randn(b, 1, 1, 2, generator=g)  # the same offset for every candidate of a row
    rows = torch.arange(b)
    for c in (cands, shuffled, moved):
        spread = _spread(c)
        chosen = spread[rows, choose("consensus", c, None)]
        assert torch.all(chosen <= spread.min(1).values + 1e-4)  # float32 rounding only


def test_unknown_rankings_and_cost_without_a_heuristic_are_refused():
    for r in RANKINGS:
        check_ranking(r, heuristic=True)
    check_ranking("consensus", heuristic=False)
    with pytest.raises(ValueError, match="allowed"):
        check_ranking("best", heuristic=True)
    with pytest.raises(ValueError, match="heuristic"):
        check_ranking("cost", heuristic=False)
