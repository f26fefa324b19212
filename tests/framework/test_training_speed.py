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


# ------------------------------------------------------------------------------------------ whole model
def _module(overrides: list[str] | None = None):
    from framework.helpers import compose_config, small_model_overrides
    from mammoth.training.module import MammothModule

    cfg = compose_config([*small_model_overrides(), *(overrides or [])])
    torch.manual_seed(0)
    return MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema).train(), cfg


def _loss_and_grads(module, batch, seed: int = 0, autocast: bool = False):
    module.zero_grad(set_to_none=True)
    torch.manual_seed(seed)  # same modality masks, diffusion noise and stochastic depth
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        loss = module.losses(batch)["loss"]
    loss.backward()
    return loss.detach(), {n: p.grad.detach().clone() for n, p in module.policy.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("implementation", ["foreach", "fused"])
def test_adamw_implementations_take_the_same_steps(implementation):
    from framework.helpers import synthetic_batch
    from mammoth.training.module import build_adamw

    module, cfg = _module()
    other = copy.deepcopy(module)
    batch = synthetic_batch(4)
    opts = [build_adamw(m.policy.parameters(), {**cfg.optim, "implementation": impl})
            for m, impl in ((module, "for_loop"), (other, implementation))]
    for step in range(3):
        # the same gradients for both (computed once: conv backward's summation order may vary run to run,
        # and Adam's normalisation turns the rounding of a near-zero gradient into an lr-sized step)
        _loss_and_grads(module, batch, seed=step)
        for p, q in zip(module.policy.parameters(), other.policy.parameters()):
            q.grad = None if p.grad is None else p.grad.clone()
        for opt in opts:
            opt.step()
    for (name, p), q in zip(module.policy.named_parameters(), other.policy.parameters()):
        assert torch.allclose(p, q, rtol=1e-5, atol=1e-6), name
    assert any(not torch.equal(p, q0) for p, q0 in zip(module.policy.parameters(), _module()[0].policy.parameters()))


def test_unknown_adamw_implementation_is_rejected():
    from mammoth.training.module import build_adamw

    with pytest.raises(ValueError, match="optim.implementation"):
        build_adamw([torch.zeros(1, requires_grad=True)], {"lr": 1e-4, "weight_decay": 0.0, "betas": [0.9, 0.999],
                                                          "implementation": "apex"})


def test_bf16_mixed_loss_and_gradients_are_close_to_fp32():
    """bf16 autocast (``trainer.precision=bf16-mixed``) against fp32, same masks and noise: loss within 5%,
    the whole gradient (all parameters as one vector) within cosine 0.85 and relative L2 error 0.6.

    Why these bounds: bf16 keeps 8 mantissa bits (~0.4% per rounding, compounded over ~100 layers); the pillar
    net, BatchNorm statistics and the optimizer stay fp32. Per-tensor bounds do not hold: tensors whose exact
    gradient is ~0 (e.g. biases cancelled by a following BatchNorm) get bf16 rounding noise of any direction
    (worst per-tensor cosine measured -0.24). Measured here: loss 0.8953 vs 0.8772 (2.1%), whole-gradient
    cosine 0.923, relative L2 0.393 (small random-init model; most of that is the near-zero tensors).
    """
    from framework.helpers import synthetic_batch

    module, _ = _module()
    batch = synthetic_batch(4)
    l32, g32 = _loss_and_grads(module, batch)
    l16, g16 = _loss_and_grads(module, batch, autocast=True)
    assert l16.dtype == torch.float32
    assert set(g16) == set(g32)
    v32 = torch.cat([g32[n].flatten() for n in g32])
    v16 = torch.cat([g16[n].flatten() for n in g32])
    cos = float(torch.nn.functional.cosine_similarity(v32, v16, dim=0))
    rel = float((v16 - v32).norm() / v32.norm())
    print(f"bf16 vs fp32: loss {float(l16):.4f} vs {float(l32):.4f}, gradient cosine {cos:.4f}, relative L2 {rel:.4f}")
    assert abs(float(l16 - l32)) <= 0.05 * abs(float(l32))
    assert cos > 0.85
    assert rel < 0.6


def test_sync_batchnorm_keeps_the_decorated_path(monkeypatch):
    """trainer=ddp converts BatchNorm to SyncBatchNorm, whose statistics span ranks: the fold must not bypass it."""
    enc = PointPillarsEncoder(embed_dim=16, pillar_channels=8, backbone_channels=(8, 16)).train()
    enc.pfn_norm = torch.nn.SyncBatchNorm(8)
    called = []
    monkeypatch.setattr(enc, "_pillars_decorated", lambda *a: called.append(1) or torch.zeros(a[-1], 8))
    pts, frame = _scan(5)
    enc.bev(pts, frame, 3)
    assert called


def _layout_pair(make):
    """The same encoder built contiguous and channels-last (the latter loads the former's weights)."""
    torch.manual_seed(0)
    plain = make(False).train()
    fast = make(True).train()
    fast.load_state_dict(plain.state_dict())
    return plain, fast


def _assert_same_function(plain, fast, run) -> None:
    outs = []
    for enc in (plain, fast):
        torch.manual_seed(5)  # the same stochastic-depth draws (torchvision's MBConv blocks, train mode)
        y = run(enc)
        (y * torch.linspace(-1, 1, y.numel()).view_as(y)).sum().backward()
        outs.append(y.detach())
    assert _rel(outs[1], outs[0]) < 1e-4
    # all gradients as one vector: at init some deep layers get gradients ~1e-6 of the largest, which float32
    # rounding alone moves by their own size, so each is measured against the largest gradient
    grads = [torch.cat([p.grad.flatten() for p in enc.parameters() if p.grad is not None]) for enc in (fast, plain)]
    assert grads[1].abs().max() > 0
    assert _rel(grads[0], grads[1]) < 1e-4
    assert float((grads[0] - grads[1]).norm() / grads[1].norm()) < 1e-4
    for (name, a), b in zip(fast.named_buffers(), plain.buffers()):  # BatchNorm running statistics
        assert torch.allclose(a.float(), b.float(), rtol=1e-4, atol=1e-6), name


def test_channels_last_image_encoder_is_the_same_function():
    """model.channels_last: the EfficientNet-B0 token, every gradient and BatchNorm's statistics are those of
    the contiguous layout to float32 rounding; the weights it trains are NHWC."""
    from mammoth.models.encoders.image import EfficientNetEncoder

    plain, fast = _layout_pair(lambda cl: EfficientNetEncoder(in_channels=3, embed_dim=16, channels_last=cl))
    assert fast.features[0][0].weight.is_contiguous(memory_format=torch.channels_last)  # [32, 3, 3, 3]
    assert not plain.features[0][0].weight.is_contiguous(memory_format=torch.channels_last)
    images = torch.randint(0, 255, (6, 3, 96, 96), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    _assert_same_function(plain, fast, lambda enc: enc(images))


def test_channels_last_bev_cnn_is_the_same_function():
    plain, fast = _layout_pair(lambda cl: PointPillarsEncoder(embed_dim=16, pillar_channels=8,
                                                              backbone_channels=(8, 16), channels_last=cl))
    assert fast.backbone[0].weight.is_contiguous(memory_format=torch.channels_last)
    pts, frame = _scan(4)
    _assert_same_function(plain, fast, lambda enc: enc(pts, frame, 3))


def test_checkpoints_load_across_layouts():
    """A state dict saved in one layout loads into the other and gives the same token (eval mode)."""
    from mammoth.models.encoders.image import EfficientNetEncoder

    torch.manual_seed(0)
    fast = EfficientNetEncoder(in_channels=3, embed_dim=8, channels_last=True).eval()
    plain = EfficientNetEncoder(in_channels=3, embed_dim=8, channels_last=False).eval()
    plain.load_state_dict(fast.state_dict())
    assert not plain.features[0][0].weight.is_contiguous(memory_format=torch.channels_last)
    images = torch.rand(2, 3, 96, 96, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        assert _rel(plain(images), fast(images)) < 1e-4


def test_the_layout_does_not_change_the_warm_start_cache_keys(tmp_path):
    """Readouts and goal encoders fitted in either layout are shared: the key ignores model.channels_last."""
    from mammoth.training.goal_warm_start import GoalWarmStart, goal_key
    from mammoth.training.warm_start import LidarWarmStart, readout_key

    (tmp_path / "manifest.json").write_text("{}")
    enc = {"embed_dim": 16, "pool": "spatial"}
    split = {"seed": 0, "val_fraction": 0.15, "unit": "shard"}
    keys = {cl: (readout_key([tmp_path], {**enc, "channels_last": cl}, LidarWarmStart(), split, 8, 0),
                 goal_key([tmp_path], {"batch_size": 16}, {**enc, "channels_last": cl}, GoalWarmStart(), 16, 0))
            for cl in (True, False)}
    assert keys[True] == keys[False]
    assert keys[True][0] == readout_key([tmp_path], enc, LidarWarmStart(), split, 8, 0)  # earlier caches keep theirs
    assert readout_key([tmp_path], {**enc, "pool": "global"}, LidarWarmStart(), split, 8, 0) != keys[True][0]
