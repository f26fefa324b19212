"""Per-term gradient norms: each term reaches only what it depends on, and the weights are the loss's."""

import pytest
import torch

from mammoth.training.loss_balance import balance_table, loss_balance, term_gradient_norms, term_weights
from mammoth.training.module import MammothModule

from .helpers import compose_config, small_model_overrides, synthetic_batch


def _module(overrides: list[str] = ()) -> MammothModule:
    cfg = compose_config([*small_model_overrides(), *overrides])
    torch.manual_seed(0)
    return MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema).train()


def test_terms_reach_only_the_parts_they_depend_on():
    norms = term_gradient_norms(_module(), synthetic_batch(6))
    assert {"dist", "diff", "moe"} <= set(norms)
    assert norms["dist"]["distance_head"] > 0 and norms["dist"]["diffusion_head"] == 0
    assert norms["diff"]["diffusion_head"] > 0 and norms["diff"]["distance_head"] == 0
    assert norms["moe"]["diffusion_head"] == 0 and norms["moe"]["distance_head"] == 0 and norms["moe"]["fusion"] > 0
    # the shared parts hear the distance and the denoising loss alike
    assert norms["dist"]["fusion"] > 0 and norms["diff"]["fusion"] > 0 and norms["dist"]["goal_encoder"] > 0


def test_weighted_norms_are_the_losss_weights_times_the_unweighted():
    batches = [synthetic_batch(6, seed=s) for s in range(2)]
    low = loss_balance(_module(["loss.alpha=0.001"]), batches)
    high = loss_balance(_module(["loss.alpha=0.01"]), batches)
    assert low["weights"]["dist"] == 0.001 and low["weights"]["diff"] == pytest.approx(0.999 * 0.99)
    # same weights of the network, same masks: the unweighted norms agree, the weighted scale with alpha
    for part, v in low["unweighted"]["dist"].items():
        assert high["unweighted"]["dist"][part] == pytest.approx(v, rel=1e-6)
        assert high["weighted"]["dist"][part] == pytest.approx(10 * low["weighted"]["dist"][part], rel=1e-6)
    assert "dist (0.001)" in balance_table(low) and "goal_encoder" in balance_table(low)


def test_term_weights_cover_the_recipes_extra_terms():
    w = term_weights({"alpha": 0.5, "beta": 0.9, "lambda_plan": 2.0}, ["dist", "diff", "moe", "plan"])
    assert w == pytest.approx({"dist": 0.5, "diff": 0.45, "moe": 0.1, "plan": 2.0})
    with pytest.raises(ValueError, match="no batch"):
        loss_balance(_module(), [])
