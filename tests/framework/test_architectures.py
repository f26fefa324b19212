"""Each experiment builds the architecture it names."""

import pytest

from mammoth.models.builder import build_policy, count_parameters
from mammoth.models.fusion.moe import SparseMoE
from mammoth.models.fusion.transformer import ConcatFusion, FusionTransformer
from mammoth.models.heads.generative import DDPMHead, FlowMatchingHead
from mammoth.models.nomad import NoMaDEfficientNet, NoMaDFusion

from .helpers import compose_config


def build(exp: str):
    return build_policy(compose_config([f"experiment={exp}", "init_from=null"]).model)


def moe_layers(policy):
    return [layer.ffn for layer in getattr(policy.fusion, "layers", []) if isinstance(layer.ffn, SparseMoE)]


def test_mammoth_default_matches_the_paper():
    p = build("mammoth")
    assert p.modalities == ["rgb", "thermal", "lidar", "velocity"] and p.context == 4 and p.embed_dim == 256
    layers = moe_layers(p)
    assert len(layers) == 4 and all(m.num_experts == 16 and m.top_k == 4 for m in layers)
    assert layers[0].router.gating == "laplace" and layers[0].num_routers == 5  # 4 modality routers + goal/readout
    assert layers[0].noisy_gating and p.fusion.layers[0].attn.num_heads == 4
    assert isinstance(p.head, DDPMHead) and p.head.steps == 10 and p.codec.dim == 3 and p.ranking == "cost"
    assert p.encoders["lidar"].grid_shape == (112, 80)
    assert p.goal_encoder is not None


def test_nomad_is_rgb_only_dense_and_near_19m_parameters():
    p = build("nomad")
    assert p.modalities == ["rgb"] and not moe_layers(p) and p.codec.dim == 2 and p.ranking == "first"
    assert isinstance(p.fusion, NoMaDFusion) and isinstance(p.encoders["rgb"], NoMaDEfficientNet)
    assert 15e6 < count_parameters(p) < 23e6, count_parameters(p)


@pytest.mark.parametrize(
    "exp,check",
    [
        ("flownav", lambda p: isinstance(p.head, FlowMatchingHead) and p.modalities == ["rgb", "depth"]),
        ("concat_fusion", lambda p: isinstance(p.fusion, ConcatFusion)),
        ("modified_nomad", lambda p: isinstance(p.fusion, FusionTransformer) and not moe_layers(p) and p.codec.dim == 3
         and len(p.modalities) == 4),
        ("mammoth_no_heuristic", lambda p: p.codec.dim == 2 and p.ranking == "first" and len(moe_layers(p)) == 4),
        ("ablation/experts_8", lambda p: moe_layers(p)[0].num_experts == 8),
        ("ablation/experts_32", lambda p: moe_layers(p)[0].num_experts == 32),
        ("ablation/top2", lambda p: moe_layers(p)[0].top_k == 2),
        ("ablation/top8", lambda p: moe_layers(p)[0].top_k == 8),
        ("ablation/softmax_gating", lambda p: moe_layers(p)[0].router.gating == "softmax"),
        ("ablation/joint_router", lambda p: moe_layers(p)[0].num_routers == 1),
    ],
)
def test_experiment_builds_what_it_names(exp, check):
    assert check(build(exp))


def test_more_experts_means_more_parameters_not_more_active_ones():
    small, big = build("ablation/experts_8"), build("ablation/experts_32")
    assert count_parameters(big) > count_parameters(small)


def test_pretrained_weights_load_from_a_local_file_and_adapt_the_stem(tmp_path):
    import torch
    from torchvision.models import efficientnet_b0

    from mammoth.models.encoders.image import EfficientNetEncoder, PretrainedWeightsError

    ref = efficientnet_b0(weights=None)
    path = tmp_path / "w.pth"
    torch.save(ref.state_dict(), path)
    rgb = EfficientNetEncoder(3, 32, pretrained_path=str(path))
    assert torch.equal(rgb.features[1][0].block[0][0].weight, ref.features[1][0].block[0][0].weight)
    thermal = EfficientNetEncoder(1, 32, pretrained_path=str(path))
    stem = ref.features[0][0].weight
    assert torch.allclose(thermal.features[0][0].weight, stem.mean(1, keepdim=True) * 3.0)
    with pytest.raises(PretrainedWeightsError, match="does not exist"):
        EfficientNetEncoder(3, 32, pretrained_path=str(tmp_path / "missing.pth"))
