"""``model.frozen``: named policy parts keep their weights and BatchNorm statistics through training."""

import pytest
import torch

from mammoth.models.builder import build_policy
from mammoth.training.module import MammothModule

from .helpers import compose_config, small_model_overrides, synthetic_batch


def _state(part: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in part.state_dict().items()}


def _changed(before: dict[str, torch.Tensor], part: torch.nn.Module) -> list[str]:
    after = part.state_dict()
    return [k for k, v in before.items() if v.is_floating_point() and not torch.equal(v, after[k])]


@pytest.mark.parametrize("frozen", [[], ["goal_encoder"]])
def test_a_frozen_goal_encoder_keeps_weights_and_batchnorm_statistics_through_optimizer_steps(frozen):
    cfg = compose_config([*small_model_overrides(), "masking=none", f"model.frozen=[{','.join(frozen)}]"])
    torch.manual_seed(0)
    # no .train() call: Lightning's fit loop keeps the modes a module was built with (it never calls train())
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema)
    goal, rgb = _state(module.policy.goal_encoder), _state(module.policy.encoders["rgb"])
    opt = torch.optim.AdamW(module.trainable_parameters(), lr=1e-2)
    batch = synthetic_batch(4)
    batch["goal_available"] = torch.ones_like(batch["goal_available"])
    for _ in range(2):
        opt.zero_grad()
        module.losses(batch)["loss"].backward()
        opt.step()
    assert _changed(rgb, module.policy.encoders["rgb"]), "an unfrozen encoder must train"
    moved = _changed(goal, module.policy.goal_encoder)
    if frozen:
        assert moved == [], f"frozen goal encoder changed: {moved[:3]}"
        assert not module.policy.goal_encoder.training and module.policy.training
        ids = {id(p) for p in module.trainable_parameters()}
        assert not any(id(p) in ids for p in module.policy.goal_encoder.parameters())
        # the EMA copy (built from the policy) is frozen the same way
        assert not module.eval_policy.train().goal_encoder.training
    else:
        assert any("running_mean" in k for k in moved) and any("weight" in k for k in moved)


def test_an_unknown_frozen_part_is_refused_by_name():
    cfg = compose_config([*small_model_overrides(), "model.frozen=[goal_encodr]"])
    with pytest.raises(ValueError, match="goal_encodr.*goal_encoder"):
        build_policy(cfg.model)
    cfg = compose_config([*small_model_overrides(), "encoder/goal=none", "model.frozen=[goal_encoder]"])
    with pytest.raises(ValueError, match="does not have") as err:
        build_policy(cfg.model)
    assert "encoders.rgb" in str(err.value) and "goal_encoder'" not in str(err.value).split("parts:")[1]
