"""The heads-only stage on frozen encoders: the exact standardisation fold, the head training on cached
contexts, and the stage on real batches (the recipe's CLI test runs it as a callback and as a command)."""

import pytest
import torch

from mammoth.models.fusion.transformer import FusionOutput
from mammoth.models.nomad import NoMaDFusion
from mammoth.training.head_stage import (
    ContextCache,
    HeadStageSettings,
    evaluate_heads,
    fold_standardisation,
    run_head_stage,
    train_heads,
)
from mammoth.training.module import MammothModule, warmup_cosine

from .helpers import compose_config, small_model_overrides, synthetic_batch


def _module(fusion: str = "moe") -> MammothModule:
    small = small_model_overrides()
    if fusion == "concat":  # the concat MLP has no depth or heads
        small = [o for o in small if not o.startswith(("model.fusion.depth", "model.fusion.heads"))]
    cfg = compose_config([f"fusion={fusion}", *small])
    torch.manual_seed(0)
    return MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema, {"explore": True}).eval()


def _context(policy, batch) -> torch.Tensor:
    with torch.no_grad():
        return policy.condition(batch, policy.availability(batch), torch.ones_like(batch["goal_available"])).context


@pytest.mark.parametrize("fusion", ["moe", "concat"])
def test_standardisation_folds_exactly_into_the_fusion(fusion):
    policy = _module(fusion).eval_policy
    batch = synthetic_batch(6)
    before = _context(policy, batch)
    with torch.no_grad():
        dist_before = policy.distance_head(before)
    mean = torch.randn(policy.embed_dim)
    std = torch.rand(policy.embed_dim) + 0.1
    assert fold_standardisation(policy, mean, std)
    after = _context(policy, batch)
    torch.testing.assert_close(after, (before - mean) / std, atol=1e-4, rtol=1e-4)
    with torch.no_grad():  # the distance head was compensated: same output on the new context
        torch.testing.assert_close(policy.distance_head(after), dist_before, atol=1e-4, rtol=1e-4)


def test_a_fusion_without_a_last_affine_is_left_alone():
    policy = _module().eval_policy
    policy.fusion = NoMaDFusion(policy.embed_dim, policy.num_tokens, depth=1, heads=2, hidden=32)
    state = {k: v.clone() for k, v in policy.state_dict().items()}
    assert not fold_standardisation(policy, torch.zeros(policy.embed_dim), torch.full((policy.embed_dim,), 2.0))
    assert all(torch.equal(v, policy.state_dict()[k]) for k, v in state.items())


def test_the_shared_schedule_warms_up_then_decays_to_its_floor():
    assert warmup_cosine(0, 100, 10) == pytest.approx(0.1) and warmup_cosine(9, 100, 10) == pytest.approx(1.0)
    assert warmup_cosine(10, 100, 10) == pytest.approx(1.0) and warmup_cosine(100, 100, 10) == pytest.approx(0.0)
    assert warmup_cosine(55, 100, 10) == pytest.approx(0.5)
    assert warmup_cosine(100, 100, 10, floor=0.1) == pytest.approx(0.1)


def _turn_cache(policy, n: int, seed: int) -> ContextCache:
    """Contexts whose first dimension is the label's turn: straight 0.6 forward steps, a lateral step that
    grows with the context's first dimension, cost 0."""
    g = torch.Generator().manual_seed(seed)
    ctx = torch.randn(n, policy.embed_dim, generator=g)
    turn = ctx[:, 0].clamp(-2, 2) / 2  # [-1, 1]
    t = policy.horizon
    x0 = torch.zeros(n, t, policy.codec.dim)
    x0[..., 0] = 0.6
    x0[..., 1] = 0.5 * turn.unsqueeze(-1)
    weight = torch.ones_like(x0, dtype=torch.bool)
    lateral = policy.codec.decode(x0)[0][:, -1, 1]
    return ContextCache(ctx, x0, weight, torch.zeros(n, dtype=torch.bool), torch.zeros(n), lateral, None)


def test_the_heads_learn_a_turn_that_the_frozen_context_carries():
    module = _module()
    policy = module.eval_policy
    train, val = _turn_cache(policy, 512, 0), _turn_cache(policy, 128, 1)
    # measured on this toy: 300 steps learn only the prior (mean-of-samples r 0.10), 600 learn the turn (0.95)
    settings = HeadStageSettings(steps=600, batch_size=64, lr=3e-3, seed=0)
    alpha, beta = float(module.hparams.loss["alpha"]), float(module.hparams.loss["beta"])
    before = evaluate_heads(policy, val, settings, alpha, beta)
    losses = train_heads(policy, train, settings, alpha, beta)
    after = evaluate_heads(policy, val, settings, alpha, beta)
    assert len(losses) == 10 and losses[-1] < 0.5 * losses[0]
    assert abs(before["mean_lateral_r"]) < 0.4
    assert after["mean_lateral_r"] > 0.8 and after["chosen_lateral_r"] > 0.6, (before, after)
    assert after["consensus_lateral_r"] > 0.6  # the sample nearest the mean follows it too
    assert after["diffusion_loss"] < before["diffusion_loss"]


def test_the_stage_trains_only_the_evaluation_policys_heads():
    module = _module()
    live = {k: v.clone() for k, v in module.policy.state_dict().items()}
    shadow = {k: v.clone() for k, v in module.eval_policy.state_dict().items()}
    loader = [synthetic_batch(4, seed=s) for s in range(3)]
    settings = HeadStageSettings(steps=4, batch_size=8, mask_draws=2, seed=0)
    report = run_head_stage(module, loader, loader[:1], settings)
    valid = sum(int(b["action_valid"].sum()) for b in loader)
    assert report["train_contexts"] == 2 * valid and report["standardised"]
    assert ({"chosen_lateral_r", "mean_lateral_r", "consensus_lateral_r", "diffusion_loss"}
            <= set(report["after"]) & set(report["train_after"]))
    assert len(report["loss_by_tenth"]) == 4  # one entry per step when there are fewer than ten
    assert all(torch.equal(v, module.policy.state_dict()[k]) for k, v in live.items())  # live weights untouched
    now = module.eval_policy.state_dict()
    changed = {k.split(".")[0] for k, v in shadow.items() if not torch.equal(v, now[k])}
    assert changed == {"fusion", "head", "distance_head"}  # the fold (fusion's last norm) and the two heads
    assert not any(torch.equal(shadow[k], now[k]) for k in now if k.startswith("head."))


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="head_stage.steps"):
        HeadStageSettings(steps=0)
    with pytest.raises(ValueError, match="head_stage.train_batches"):
        HeadStageSettings(train_batches=0)


def test_evaluation_needs_no_encoder():
    """The held-out figures come from cached contexts alone (FusionOutput without MoE counts)."""
    module = _module()
    policy = module.eval_policy
    cache = _turn_cache(policy, 16, 2)
    pred = policy.predict_from_context(FusionOutput(cache.context, torch.zeros(()), None), 2)
    assert pred.trajectories.shape == (16, 2, policy.horizon, 2)
    out = evaluate_heads(policy, cache, HeadStageSettings(num_samples=2), 1e-4, 0.99)
    assert out["samples"] == 16


def test_a_disabled_stage_does_nothing(tmp_path):
    from mammoth.training.head_stage import HeadStage

    cb = HeadStage(str(tmp_path / "last.ckpt"), str(tmp_path / "head_stage.json"), enabled=False, steps=5)
    cb.on_train_end(None, None)  # would need a trainer and a module if it ran
    assert cb.report is None and not list(tmp_path.iterdir())
