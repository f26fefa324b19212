"""Checks that reject a configuration before any work starts, naming the key and the allowed values."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from mammoth.models.builder import ConfigError, validate_model_config
from mammoth.training.module import SCHEDULE_CLOCKS


def _check_probability(name: str, value: float) -> None:
    if not 0.0 <= float(value) <= 1.0:
        raise ConfigError(f"{name}={value} is not a probability in [0, 1]")


def validate_config(cfg: DictConfig) -> None:
    """Validate the composed training config; raises :class:`ConfigError`."""
    missing = OmegaConf.missing_keys(cfg)
    if missing:
        raise ConfigError(f"these keys must be set on the command line: {sorted(missing)} (e.g. init_from=path/to/last.ckpt)")
    model = OmegaConf.to_container(cfg.model, resolve=True)
    validate_model_config(model)
    m = model["masking"]
    _check_probability("model.masking.joint_p", m["joint_p"])
    _check_probability("model.masking.goal_p", m["goal_p"])
    for name, p in m["independent"].items():
        if name not in model["modalities"] and name not in ("rgb", "thermal", "lidar", "velocity", "depth"):
            raise ConfigError(f"model.masking.independent.{name}: unknown modality")
        _check_probability(f"model.masking.independent.{name}", p)
    for name in m["joint_modalities"]:
        if name not in ("rgb", "thermal", "lidar", "velocity", "depth"):
            raise ConfigError(f"model.masking.joint_modalities: unknown modality {name!r}")
    for key in ("alpha", "beta"):
        _check_probability(f"loss.{key}", cfg.loss[key])
    for key in ("lambda_aux", "lambda_plan", "lambda_geometry"):
        if float(cfg.loss.get(key, 0.0)) < 0:
            raise ConfigError(f"loss.{key}={cfg.loss[key]} must be >= 0")
    if float(cfg.optim.lr) <= 0:
        raise ConfigError(f"optim.lr={cfg.optim.lr} must be > 0")
    _check_probability("optim.warmup_fraction", cfg.optim.warmup_fraction)
    clock = str(cfg.optim.get("schedule_clock", "steps"))
    if clock not in SCHEDULE_CLOCKS:
        raise ConfigError(f"optim.schedule_clock={clock!r}; allowed {list(SCHEDULE_CLOCKS)}")
    if clock == "steps_or_time" and not cfg.trainer.get("max_time"):
        raise ConfigError("optim.schedule_clock=steps_or_time needs a time limit: set trainer.max_time")
    if not 0.0 <= float(cfg.ema.decay) < 1.0:
        raise ConfigError(f"ema.decay={cfg.ema.decay} must be in [0, 1)")
    for key in ("ckpt_path", "init_from"):
        value = cfg.get(key)
        if value and not Path(value).is_file():
            raise ConfigError(f"{key}={value}: no such checkpoint file")
    if cfg.get("finetune") and not cfg.get("init_from") and not cfg.get("ckpt_path"):
        raise ConfigError(f"experiment {cfg.experiment_name} fine-tunes: set init_from=path/to/checkpoint.ckpt")
    share = cfg.get("finetune_share")
    if share is not None and not 0 < float(share) <= 1:
        raise ConfigError(f"finetune_share={share} must be in (0, 1] (the *_ft rows' share of trainer.max_steps)")
    if cfg.get("ckpt_path") and cfg.get("init_from"):
        raise ConfigError("set either ckpt_path (resume a run) or init_from (fine-tune from weights), not both")
    if "depth" in model["modalities"] and not cfg.data.get("include_depth", False):
        raise ConfigError(f"experiment {cfg.experiment_name} uses the depth prior (model.modalities has 'depth') but "
                          "data.include_depth is false: set data.include_depth=true (and train on data with depth)")
    if int(cfg.data.batch_size) < 1:
        raise ConfigError(f"data.batch_size={cfg.data.batch_size} must be >= 1")
