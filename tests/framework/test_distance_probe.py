"""The distance probe's pixel reference: what it measures, and clear errors for inputs it cannot compare."""

import pytest
import torch

from mammoth.evaluation.context_probe import pearson
from mammoth.evaluation.distance_probe import head_figures, pixel_difference_features


def test_pixel_features_of_identical_frames_are_zero_and_grow_with_the_difference():
    g = torch.Generator().manual_seed(0)
    frame = torch.rand(3, 3, 24, 32, generator=g)
    feats = pixel_difference_features(frame, frame, pool=4)
    assert feats.shape == (3, 2 * 3 * 16 + 1) and torch.count_nonzero(feats) == 0
    # a goal further away in time differs more: the last column (mean |current - goal|) ranks the pairs
    shift = torch.tensor([0.0, 0.1, 0.3]).view(3, 1, 1, 1)
    far = pixel_difference_features(frame, (frame + shift).clamp(0, 1), pool=4)[:, -1]
    assert far[0] == 0 and far[0] < far[1] < far[2]
    assert pearson(far, shift.flatten()) > 0.95


def test_pixel_features_refuse_frames_of_different_shapes_or_a_bad_pool():
    a, b = torch.zeros(2, 3, 24, 32), torch.zeros(2, 3, 24, 30)
    with pytest.raises(ValueError, match="must be equal"):
        pixel_difference_features(a, b, pool=4)
    with pytest.raises(ValueError, match="pool 0"):
        pixel_difference_features(a, a, pool=0)


def test_head_figures_of_a_mean_predictor():
    """A head that predicts the labels' mean has r 0 and an error equal to the labels' variance: the
    signature the cpu runs showed (val/dist_mse at the labels' variance)."""
    label = torch.arange(20, dtype=torch.float32)
    f = head_figures({"head": torch.full_like(label, float(label.mean())), "label": label})
    assert f["r"] == 0.0 and f["pred_std"] == 0.0
    assert f["mse"] == pytest.approx(f["label_var"]) and f["label_var"] == pytest.approx(float(label.var(unbiased=False)))
