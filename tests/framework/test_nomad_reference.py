"""experiment=nomad is the authors' NoMaD: their randomly initialised weights give the same outputs here.

The reference comes from the authors' own code (robodhruv/visualnav-transformer with diffusion_policy's
ConditionalUnet1D), built outside this repository by ``tools/make_nomad_reference.py`` from fetched copies.
Without that fixture the equivalence tests skip and say how to make it; the checkpoint-format tests below
them run everywhere.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from mammoth.models.builder import build_policy
from mammoth.models.heads.dense_sampler import DenseSampler
from mammoth.models.nomad import (
    NoMaDCheckpointError,
    load_nomad_checkpoint,
    nomad_to_policy_state,
    sinusoidal_positions,
)
from mammoth.training.module import MammothModule

from .helpers import compose_config

REF_DIR = Path(os.environ.get("MAMMOTH_NOMAD_REF", Path.home() / ".cache" / "mammoth" / "nomad_ref"))
FIXTURE = REF_DIR / "nomad_reference.pt"
TOL = 1e-5


@pytest.fixture(scope="module")
def reference():
    if not FIXTURE.is_file():
        pytest.skip(f"no NoMaD reference at {FIXTURE}: fetch robodhruv/visualnav-transformer and "
                    "real-stanford/diffusion_policy, then run tools/make_nomad_reference.py (see its docstring); "
                    "MAMMOTH_NOMAD_REF names the folder")
    return torch.load(FIXTURE, map_location="cpu", weights_only=False)


@pytest.fixture(scope="module")
def nomad_policy():
    return build_policy(compose_config(["experiment=nomad", "init_from=null"]).model).eval()


@pytest.fixture(scope="module")
def loaded(reference, nomad_policy):
    nomad_policy.load_state_dict(nomad_to_policy_state(reference["state_dict"]), strict=True)
    return nomad_policy


def _batch(ref):
    b, k = ref["obs"].shape[:2]
    batch = {"rgb": ref["obs"], "goal_rgb": ref["goal"], "goal_available": torch.ones(b, dtype=torch.bool)}
    keep = torch.ones(b, 1, k, dtype=torch.bool)
    return batch, keep, ref["goal_mask"] == 0


def test_every_authors_weight_has_its_place_and_the_fixed_buffers_agree(reference, nomad_policy):
    state = reference["state_dict"]
    converted = nomad_to_policy_state(state)
    assert set(converted) == set(nomad_policy.state_dict())  # strict: nothing missing, nothing extra
    assert all(converted[k].shape == v.shape for k, v in nomad_policy.state_dict().items())
    pos = state["vision_encoder.positional_encoding.pos_enc"][0]
    assert torch.allclose(nomad_policy.fusion.positions, pos[: nomad_policy.num_tokens], atol=1e-7)
    assert torch.allclose(sinusoidal_positions(pos.shape[0], pos.shape[1]), pos, atol=1e-7)


def test_same_context_and_distances_as_the_authors(reference, loaded):
    batch, keep, goal_keep = _batch(reference)
    with torch.no_grad():
        context = loaded.condition(batch, keep, goal_keep).context
        distance = loaded.distance_head(context).squeeze(-1)
    assert (context - reference["context"]).abs().max() < TOL
    assert (distance - reference["distance"]).abs().max() < TOL


def test_same_noise_predictions_as_the_authors(reference, loaded):
    with torch.no_grad():
        eps = loaded.head.net(reference["sample"], reference["timestep"], reference["context"])
    assert (eps - reference["noise_pred"]).abs().max() < TOL


def test_same_sampled_trajectories_for_the_same_noise(reference, loaded):
    batch, keep, goal_keep = _batch(reference)
    s = reference["num_samples"]
    with torch.no_grad():
        context = loaded.condition(batch, keep, goal_keep).context
        plain = loaded.head.sample(context, s, noise=reference["noise"])
        dense = DenseSampler(loaded.head, loaded.horizon)(context, reference["noise"])
    assert (plain - reference["trajectories"]).abs().max() < TOL
    assert (dense - reference["trajectories"]).abs().max() < TOL


def test_init_from_reads_the_authors_checkpoint_format(reference, nomad_policy, tmp_path):
    path = tmp_path / "nomad.pth"
    torch.save({f"module.{k}": v for k, v in reference["state_dict"].items()}, path)  # as saved from DataParallel
    state = load_nomad_checkpoint(path)
    assert torch.equal(state["head.net.final.1.weight"], reference["state_dict"]["noise_pred_net.final_conv.1.weight"])
    cfg = compose_config(["experiment=nomad", "init_from=null"])
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema)
    module.load_policy_weights(str(path))  # what init_from= calls
    for policy in (module.policy, module.eval_policy):
        assert torch.equal(policy.fusion.encoder.layers[3].linear2.weight,
                           reference["state_dict"]["vision_encoder.sa_encoder.layers.3.linear2.weight"])


def test_loader_refuses_what_is_not_nomad(tmp_path):
    path = tmp_path / "other.pth"
    torch.save({"policy.readout": torch.zeros(3)}, path)
    with pytest.raises(NoMaDCheckpointError, match="not a NoMaD state dict"):
        load_nomad_checkpoint(path)
    with pytest.raises(NoMaDCheckpointError, match="unknown NoMaD entry"):
        nomad_to_policy_state({"vision_encoder.compress_obs_enc.bias": torch.zeros(1), "extra.z": torch.zeros(1)})


def test_nomad_architecture_is_the_authors_not_mammoths(nomad_policy):
    """What the old rewrite got wrong: BatchNorm, a learned FiLM scale, a readout token, kernel 5."""
    p = nomad_policy
    assert p.readout is None and p.type_embed is None and p.num_tokens == 5
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in p.modules())
    assert sum(isinstance(m, torch.nn.GroupNorm) for m in p.encoders["rgb"].modules()) > 40
    assert not p.head.net.cond_predict_scale and p.head.net.down[0][0].film[1].out_features == 64
    assert p.head.net.down[0][0].block1[0].kernel_size == (3,)
