"""Issue 14, label side of the model: unknown costs leave the cost channel of the loss, the checkpoint carries
the training data's waypoint normalisation, missing depth is unavailable, velocity octaves fit the speed range."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from framework.helpers import compose_config, small_model_overrides, synthetic_batch
from mammoth.models.actions import ActionCodec
from mammoth.models.builder import build_policy
from mammoth.models.encoders.velocity import FourierVelocityEncoder
from mammoth.training.module import MammothModule, load_eval_policy


def _module(extra: list[str] | None = None) -> MammothModule:
    torch.manual_seed(0)
    cfg = compose_config([*small_model_overrides(), *(extra or [])])
    return MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema)


class _FixedOutput(nn.Module):
    """Stands in for the U-Net: returns one leaf tensor, so the loss's gradient per entry can be read."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        super().__init__()
        self.out = nn.Parameter(torch.randn(shape))

    def forward(self, x, t, cond):
        return self.out


@pytest.mark.parametrize("head", ["diffusion", "flow_matching"])
def test_unknown_costs_leave_only_the_cost_channel_out_of_the_loss(head: str) -> None:
    module = _module([f"head={head}"])
    batch = synthetic_batch(6, seed=3)
    batch["action_valid"][:] = True
    batch["cost_valid"][:] = True
    batch["cost_valid"][:3] = False  # samples 0-2: no IMU coverage
    fake = _FixedOutput((6, module.policy.horizon, module.policy.codec.dim))
    module.policy.head.net = fake
    module.losses(batch)["diff"].backward()
    g = fake.out.grad
    assert (g[:3, :, 2] == 0).all(), "the cost channel of samples with unknown cost must not be trained"
    assert (g[:3, :, :2] != 0).all(), "their waypoints still count"
    assert (g[3:] != 0).all()


def test_loss_weights_are_the_old_per_sample_mean_when_every_cost_is_known() -> None:
    from mammoth.models.heads.generative import masked_mse
    from mammoth.training.module import loss_weights

    batch = synthetic_batch(5, seed=1)
    batch["cost_valid"][:] = True
    pred, target = torch.randn(5, 8, 3), torch.randn(5, 8, 3)
    per_sample = ((pred - target) ** 2).flatten(1).mean(1)
    v = batch["action_valid"].float()
    expect = (per_sample * v).sum() / v.sum()
    torch.testing.assert_close(masked_mse(pred, target, loss_weights(batch, 3)), expect)


class _Platform:
    """A datamodule stand-in whose only training dataset is an ATV (8 m/s at 4 Hz: 2 m per step)."""

    def action_normalisation(self) -> list[dict]:
        return [{"name": "atv", "step_m": 2.0}, {"name": "thermal_robot", "step_m": 0.4}]


def test_checkpoint_carries_the_training_normalisation(tmp_path) -> None:
    import lightning

    from mammoth.training.train import resolve_action_normalisation

    cfg = compose_config(small_model_overrides())
    resolve_action_normalisation(cfg, _Platform())
    assert cfg.model.action.step_m == 2.0 and dict(cfg.model.action.platforms) == {"atv": 2.0, "thermal_robot": 0.4}
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema)
    path = tmp_path / "atv.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
                "pytorch-lightning_version": lightning.__version__}, path)
    policy = load_eval_policy(path)
    assert policy.codec.step_m == 2.0
    # full forward steps decode to 8 x 2 m at run time, whatever the default config says
    wp, _ = policy.codec.decode(torch.ones(1, 8, policy.codec.dim))
    assert float(wp[0, -1, 0]) == pytest.approx(16.0)


def test_checkpoints_from_before_name_the_step_max_step_m() -> None:
    cfg = compose_config(small_model_overrides())
    from omegaconf import OmegaConf

    model = OmegaConf.to_container(cfg.model, resolve=True)
    model["action"] = {"max_step_m": 0.5}
    assert build_policy(model).codec.step_m == 0.5


def test_each_sample_decodes_with_its_own_platform_scale() -> None:
    codec = ActionCodec(0.3, heuristic=False)
    z = torch.ones(2, 4, 8, 2)  # [B, S, T, C]
    wp, _ = codec.decode(z, torch.tensor([0.3, 2.0]))
    assert float(wp[0, 0, -1, 0]) == pytest.approx(2.4) and float(wp[1, 3, -1, 0]) == pytest.approx(16.0)
    with pytest.raises(ValueError, match="> 0"):
        codec.encode(torch.zeros(2, 8, 2), torch.zeros(2, 8), torch.tensor([0.3, 0.0]))


def test_training_batches_use_each_dataset_s_scale() -> None:
    module = _module()
    batch = synthetic_batch(2, seed=0)
    assert module._action_scale(batch) is batch["action_scale"]
    module.hparams.model["action"]["from_data"] = False  # one configured scale for every dataset
    assert module._action_scale(batch) is None


# ------------------------------------------------------------------------------------------ depth
def test_missing_depth_is_unavailable() -> None:
    policy = build_policy(compose_config([*small_model_overrides(), "experiment=flownav"]).model)
    batch = synthetic_batch(3, seed=0)
    d = policy.modalities.index("depth")
    assert policy.availability(batch)[:, d].all()
    batch["depth_available"][1, :2] = False
    avail = policy.availability(batch)
    assert not avail[1, d, :2].any() and avail[1, d, 2:].all() and avail[0, d].all()
    del batch["depth"], batch["depth_available"]
    assert not policy.availability(batch)[:, d].any()  # no depth at all: masked, never an all-zero image


# ------------------------------------------------------------------------------------------ velocity
def test_velocity_octaves_follow_the_speed_range() -> None:
    cfg = compose_config()
    enc_cfg = cfg.model.encoders.velocity
    from hydra.utils import instantiate

    enc = instantiate(enc_cfg)
    top = float(enc.freqs.max())
    assert float(enc.freqs.min()) == pytest.approx(math.pi / float(enc_cfg.max_speed))
    # the fastest feature still has a half period of at least the configured speed resolution
    assert top <= math.pi / float(enc_cfg.resolution) + 1e-6 and top > math.pi / (2 * float(enc_cfg.resolution))
    assert top < 100.0  # the old 16 fixed octaves reached 3.4e4 rad per m/s
    # checkpoints written before keep their architecture
    assert FourierVelocityEncoder(num_frequencies=16, max_speed=3.0).freqs.numel() == 16
