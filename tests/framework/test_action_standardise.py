"""``model.action.standardise``: a standardised policy's samples stay within +-sample_clip deviations."""

import pytest
import torch

from mammoth.models.builder import ConfigError, build_policy
from mammoth.training.train import resolve_action_normalisation

from .helpers import compose_config, small_model_overrides


def test_a_standardised_policy_clips_its_samples_at_sample_clip_deviations():
    cfg = compose_config(["experiment=mammoth", *small_model_overrides(), "+model.action.center=[0.8,0.0]",
                          "+model.action.spread=[0.1,0.1]"])
    assert float(cfg.model.action.sample_clip) == 4.0  # the builder's fallback for checkpoints without the key
    policy = build_policy(cfg.model)
    # x: its upper label bound 2.0 lies inside +-4, its lower one (-18) does not; y: +-10 -> +-4; cost [-1, 1]
    torch.testing.assert_close(policy.head.sample_low, torch.tensor([-4.0, -4.0, -1.0]))
    torch.testing.assert_close(policy.head.sample_high, torch.tensor([2.0, 4.0, 1.0]))
    plain = build_policy(compose_config(["experiment=mammoth", *small_model_overrides()]).model)
    assert not plain.codec.standardised and not hasattr(plain.head, "sample_low")  # NoMaD's [-1, 1]


def test_standardise_needs_the_per_dataset_step():
    cfg = compose_config(["experiment=mammoth", "model.action.standardise=true", "model.action.from_data=false"])
    with pytest.raises(ConfigError, match="from_data=true"):
        resolve_action_normalisation(cfg, datamodule=None)
