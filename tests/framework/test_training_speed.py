"""Training-speed levers (issue 13) give the loss and gradients of the plain path.

* PointPillars' folded training pillar net (BatchNorm on batch statistics from the 9 x 9 covariance, per-pillar
  max with a winners-only backward) == the decorated net: canvas, gradients, running statistics, ties included.
Tolerances are float32 rounding (relative 1e-4); gradients are compared on a smooth loss of the canvas, since
the backbone's max-pool routes its gradient to one cell and float32 noise alone can move that choice.
"""

from __future__ import annotations

import copy

import pytest
import torch

from mammoth.models.encoders.pointpillars import PointPillarsEncoder


def _scan(seed: int, n: int = 4000, frames: int = 3):
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(n, 4, generator=g) * torch.tensor([30.0, 40.0, 5.0, 1.0]) - torch.tensor([2.0, 20.0, 2.5, 0.0])
    frame = torch.randint(0, frames, (n,), generator=g)
    pts = torch.cat([pts, pts[:300]])  # exact duplicates: tied maxima, split like amax's own backward
    pts[7, 1] = float("nan")  # cropped
    return pts, torch.cat([frame, frame[:300]])


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-12))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_folded_training_pillars_equal_decorated(seed):
    torch.manual_seed(seed)
    fast = PointPillarsEncoder(embed_dim=16, pillar_channels=8, backbone_channels=(8, 16)).train()
    with torch.no_grad():  # negative BN scales too: the folded max must turn into a min
        fast.pfn_norm.weight.normal_()
        fast.pfn_norm.bias.normal_()
    plain = copy.deepcopy(fast)
    plain.train_pillars = "decorated"
    pts, frame = _scan(seed)
    weights = torch.randn(3, 8, *fast.grid_shape)
    canvases = []
    for enc in (fast, plain):
        canvas = enc.bev(pts, frame, 3)
        (canvas * weights).sum().backward()
        canvases.append(canvas.detach())
    assert canvases[1].abs().max() > 0
    assert _rel(canvases[0], canvases[1]) < 1e-5
    for (name, p), q in zip(fast.named_parameters(), plain.parameters()):
        if q.grad is not None:
            assert _rel(p.grad, q.grad) < 1e-4, name
    for key in ("running_mean", "running_var", "num_batches_tracked"):
        a, b = getattr(fast.pfn_norm, key), getattr(plain.pfn_norm, key)
        assert torch.allclose(a.float(), b.float(), rtol=1e-5, atol=1e-6), key


def test_folded_training_pillars_gradient_through_the_encoder():
    """End to end through the backbone: the token and the pillar-net gradients agree to float32 noise."""
    torch.manual_seed(3)
    fast = PointPillarsEncoder(embed_dim=16, pillar_channels=8, backbone_channels=(8, 16)).train()
    plain = copy.deepcopy(fast)
    plain.train_pillars = "decorated"
    pts, frame = _scan(3)
    outs = []
    for enc in (fast, plain):
        y = enc(pts, frame, 3)
        y.square().mean().backward()
        outs.append(y.detach())
    assert _rel(outs[0], outs[1]) < 1e-4
    assert _rel(fast.pfn.weight.grad, plain.pfn.weight.grad) < 1e-2  # max-pool routing noise, see module doc


def test_pillars_stay_fp32_under_bf16_autocast():
    enc = PointPillarsEncoder(embed_dim=16, pillar_channels=8, backbone_channels=(8, 16)).train()
    pts, frame = _scan(4)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        canvas = enc.bev(pts, frame, 3)
    assert canvas.dtype == torch.float32


def test_unknown_training_pillar_path_is_rejected():
    with pytest.raises(ValueError, match="train_pillars"):
        PointPillarsEncoder(train_pillars="fast")
