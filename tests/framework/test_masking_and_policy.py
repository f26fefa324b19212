"""Modality dropout statistics, and the mask-and-ignore property of the whole policy."""

import itertools

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mammoth.models.builder import ConfigError, build_policy
from mammoth.models.fusion.transformer import pool_tokens
from mammoth.models.masking import ModalityDropout

from .helpers import compose_config, small_model_overrides, synthetic_batch

MODS = ["rgb", "thermal", "lidar", "velocity"]


def dropout_from(masking: str, modalities=MODS) -> ModalityDropout:
    """The dropout the LightningModule builds from ``conf/masking/<masking>.yaml`` (not literal arguments)."""
    return ModalityDropout.from_config(modalities, compose_config([f"masking={masking}"]).model.masking)


def _combination_shares(joint: torch.Tensor) -> dict[tuple, float]:
    counts: dict[tuple, int] = {c: 0 for c in itertools.product([False, True], repeat=joint.shape[1])}
    for row in joint.tolist():
        counts[tuple(row)] += 1
    return {c: n / joint.shape[0] for c, n in counts.items()}


def test_paper_masking_is_the_literal_reading_with_the_papers_rates():
    """conf/masking/paper.yaml: RGB, LiDAR, velocity each dropped with p = 0.5, all 8 combinations equally
    likely, thermal 0.2 (spared when it is the last modality left), goal 0.5, never all four dropped."""
    d = dropout_from("paper")
    drop, goal = d.sample(80000, generator=torch.Generator().manual_seed(0))
    joint = drop[:, [0, 2, 3]]
    assert (joint.float().mean(0) - 0.5).abs().max() < 0.01
    shares = _combination_shares(joint)
    assert len(shares) == 8 and max(abs(v - 1 / 8) for v in shares.values()) < 0.006
    assert not drop.all(1).any(), "at least one of the four modalities is kept"
    assert abs(drop[:, 1].float().mean() - (0.2 - 0.2 / 8)) < 0.01
    assert abs(drop[~joint.all(1), 1].float().mean() - 0.2) < 0.01  # thermal's own rate where it is not the last
    assert abs(goal.float().mean() - 0.5) < 0.01


def test_subsets_reading_stays_available_by_name():
    """conf/masking/paper_subsets.yaml: p = 0.5 spread over the 6 proper subsets (marginal 0.25 each)."""
    drop, goal = dropout_from("paper_subsets").sample(60000, generator=torch.Generator().manual_seed(0))
    joint = drop[:, [0, 2, 3]]
    assert abs(joint.any(1).float().mean() - 0.5) < 0.01
    assert not joint.all(1).any(), "the subset dropping RGB, LiDAR and velocity together is excluded"
    assert (joint.float().mean(0) - 0.25).abs().max() < 0.01
    hit = _combination_shares(joint[joint.any(1)])
    proper = [v for c, v in hit.items() if any(c) and not all(c)]
    assert len(proper) == 6 and max(abs(v - 1 / 6) for v in proper) < 0.01
    assert abs(drop[:, 1].float().mean() - 0.2) < 0.01
    assert abs(goal.float().mean() - 0.5) < 0.01


def test_literal_reading_without_thermal_never_drops_everything():
    d = dropout_from("paper", ["rgb", "lidar", "velocity"])
    drop, _ = d.sample(70000, generator=torch.Generator().manual_seed(1))
    assert not drop.all(1).any()
    shares = [v for c, v in _combination_shares(drop).items() if not all(c)]
    assert max(abs(v - 1 / 7) for v in shares) < 0.006  # the other 7 combinations stay equally likely


def test_dropout_ignores_modalities_the_policy_lacks_and_rejects_bad_probabilities():
    d = ModalityDropout(["rgb"], ["rgb", "lidar", "velocity"], 0.5, False, {"thermal": 0.2}, 0.5)
    drop, _ = d.sample(1000, generator=torch.Generator().manual_seed(0))
    assert not drop.any(), "with one modality in the group, the only allowed subset would drop all of it"
    drop, _ = dropout_from("paper", ["rgb"]).sample(1000, generator=torch.Generator().manual_seed(0))
    assert not drop.any(), "an RGB-only policy keeps its one modality under the literal reading too"
    with pytest.raises(ValueError, match="independent.thermal"):
        ModalityDropout(MODS, [], 0.0, False, {"thermal": 1.5}, 0.5)


