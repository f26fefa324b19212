"""model.dedup_frames: a context frame that several samples share is encoded once, with the same loss and
gradients as encoding every copy (encoders in eval mode, where BatchNorm does not depend on the batch)."""

import pytest
import torch

from mammoth.models.policy import distinct_frames
from mammoth.training.module import MammothModule

from .helpers import compose_config, small_model_overrides, synthetic_batch


def test_distinct_frames_keeps_first_slots_and_copies_back():
    keys = torch.tensor([[5, 6, 7, 8], [6, 7, 8, 9], [-1, -1, 3, 3]])
    idx = torch.tensor([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11])
    src, copy = distinct_frames(keys, idx)
    assert sorted(src.tolist()) == [0, 1, 2, 3, 7, 8, 9, 10]  # first slot of each key; unkeyed slots stay apart
    assert src[copy].tolist() == [0, 1, 2, 3, 1, 2, 3, 7, 8, 9, 10, 10]  # each slot reads its frame's first slot
    same, none = distinct_frames(torch.arange(8).view(2, 4), idx[:8])
    assert none is None and torch.equal(same, idx[:8])
    assert distinct_frames(None, idx)[1] is None


def _overlapping_batch(b: int = 3, k: int = 4) -> dict[str, torch.Tensor]:
    """A synthetic batch whose second sample's context is the first's shifted by one frame (keys to match)."""
    batch = synthetic_batch(b)
    src = list(range(b * k))
    for j in range(k - 1):
        src[k + j] = 1 + j
    src_t = torch.tensor(src)
    for key in ("rgb", "thermal", "velocity"):
        flat = batch[key].flatten(0, 1)
        batch[key] = flat[src_t].view_as(batch[key])
    avail = batch["available"].permute(0, 2, 1).flatten(0, 1)[src_t]
    batch["available"] = avail.view(b, k, -1).permute(0, 2, 1).contiguous()
    pts, frames = [], []
    for slot, s in enumerate(src):
        p = batch["lidar_points"][batch["lidar_frame"] == s]
        pts.append(p)
        frames.append(torch.full((len(p),), slot, dtype=torch.long))
    batch["lidar_points"], batch["lidar_frame"] = torch.cat(pts), torch.cat(frames)
    batch["frame_key"] = src_t.view(b, k)
    return batch


def _losses_and_grads(module: MammothModule, batch) -> tuple[float, dict[str, torch.Tensor]]:
    module.zero_grad(set_to_none=True)
    torch.manual_seed(7)
    loss = module.losses(batch)["loss"]
    loss.backward()
    return float(loss.detach()), {n: p.grad.clone() for n, p in module.policy.named_parameters() if p.grad is not None}


def test_dedup_gives_the_same_loss_and_gradients_with_fewer_encoder_frames():
    cfg = compose_config([*small_model_overrides(), "masking=none"])
    torch.manual_seed(0)
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema).eval()  # BatchNorm on running statistics
    batch = _overlapping_batch()
    seen = []
    hook = module.policy.encoders["rgb"].register_forward_hook(lambda m, i, o: seen.append(i[0].shape[0]))
    module.policy.dedup_frames = True
    loss_d, grads_d = _losses_and_grads(module, batch)
    module.policy.dedup_frames = False
    loss_p, grads_p = _losses_and_grads(module, batch)
    hook.remove()
    kept = int(batch["available"][:, 0].sum())
    assert seen[0] == kept - 3 and seen[1] == kept  # three shared RGB frames encoded once
    assert loss_d == pytest.approx(loss_p, rel=1e-6)
    assert grads_d.keys() == grads_p.keys()
    for name in grads_p:
        assert torch.allclose(grads_d[name], grads_p[name], rtol=1e-4, atol=1e-6), name
