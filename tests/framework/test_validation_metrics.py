"""Validation metrics: the exploration pass's turn agreement and lateral correlation."""

from types import SimpleNamespace

import pytest
import torch

from mammoth.training.metrics import turn_agreement
from mammoth.training.module import MammothModule

from .helpers import compose_config, small_model_overrides, synthetic_batch


def _straight(lateral_end: list[float]) -> torch.Tensor:
    """Trajectories ``[B, 8, 2]`` 1 m forward whose lateral offset grows linearly to ``lateral_end``."""
    t = torch.linspace(0.125, 1.0, 8)
    end = torch.tensor(lateral_end).unsqueeze(-1)
    return torch.stack([t.expand(len(lateral_end), 8), end * t], dim=-1)


def test_turn_agreement_counts_turning_labels_only():
    target = _straight([0.5, -0.6, 0.1, -0.2, 0.9])     # the last two within +-0.3 m do not turn ... except 0.9
    pred = _straight([0.2, 0.4, -0.5, 0.3, -0.01])
    agree = turn_agreement(pred, target, threshold_m=0.3)
    assert agree.tolist() == [1.0, 0.0, 0.0]              # 0.5 -> left ok, -0.6 -> left wrong, 0.9 -> right wrong
    assert turn_agreement(pred, target, threshold_m=1.0).numel() == 0
    with pytest.raises(ValueError, match="must be >= 0"):
        turn_agreement(pred, target, threshold_m=-0.1)


def _module(validation):
    cfg = compose_config(small_model_overrides())
    torch.manual_seed(0)
    return MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema, validation).eval()


def test_validation_logs_the_goal_masked_pass():
    module = _module({"explore": True, "turn_threshold_m": 0.0})
    batch = synthetic_batch(6)
    with torch.no_grad():
        module.validation_step(batch, 0)
    m = module.val_metrics
    assert m["explore_ade"].update_count == 1 and m["explore_lateral_r"].update_count == 1
    assert m["explore_turn_agreement"].update_count == 1  # threshold 0: every label with a lateral offset turns
    r = float(m["explore_lateral_r"].compute())
    assert -1.0 <= r <= 1.0
    off = _module({"explore": False})
    with torch.no_grad():
        off.validation_step(batch, 0)
    assert off.val_metrics["explore_ade"].update_count == 0 and off.val_metrics["ade"].update_count == 1


def test_distance_correlation_is_logged_beside_its_mse(monkeypatch):
    """val/dist_r correlates the predicted temporal distance with the label over the goal-conditioned samples,
    so a head that predicts the labels' mean (MSE = their variance) shows r near 0, not a small error."""
    module = _module({"explore": False})
    batch = synthetic_batch(6)
    batch["goal_available"] = torch.tensor([True, True, False, True, True, True])
    batch["distance"] = torch.tensor([0.0, 4.0, 9.0, 12.0, 17.0, 20.0])
    seen = []
    metric = module.val_metrics["dist_r"]
    real_update = metric.update
    monkeypatch.setattr(metric, "update", lambda p, t: (seen.append((p.clone(), t.clone())), real_update(p, t))[1])
    with torch.no_grad():
        module.validation_step(batch, 0)
    (pred, label), = seen
    assert label.tolist() == [0.0, 4.0, 12.0, 17.0, 20.0]  # the sample without a goal is left out
    expected = torch.corrcoef(torch.stack([pred, label]))[0, 1]
    assert float(metric.compute()) == pytest.approx(float(expected), abs=1e-5)


def test_exploration_pass_masks_the_goal(monkeypatch):
    """The exploration pass runs the policy with every goal masked, the goal-conditioned pass with the goals
    the batch has."""
    module = _module({"explore": True})
    batch = synthetic_batch(4)
    batch["goal_available"] = torch.tensor([True, True, False, True])
    policy, seen, encoded = module.eval_policy, [], []
    real_with_goal, real_encode = policy._with_goal, policy.encode_all_frames

    def spy(b, frame_tokens, keep, goal_keep):
        seen.append(goal_keep.clone())
        return real_with_goal(b, frame_tokens, keep, goal_keep)

    def count(b, keep):
        encoded.append(1)
        return real_encode(b, keep)

    monkeypatch.setattr(policy, "_with_goal", spy)
    monkeypatch.setattr(policy, "encode_all_frames", count)
    with torch.no_grad():
        module.validation_step(batch, 0)
    assert len(seen) == 2 and len(encoded) == 1  # both passes share one encoding of the frames
    assert seen[0].tolist() == [True, True, False, True] and not seen[1].any()


def _samples(lateral_end: torch.Tensor, spread: float = 0.1) -> SimpleNamespace:
    """A prediction whose 4 samples end at ``lateral_end`` +- ``spread`` (mean: ``lateral_end``)."""
    offsets = torch.tensor([-spread, spread, -2 * spread, 2 * spread])
    return SimpleNamespace(trajectories=torch.stack([_straight((lateral_end + o).tolist()) for o in offsets], 1))