@pytest.fixture(scope="module", params=["mean", "readout"])
def policy(request):
    """The small MAMMOTH policy with each context pooling (model.fusion.pooling)."""
    torch.manual_seed(0)
    cfg = compose_config([*small_model_overrides(), f"model.fusion.pooling={request.param}"])
    return build_policy(cfg.model)


@settings(max_examples=12, deadline=None)
@given(mask=st.lists(st.booleans(), min_size=5, max_size=5), train=st.booleans(), seed=st.integers(0, 1000))
def test_masked_inputs_do_not_change_the_output(policy, mask, train, seed):
    """Max abs difference exactly 0 when a masked modality's (or masked goal's) input changes."""
    policy.train(train)
    batch = synthetic_batch(3, seed=seed)
    b = 3
    keep = policy.availability(batch).clone()
    keep[:, 1] = True  # make every modality available, then mask by the drawn pattern
    for i, m in enumerate(mask[:4]):
        keep[:, i] &= m
    goal_keep = torch.full((b,), mask[4]) & batch["goal_available"]
    other = synthetic_batch(3, seed=seed + 1)
    changed = dict(batch)
    if not mask[0]:
        changed["rgb"] = other["rgb"]
    if not mask[1]:
        changed["thermal"] = other["thermal"]
    if not mask[2]:
        changed["lidar_points"] = batch["lidar_points"] * 3 + 1
    if not mask[3]:
        changed["velocity"] = batch["velocity"] + 5
    if not mask[4]:
        changed["goal_rgb"] = other["goal_rgb"]
    torch.manual_seed(seed)
    a = policy.condition(batch, keep, goal_keep).context
    torch.manual_seed(seed)
    c = policy.condition(changed, keep, goal_keep).context
    assert (a - c).abs().max().item() == 0.0


def test_unmasked_input_does_change_the_output(policy):
    """The converse, so the test above cannot pass by ignoring everything."""
    policy.eval()
    batch = synthetic_batch(2)
    keep = torch.ones(2, 4, 4, dtype=torch.bool)
    goal_keep = torch.ones(2, dtype=torch.bool)
    changed = dict(batch, velocity=batch["velocity"] + 5)
    assert (policy.condition(batch, keep, goal_keep).context - policy.condition(changed, keep, goal_keep).context).abs().max() > 0


def test_everything_masked_still_gives_finite_output(policy):
    policy.eval()
    batch = synthetic_batch(2)
    keep = torch.zeros(2, 4, 4, dtype=torch.bool)
    pred = policy.predict(batch, keep, torch.zeros(2, dtype=torch.bool), num_samples=3)
    assert torch.isfinite(pred.trajectories).all() and torch.isfinite(pred.distance).all()


def test_pooling_reads_the_valid_mean_or_the_readout_token():
    """mean: the average of the valid tokens only; readout: the last (readout) token's state, whatever the rest."""
    g = torch.Generator().manual_seed(0)
    tokens = torch.randn(2, 5, 3, generator=g)
    valid = torch.tensor([[True, False, True, False, True], [False, False, False, False, True]])
    mean = pool_tokens(tokens, valid, "mean")
    assert torch.allclose(mean[0], tokens[0, [0, 2, 4]].mean(0)) and torch.allclose(mean[1], tokens[1, 4])
    assert torch.equal(pool_tokens(tokens, valid, "readout"), tokens[:, -1])


def test_readout_pooling_context_is_the_readout_tokens_fused_state():
    """End to end through the policy: the readout-pooled context is the final LayerNorm of the last token,
    and it differs from the mean-pooled context of the same weights."""
    torch.manual_seed(0)
    cfg = compose_config([*small_model_overrides(), "model.fusion.pooling=readout"])
    p = build_policy(cfg.model).eval()
    batch = synthetic_batch(2)
    keep, goal_keep = torch.ones(2, 4, 4, dtype=torch.bool), torch.ones(2, dtype=torch.bool)
    seen = {}
    p.fusion.norm.register_forward_hook(lambda mod, inp, out: seen.update(normed=out))
    context = p.condition(batch, keep, goal_keep).context
    assert torch.equal(context, seen["normed"][:, -1])
    assert (context - seen["normed"].mean(1)).abs().max() > 1e-3


def test_unknown_pooling_is_refused_with_its_key():
    cfg = compose_config([*small_model_overrides(), "model.fusion.pooling=max"])
    with pytest.raises(ConfigError, match="model.fusion.pooling"):
        build_policy(cfg.model)
