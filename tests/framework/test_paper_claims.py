"""Tests that fail when a claim of the paper stops holding in the code (issue 14, item 9).

Each was run against a broken version to see it fail: every token routed by router 0, training ignoring the
sampled modality drop, DDPM noising with ``(1 - a)`` for ``sqrt(1 - a)`` or ``x0`` as the target, alpha and
beta swapped in the total loss, the chosen candidate taken as the first / the lowest last-step cost.
"""

from __future__ import annotations

import pytest
import torch
from diffusers import DDPMScheduler
from torch import nn

from mammoth.models.builder import build_policy
from mammoth.models.fusion.moe import SparseMoE
from mammoth.models.fusion.transformer import FusionOutput
from mammoth.models.heads.generative import DDPMHead
from mammoth.training.module import MammothModule

from .helpers import compose_config, small_model_overrides, synthetic_batch


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    return build_policy(compose_config(small_model_overrides()).model).eval()


def _all_kept(policy, batch):
    keep = policy.availability(batch).clone()
    keep[:] = True
    return keep


# ------------------------------------------------------------------------------- per-modality routing
def test_each_modality_is_routed_by_its_own_router(policy):
    """Perturbing router r changes the output iff modality r takes part; all on router 0 fails both ways."""
    batch = synthetic_batch(3, seed=4)
    keep, goal_keep = _all_kept(policy, batch), batch["goal_available"]
    moes = [layer.ffn for layer in policy.fusion.layers if isinstance(layer.ffn, SparseMoE)]
    with torch.no_grad():
        out = policy.condition(batch, keep, goal_keep)
        # dispatch counts per router: top_k per valid token of that modality
        for r in range(len(policy.modalities)):
            assert torch.all(out.expert_counts[:, r].sum(-1) == moes[0].top_k * keep[:, r].sum())
        for r, m in enumerate(policy.modalities):
            masked = keep.clone()
            masked[:, r] = False
            base_all, base_masked = out.context, policy.condition(batch, masked, goal_keep).context
            saved = [moe.router.weight[r].clone() for moe in moes]
            g = torch.Generator().manual_seed(r)
            for moe in moes:
                moe.router.weight[r] += torch.randn(moe.router.weight[r].shape, generator=g)
            try:
                changed_all = policy.condition(batch, keep, goal_keep).context
                changed_masked = policy.condition(batch, masked, goal_keep).context
            finally:
                for moe, w in zip(moes, saved):
                    moe.router.weight[r] = w
            assert (changed_all - base_all).abs().max() > 1e-4, f"router {r} does not route {m} tokens"
            assert (changed_masked - base_masked).abs().max() == 0.0, f"router {r} routes tokens other than {m}'s"


# ------------------------------------------------------------------------------- modality drop in training
def _module(extra=()):
    cfg = compose_config([*small_model_overrides(), *extra])
    torch.manual_seed(0)
    return MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema)


def test_training_applies_the_sampled_modality_drop():
    module = _module()
    lidar = module.policy.modalities.index("lidar")
    batch = synthetic_batch(4, seed=2)
    changed = dict(batch, lidar_points=batch["lidar_points"] * 3 + 1)

    def losses_with(drop_lidar: bool, b):
        def sample(n, device="cpu", generator=None):
            drop = torch.zeros(n, len(module.policy.modalities), dtype=torch.bool)
            drop[:, lidar] = drop_lidar
            return drop, torch.zeros(n, dtype=torch.bool)

        module.dropout.sample = sample
        torch.manual_seed(7)
        return module.losses(b)

    dropped, dropped_changed = losses_with(True, batch), losses_with(True, changed)
    assert dropped["loss"] == dropped_changed["loss"] and dropped["masked_fraction"] > 0
    kept, kept_changed = losses_with(False, batch), losses_with(False, changed)
    assert kept["loss"] != kept_changed["loss"]  # the check above can tell: LiDAR does reach the loss


