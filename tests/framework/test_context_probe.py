"""The context probe's maths: a ridge readout fitted on training rows finds a signal that the held-out rows
share, even in a low-variance direction, and finds nothing in noise."""

import pytest
import torch

from mammoth.evaluation.context_probe import pearson, ridge_probe


def _contexts(n: int, signal: bool, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 64, generator=g) * torch.linspace(0.05, 3.0, 64)  # per-dimension spreads differ 60x
    y = torch.randn(n, generator=g)
    if signal:
        x[:, 0] += 0.1 * y  # the turn lives in the smallest-variance dimension (best r 0.89)
    return x, y


def test_ridge_finds_a_low_variance_signal_on_held_out_rows():
    xt, yt = _contexts(400, True, 0)
    xv, yv = _contexts(200, True, 1)
    r = ridge_probe(xt, yt, xv, yv, lam=10.0)
    assert r["val_r"] > 0.75 and r["train_r"] >= r["val_r"] - 0.05


def test_ridge_on_noise_overfits_training_rows_only():
    xt, yt = _contexts(100, False, 0)
    xv, yv = _contexts(200, False, 1)
    r = ridge_probe(xt, yt, xv, yv, lam=1.0)
    assert r["train_r"] > 0.5 and abs(r["val_r"]) < 0.2  # memorised, not carried


def test_pearson_and_bad_penalty():
    a = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert pearson(a, 2 * a + 1) == pytest.approx(1.0) and pearson(a, -a) == pytest.approx(-1.0)
    assert pearson(a, torch.ones(4)) == 0.0
    with pytest.raises(ValueError, match="must be > 0"):
        ridge_probe(torch.zeros(3, 2), torch.zeros(3), torch.zeros(3, 2), torch.zeros(3), lam=0.0)


def test_collect_keeps_only_the_requested_sensors():
    from mammoth.evaluation.context_probe import collect
    from mammoth.training.module import MammothModule

    from .helpers import compose_config, small_model_overrides, synthetic_batch

    cfg = compose_config(small_model_overrides())
    torch.manual_seed(0)
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema, {"explore": True}).eval()
    policy = module.eval_policy.eval()
    batch = synthetic_batch(4)
    sub = collect(module, policy, [batch], None, modalities=["lidar", "velocity"])
    keep = policy.availability(batch) & torch.tensor([m in ("lidar", "velocity") for m in policy.modalities]).view(1, -1, 1)
    with torch.no_grad():
        direct = policy.condition(batch, keep, torch.zeros_like(batch["goal_available"])).context
    valid = batch["action_valid"]
    torch.testing.assert_close(sub["ctx"], direct[valid].float())
    assert not torch.allclose(sub["ctx"], collect(module, policy, [batch], None)["ctx"])
    with pytest.raises(ValueError, match="probe modalities"):
        collect(module, policy, [batch], None, modalities=["sonar"])
