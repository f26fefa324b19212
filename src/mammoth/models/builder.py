"""Build a :class:`MammothPolicy` from the ``model`` section of the Hydra config."""

from __future__ import annotations

from typing import Any, Mapping

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from mammoth.models.actions import ActionCodec
from mammoth.models.fusion.transformer import POOLING_TYPES, ConcatFusion, FusionTransformer
from mammoth.models.nomad import NoMaDFusion
from mammoth.models.policy import POLICY_MODALITIES, MammothPolicy
from mammoth.models.ranking import check_ranking

FUSION_TYPES = ("moe", "transformer", "concat", "nomad")
ROUTER_TYPES = ("per_modality", "joint")
MOE_KEYS = ("num_experts", "top_k", "gating", "noisy_gating", "noise_eps", "router_init_std", "router_init",
            "segment_min_pairs")


class ConfigError(ValueError):
    """A configuration that cannot work; the message names the key and the allowed values."""


def _as_dict(cfg: Mapping[str, Any] | DictConfig) -> dict:
    return OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)


def validate_model_config(cfg: Mapping[str, Any]) -> None:
    """Fail fast, before any work, on model settings that cannot work."""
    mods = list(cfg["modalities"])
    if not mods:
        raise ConfigError("model.modalities is empty; pick from " + str(list(POLICY_MODALITIES)))
    for m in mods:
        if m not in POLICY_MODALITIES:
            raise ConfigError(f"model.modalities: unknown modality {m!r}; allowed {list(POLICY_MODALITIES)}")
        if m not in cfg["encoders"] or cfg["encoders"][m] is None:
            raise ConfigError(f"model.encoders.{m} is missing for modality {m!r} (pick an encoder/{m}=... config)")
    f = cfg["fusion"]
    if f["type"] not in FUSION_TYPES:
        raise ConfigError(f"model.fusion.type={f['type']!r}; allowed {list(FUSION_TYPES)}")
    if f["type"] == "moe":
        if f["router"] not in ROUTER_TYPES:
            raise ConfigError(f"model.fusion.router={f['router']!r}; allowed {list(ROUTER_TYPES)}")
        if f["gating"] not in ("laplace", "softmax"):
            raise ConfigError(f"model.fusion.gating={f['gating']!r}; allowed ['laplace', 'softmax']")
        if not 1 <= int(f["top_k"]) <= int(f["num_experts"]):
            raise ConfigError(f"model.fusion.top_k={f['top_k']} must be in [1, model.fusion.num_experts={f['num_experts']}]")
    if f["type"] in ("moe", "transformer") and f.get("pooling", "mean") not in POOLING_TYPES:
        raise ConfigError(f"model.fusion.pooling={f['pooling']!r}; allowed {list(POOLING_TYPES)}")
    if f["type"] != "concat" and cfg["embed_dim"] % f["heads"]:
        raise ConfigError(f"model.embed_dim={cfg['embed_dim']} must be divisible by model.fusion.heads={f['heads']}")
    try:
        check_ranking(cfg["ranking"], bool(cfg["heuristic"]))
    except ValueError as e:
        raise ConfigError(str(e)) from None
    levels = len(cfg["head"].get("down_dims", (64, 128, 256))) - 1
    if cfg["horizon"] % (2**levels):
        raise ConfigError(f"model.horizon={cfg['horizon']} must be divisible by {2**levels} (the U-Net downsamples it {levels}x)")
    for key in ("context", "horizon", "num_samples"):
        if int(cfg[key]) < 1:
            raise ConfigError(f"model.{key}={cfg[key]} must be >= 1")


def router_layout(modalities: list[str], context: int, router: str) -> tuple[torch.Tensor, int]:
    """Router id of every token position and the number of routers.

    ``per_modality``: one router per modality (the paper's four) plus one for the goal and readout tokens,
    which the paper does not assign; ``joint``: a single router for every token.
    """
    if router == "joint":
        return torch.zeros(len(modalities) * context + 2, dtype=torch.long), 1
    ids = [i for i in range(len(modalities)) for _ in range(context)] + [len(modalities)] * 2
    return torch.tensor(ids, dtype=torch.long), len(modalities) + 1


