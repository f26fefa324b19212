"""DDPM step against diffusers, action normalisation, and the combined loss."""

import torch
from diffusers import DDPMScheduler
from hypothesis import given, settings
from hypothesis import strategies as st

from mammoth.models.actions import ActionCodec
from mammoth.models.heads.generative import DDPMHead, masked_mse
from mammoth.training.module import MammothModule

from .helpers import compose_config, small_model_overrides, synthetic_batch


def test_ddpm_reverse_step_equals_diffusers():
    head = DDPMHead(3, 8, 16, down_dims=(16, 32, 64), step_embed_dim=16)
    sched = DDPMScheduler(num_train_timesteps=10, beta_schedule="squaredcos_cap_v2", clip_sample=True)
    sched.set_timesteps(10)
    x = torch.randn(5, 8, 3)
    for t in sched.timesteps.tolist():
        eps = torch.randn(5, 8, 3)
        g = torch.Generator().manual_seed(t)
        ref = sched.step(eps, t, x, generator=g).prev_sample
        noise = torch.randn(5, 8, 3, generator=torch.Generator().manual_seed(t))
        ours = head.step(eps, t, x, noise)
        assert torch.allclose(ours, ref, atol=1e-5), t
        x = ref


def test_sampling_is_reproducible_with_explicit_noise():
    torch.manual_seed(0)
    head = DDPMHead(3, 8, 16, down_dims=(16, 32, 64), step_embed_dim=16).eval()
    cond = torch.randn(2, 16)
    noise = torch.randn(head.noise_shape_steps, 2 * 8, 8, 3)
    assert torch.equal(head.sample(cond, 8, noise=noise), head.sample(cond, 8, noise=noise))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), heuristic=st.booleans())
def test_action_codec_round_trip(seed, heuristic):
    g = torch.Generator().manual_seed(seed)
    steps = (torch.rand(3, 8, 2, generator=g) - 0.5) * 0.9  # within +-0.45 m per step < max_step
    waypoints, cost = steps.cumsum(1), torch.rand(3, 8, generator=g)
    codec = ActionCodec(0.5, heuristic)
    z = codec.encode(waypoints, cost)
    assert z.shape[-1] == (3 if heuristic else 2) and z.abs().max() <= 1
    w2, c2 = codec.decode(z)
    assert torch.allclose(w2, waypoints, atol=1e-5)
    assert (c2 is None) != heuristic and (c2 is None or torch.allclose(c2, cost, atol=1e-6))


def test_masked_mse_ignores_unweighted_samples():
    pred, target = torch.zeros(4, 3), torch.ones(4, 3)
    target2 = target.clone()
    target2[1] = 100
    w = torch.tensor([1.0, 0.0, 1.0, 1.0])
    assert masked_mse(pred, target, w) == masked_mse(pred, target2, w) == 1.0


def _module(extra=()):
    cfg = compose_config([*small_model_overrides(), *extra])
    torch.manual_seed(0)
    return MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema)


def test_distance_loss_counts_goal_conditioned_samples_only():
    module = _module(["model.masking.goal_p=0.0"])
    batch = synthetic_batch(6)
    batch["goal_available"] = torch.tensor([True, True, False, True, False, True])
    torch.manual_seed(1)
    base = module.losses(batch)["dist"]
    batch["distance"][~batch["goal_available"]] += 1000.0
    torch.manual_seed(1)
    assert torch.isclose(module.losses(batch)["dist"], base)


def test_moe_balance_loss_reaches_the_total_loss():
    module = _module()
    terms = module.losses(synthetic_batch(4))
    assert terms["moe"] > 0
    terms["loss"].backward()
    router = module.policy.fusion.layers[0].ffn.router.weight
    assert router.grad is not None and router.grad.abs().sum() > 0
    # The total is exactly alpha*L_dist + (1-alpha)*beta*L_diff + (1-beta)*L_MoE with L_MoE = lambda_aux * aux:
    # with the same random draws, raising lambda_aux raises the total by (1-beta) * the added MoE term.
    batch = synthetic_batch(4)
    torch.manual_seed(3)
    a = module.losses(batch)
    module.hparams.loss["lambda_aux"] = 3.0
    torch.manual_seed(3)
    b = module.losses(batch)
    beta = module.hparams.loss["beta"]
    assert torch.isclose(b["moe"], 3.0 * a["moe"], rtol=1e-5)
    assert torch.isclose(b["loss"] - a["loss"], (1 - beta) * (b["moe"] - a["moe"]), rtol=1e-4, atol=1e-7)