@pytest.mark.parametrize("towards", [1.0, -1.0])
def test_goal_effect_measures_whether_the_goal_moves_the_prediction_to_the_label(towards):
    """val/goal_shift_r: +1 when the goal pass moves the samples' mean towards the label by any share of what the
    masked pass misses, -1 when away; goal_shift_m is the size of the move; rows without a goal are left out."""
    module = _module({"explore": True})
    label = torch.tensor([0.4, -0.3, 0.0, 0.2, -0.5, 0.9])
    masked = torch.tensor([0.1, 0.1, 0.1, -0.1, 0.0, 0.3])
    goal = masked + towards * 0.5 * (label - masked)
    batch = {"waypoints": _straight(label.tolist())}
    rows = torch.tensor([True, True, True, True, True, False])
    goal_pred = _samples(goal.clone())
    goal_pred.trajectories[5] += 10.0  # the row without a goal would ruin both figures
    module._validate_goal_effect(goal_pred, _samples(masked), batch, rows)
    m = module.val_metrics
    assert float(m["goal_shift_r"].compute()) == pytest.approx(towards, abs=1e-5)
    assert float(m["goal_shift_m"].compute()) == pytest.approx(float((0.5 * (label - masked)).abs()[:5].mean()), abs=1e-5)
    expected = torch.corrcoef(torch.stack([goal[:5], label[:5]]))[0, 1]
    assert float(m["goal_mean_lateral_r"].compute()) == pytest.approx(float(expected), abs=1e-5)


def test_validation_step_measures_the_goal_effect_on_goal_rows_only():
    module = _module({"explore": True})
    batch = synthetic_batch(6)
    batch["goal_available"] = torch.tensor([True, False, True, True, False, True])
    with torch.no_grad():
        module.validation_step(batch, 0)
    m = module.val_metrics
    assert m["goal_shift_m"].update_count == 1 and m["goal_shift_r"].update_count == 1
    assert int(m["goal_shift_m"].weight) == int((batch["goal_available"] & batch["action_valid"]).sum())
    batch["goal_available"][:] = False  # no goal anywhere: nothing to measure
    fresh = _module({"explore": True})
    with torch.no_grad():
        fresh.validation_step(batch, 0)
    assert fresh.val_metrics["goal_shift_m"].update_count == 0


def test_bad_turn_threshold_is_refused():
    with pytest.raises(ValueError, match="turn_threshold_m"):
        _module({"turn_threshold_m": -1.0})


def test_subset_passes_fuse_only_the_subset_without_encoding_again(monkeypatch):
    """validation.explore_subsets adds a goal-masked pass per modality subset: it keeps only that subset's
    frames, reuses the one encoding, and logs its own turn metrics."""
    module = _module({"explore": True, "turn_threshold_m": 0.0, "explore_subsets": [["lidar", "velocity"]]})
    policy, kept, encoded = module.eval_policy, [], []
    real_with_goal, real_encode = policy._with_goal, policy.encode_all_frames
    monkeypatch.setattr(policy, "_with_goal", lambda b, t, keep, g: (kept.append(keep.clone()),
                                                                    real_with_goal(b, t, keep, g))[1])
    monkeypatch.setattr(policy, "encode_all_frames", lambda b, keep: (encoded.append(1), real_encode(b, keep))[1])
    with torch.no_grad():
        module.validation_step(synthetic_batch(6), 0)
    assert len(encoded) == 1 and len(kept) == 3  # goal pass, goal-masked pass, the subset's goal-masked pass
    rows = [policy.modalities.index(m) for m in ("lidar", "velocity")]
    others = [i for i in range(len(policy.modalities)) if i not in rows]
    assert kept[2][:, others].sum() == 0 and torch.equal(kept[2][:, rows], kept[1][:, rows])
    m = module.val_metrics
    for name in ("explore_lateral_r_lidar_velocity", "explore_mean_lateral_r_lidar_velocity",
                 "explore_turn_agreement_lidar_velocity", "explore_mean_lateral_r", "explore_consensus_lateral_r",
                 "explore_consensus_lateral_r_lidar_velocity"):
        assert m[name].update_count == 1, name


def test_unknown_subset_modality_is_refused():
    with pytest.raises(ValueError, match=r"explore_subsets entry \[.sonar.\]: unknown modality"):
        _module({"explore_subsets": [["sonar"]]})


def test_goal_probe_reports_what_validation_measures():
    """mammoth-goal-probe's figures are the validation step's own metrics over the batches it is given."""
    from mammoth.evaluation.goal_probe import goal_effect

    batches = [synthetic_batch(6, seed=s) for s in range(2)]
    for b in batches:
        b["goal_available"][:] = True
    probe = goal_effect(_module({"explore": True}), batches)
    direct = _module({"explore": True})
    with torch.no_grad():
        for i, b in enumerate(batches):
            direct.validation_step(b, i)
    for name in ("goal_shift_r", "goal_shift_m", "goal_mean_lateral_r", "explore_mean_lateral_r", "ade"):
        assert probe[name] == pytest.approx(float(direct.val_metrics[name].compute()), abs=1e-6), name
    assert probe["batches"] == 2
    assert goal_effect(_module({"explore": True}), batches, max_batches=1)["batches"] == 1
    with pytest.raises(ValueError, match="goal-masked validation pass"):
        goal_effect(_module({"explore": False}), batches)