def action_step_m(cfg: Mapping[str, Any]) -> float:
    """The decode scale of ``model.action`` (metres per waypoint step that map to +-1). Checkpoints written
    before per-platform normalisation name it ``max_step_m``."""
    action = cfg.get("action") or {}
    value = action.get("step_m", action.get("max_step_m"))
    if value is None or not float(value) > 0:
        raise ConfigError(f"model.action.step_m={value!r} must be > 0 (platform max speed x waypoint period, metres)")
    return float(value)


def build_policy(model_cfg: Mapping[str, Any] | DictConfig) -> MammothPolicy:
    """Instantiate encoders, fusion, head and codec for the configured modalities."""
    cfg = _as_dict(model_cfg)
    validate_model_config(cfg)
    mods, dim, k = list(cfg["modalities"]), int(cfg["embed_dim"]), int(cfg["context"])
    encoders = {m: instantiate(cfg["encoders"][m]) for m in mods}
    goal = instantiate(cfg["goal"]) if cfg.get("goal") else None
    f = cfg["fusion"]
    router_ids, num_routers = router_layout(mods, k, f.get("router", "joint"))
    # NoMaD's own token layout: no readout token, a fixed position encoding instead of learned embeddings
    nomad = f["type"] == "nomad"
    if f["type"] == "concat":
        fusion = ConcatFusion(dim, len(mods) * k + 2, int(f["hidden"]), float(f["dropout"]))
    elif nomad:
        fusion = NoMaDFusion(dim, len(mods) * k + 1, int(f["depth"]), int(f["heads"]), int(f["hidden"]), float(f["dropout"]))
    else:
        # keys an older checkpoint's config lacks take the constructor's defaults
        moe = {key: f[key] for key in MOE_KEYS if key in f} if f["type"] == "moe" else {}
        fusion = FusionTransformer(
            dim, int(f["depth"]), int(f["heads"]), "moe" if f["type"] == "moe" else "dense",
            int(f["hidden"]), float(f["dropout"]), num_routers, pooling=str(f.get("pooling", "mean")), **moe,
        )
    action = cfg.get("action") or {}
    codec = ActionCodec(action_step_m(cfg), bool(cfg["heuristic"]), tuple(action.get("center", (0.0, 0.0))),
                        tuple(action.get("spread", (1.0, 1.0))))
    head = instantiate(cfg["head"], action_dim=codec.dim, horizon=int(cfg["horizon"]), cond_dim=dim)
    if codec.standardised and hasattr(head, "set_sample_range"):
        # standardised channels are clipped at +-sample_clip standard deviations too: the label bounds alone
        # (e.g. -16.6 for a forward step of 0.81 +- 0.11) let the first, noisiest x0 estimates run so far that
        # 10 denoising steps did not bring them back (held-out ADE 0.97 m, at +-3 sd 0.27 m, same weights).
        # A checkpoint whose config lacks the key takes conf/config.yaml's default
        clip = float(action.get("sample_clip", 4.0))
        lo, hi = codec.z_bounds
        head.set_sample_range([max(v, -clip) for v in lo[:2]] + lo[2:], [min(v, clip) for v in hi[:2]] + hi[2:])
    return MammothPolicy(mods, encoders, goal, fusion, head, codec, dim, k, int(cfg["horizon"]), cfg["ranking"], router_ids,
                         readout=not nomad, token_embed=not nomad, dedup_frames=bool(cfg.get("dedup_frames", True)),
                         frozen=list(cfg.get("frozen") or ()))


def without_pretrained_weights(model_cfg: Mapping[str, Any] | DictConfig) -> dict:
    """``model_cfg`` as a plain dict with every encoder's ``pretrained_path`` cleared (the goal encoder's too).

    A weights file is read once, when a policy is first built for training; afterwards the weights live in the
    policy's state dict. So a checkpoint's config must not name the file (a checkpoint copied to a robot, or a
    deleted readout cache, would otherwise fail to load), and the untrained reference must not read it (it would
    no longer be untrained)."""
    cfg = _as_dict(model_cfg)
    cfg["encoders"] = {m: ({**enc, "pretrained_path": None} if isinstance(enc, Mapping) and enc.get("pretrained_path")
                           else enc) for m, enc in (cfg.get("encoders") or {}).items()}
    goal = cfg.get("goal")
    if isinstance(goal, Mapping) and goal.get("pretrained_path"):  # the goal warm start's file, likewise
        cfg["goal"] = {**goal, "pretrained_path": None}
    return cfg


def count_parameters(module: torch.nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