# ------------------------------------------------------------------------------- DDPM training target
class _OracleEpsilon(nn.Module):
    """Recovers the true noise from ``x_t`` with diffusers' schedule: a correct loss is then exactly ~0."""

    def __init__(self, x0: torch.Tensor) -> None:
        super().__init__()
        self.x0, self.seen_t = x0, []
        self.ab = DDPMScheduler(num_train_timesteps=10, beta_schedule="squaredcos_cap_v2").alphas_cumprod

    def forward(self, xt: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        self.seen_t += t.tolist()
        a = self.ab[t].view(-1, 1, 1).to(xt.dtype)
        return (xt - a.sqrt() * self.x0) / (1 - a).sqrt()


class _Blind(nn.Module):
    def forward(self, xt: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(xt)


def test_ddpm_forward_noising_and_epsilon_target_match_diffusers():
    head = DDPMHead(2, 8, 16, down_dims=(16, 32, 64), step_embed_dim=16)
    x0 = torch.rand(512, 8, 2) * 2 - 1
    head.net = _OracleEpsilon(x0)
    torch.manual_seed(0)
    loss = head.loss(torch.zeros(512, 16), x0, torch.ones(512, 8, 2))
    assert loss < 1e-9, "x_t is not sqrt(a_t) x0 + sqrt(1 - a_t) eps with epsilon as the target"
    assert set(head.net.seen_t) == set(range(10))  # every step t in [0, T) is trained
    head.net = _Blind()
    torch.manual_seed(0)
    blind = head.loss(torch.zeros(512, 16), x0, torch.ones(512, 8, 2))
    assert 0.9 < blind < 1.1  # the target is unit-variance noise (x0 here has variance 1/3)


# ------------------------------------------------------------------------------- loss weights
def test_alpha_weighs_the_distance_term_and_beta_the_diffusion_term():
    """Gradients: the distance head sees only alpha * L_dist, the U-Net only (1 - alpha) * beta * L_diff."""
    alpha, beta = 0.3, 0.8
    module = _module([f"loss.alpha={alpha}", f"loss.beta={beta}", "model.masking.goal_p=0.0"])
    torch.manual_seed(1)
    terms = module.losses(synthetic_batch(4, seed=3))
    dist_w = module.policy.distance_head[-1].bias  # the weight's inputs may all be ReLU-dead in a tiny head
    unet_w = module.policy.head.net.final[1].weight
    g_total_dist, g_total_unet = torch.autograd.grad(terms["loss"], [dist_w, unet_w], retain_graph=True)
    (g_dist,) = torch.autograd.grad(terms["dist"], [dist_w], retain_graph=True)
    (g_diff,) = torch.autograd.grad(terms["diff"], [unet_w], retain_graph=True)
    assert g_dist.abs().sum() > 0 and g_diff.abs().sum() > 0
    # fp32 rounding: the two graphs accumulate the same products in a different order, so an element near 0
    # can differ by ~1e-5 of its own size; the tolerance is set by the gradient's scale, far below the 20%
    # a wrong weight (1 - alpha instead of (1 - alpha) * beta) would make
    for got, want in ((g_total_dist, alpha * g_dist), (g_total_unet, (1 - alpha) * beta * g_diff)):
        assert torch.allclose(got, want, rtol=1e-5, atol=1e-6 * float(want.abs().max()))


# ------------------------------------------------------------------------------- ranking
def test_the_candidate_with_the_lowest_mean_cost_is_chosen(policy, monkeypatch):
    """Hand-made candidates: the lowest mean cost is neither the first, nor the lowest at any single step."""
    cost = torch.tensor([
        [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.95],  # mean 0.1625, lowest first and middle steps
        [0.20, 0.20, 0.20, 0.20, 0.20, 0.20, 0.20, 0.00],  # mean 0.175, lowest last step
        [0.10, 0.15, 0.15, 0.15, 0.15, 0.15, 0.15, 0.15],  # mean 0.14375: the one to choose
        [0.90, 0.90, 0.90, 0.90, 0.90, 0.90, 0.90, 0.90],
    ])
    xy = torch.stack([torch.full((8, 2), 0.1 * (i + 1)) for i in range(4)])  # candidate i steps 0.1 (i+1) units
    z = torch.cat([xy, (2 * cost - 1).unsqueeze(-1)], dim=-1).unsqueeze(0)  # [1, 4, 8, 3] normalised
    monkeypatch.setattr(policy.head, "sample", lambda context, n, noise=None, generator=None: z)
    fused = FusionOutput(torch.zeros(1, policy.embed_dim), torch.zeros(()), None)
    pred = policy.predict_from_context(fused, 4)
    assert pred.chosen_index.tolist() == [2]
    step = policy.codec.step_m
    expected = torch.full((8, 2), 0.3 * step).cumsum(0)
    assert torch.allclose(pred.chosen[0], expected, atol=1e-6)