def test_training_step_skips_non_finite_loss():
    module = _module()
    batch = synthetic_batch(4)
    batch["waypoints"][0, 0, 0] = float("nan")
    before = [p.clone() for p in module.policy.parameters()]
    # A finite zero loss over every parameter (not None: with DDP every rank must still run backward) ...
    loss = module.training_step(batch, 1)
    assert loss is not None and bool(torch.isfinite(loss)) and float(loss) == 0.0 and module._skipped_step
    loss.backward()
    module.on_after_backward()
    # ... whose gradients are dropped, so AdamW leaves weights, moments and weight decay alone.
    assert all(p.grad is None for p in module.policy.parameters())
    opt = torch.optim.AdamW(module.policy.parameters(), lr=1e-2, weight_decay=0.1)
    opt.step()
    assert not opt.state
    assert all(torch.equal(a, b) for a, b in zip(before, module.policy.parameters()))


def test_plan_regression_is_off_by_default_and_adds_exactly_its_weighted_term():
    assert _module().plan_head is None  # the paper's loss
    module = _module(["loss.lambda_plan=0.5"])
    batch = synthetic_batch(4)
    torch.manual_seed(5)
    terms = module.losses(batch)
    paper = _module()
    paper.load_state_dict(module.state_dict(), strict=False)  # same policy weights, no plan head
    torch.manual_seed(5)
    base = paper.losses(batch)
    assert torch.isclose(terms["loss"] - base["loss"], 0.5 * terms["plan"], rtol=1e-4, atol=1e-7)
    terms["loss"].backward()
    # It trains the head and, through the fused context, the encoders; the EMA policy has no plan head.
    assert module.plan_head[0].weight.grad.abs().sum() > 0
    assert next(module.policy.encoders["rgb"].parameters()).grad is not None
    assert not any("plan" in k for k in module.eval_policy.state_dict())
    assert {id(p) for p in module.plan_head.parameters()} <= {id(p) for p in module.trainable_parameters()}


def test_plan_regression_rejects_a_negative_weight():
    import pytest

    with pytest.raises(ValueError, match="lambda_plan"):
        _module(["loss.lambda_plan=-1"])


def test_scale_gradient_keeps_the_value_and_scales_the_gradient():
    from mammoth.training.module import scale_gradient

    for factor in (0.0, 0.25, 1.0):
        x = torch.randn(3, 4, requires_grad=True)
        y = scale_gradient(x, factor)
        assert torch.equal(y, x)
        if factor == 0.0:  # detached: nothing flows back at all
            assert not y.requires_grad
            continue
        (y * torch.arange(12.0).view(3, 4)).sum().backward()
        torch.testing.assert_close(x.grad, factor * torch.arange(12.0).view(3, 4))


def test_diffusion_context_grad_changes_only_what_the_denoising_loss_sends_to_the_encoders():
    import pytest

    batch = synthetic_batch(4)
    grads = {}
    for factor in (1.0, 0.0):
        module = _module([f"loss.diffusion_context_grad={factor}"])
        torch.manual_seed(5)
        terms = module.losses(batch)
        terms["diff"].backward()
        grads[factor] = (terms["diff"].detach(), next(module.policy.encoders["rgb"].parameters()).grad,
                         next(module.policy.head.parameters()).grad.clone())
    torch.testing.assert_close(grads[1.0][0], grads[0.0][0])   # the same loss value
    torch.testing.assert_close(grads[1.0][2], grads[0.0][2])   # the head's own gradient unchanged
    assert grads[1.0][1].abs().sum() > 0 and grads[0.0][1] is None  # the encoders get none at 0
    with pytest.raises(ValueError, match="diffusion_context_grad"):
        _module(["loss.diffusion_context_grad=2"])


def test_geometry_regression_is_off_by_default_and_trains_the_lidar_encoder_only_through_kept_frames():
    from mammoth.training.module import scaled_geometry

    assert _module().geometry_head is None  # the paper's loss
    module = _module(["loss.lambda_geometry=2.0", "masking=none"])
    batch = synthetic_batch(4)
    torch.manual_seed(5)
    terms = module.losses(batch)
    paper = _module(["masking=none"])
    paper.load_state_dict(module.state_dict(), strict=False)  # same policy weights, no geometry head
    torch.manual_seed(5)
    base = paper.losses(batch)
    assert torch.isclose(terms["loss"] - base["loss"], 2.0 * terms["geometry"], rtol=1e-4, atol=1e-6)
    # the target: every kept LiDAR frame's scan features on a unit scale (ranges over max range)
    target = scaled_geometry(batch, module.policy.context, module._geometry, 8.0)
    assert target.shape == (4, module.policy.context, module._geometry.per_frame)
    assert 0.0 <= float(target[..., :module._geometry.sectors].min()) and float(target[..., :module._geometry.sectors].max()) <= 1.0
    terms["geometry"].backward()
    assert module.geometry_head[0].weight.grad.abs().sum() > 0
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.policy.encoders["lidar"].parameters())
    assert all(p.grad is None for p in module.policy.encoders["rgb"].parameters())  # LiDAR tokens only
    assert not any("geometry" in k for k in module.eval_policy.state_dict())
    assert {id(p) for p in module.geometry_head.parameters()} <= {id(p) for p in module.trainable_parameters()}
    import pytest

    with pytest.raises(ValueError, match="lambda_geometry"):
        _module(["loss.lambda_geometry=-1"])
