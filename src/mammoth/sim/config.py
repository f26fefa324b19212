"""Loading of the simulator configuration (conf/sim/*.yaml) with OmegaConf."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from mammoth.resources import config_dir


def conf_dir() -> Path:
    """Directory holding the simulator YAML files (``$MAMMOTH_SIM_CONF`` overrides)."""
    env = os.environ.get("MAMMOTH_SIM_CONF")
    if env:
        return Path(env)
    return config_dir() / "sim"  # the installed package's configs, else the checkout's conf/


def biomes() -> list[str]:
    """Names of the biome presets available in conf/sim/biome/."""
    return sorted(p.stem for p in (conf_dir() / "biome").glob("*.yaml"))


def load_config(biome: str | None = None, overrides: Mapping[str, Any] | DictConfig | None = None) -> DictConfig:
    """Return the merged simulator config.

    Args:
        biome: biome preset merged over the defaults (``None`` keeps ``world.biome`` from defaults or
            overrides).
        overrides: nested mapping (or dotlist-like flat dict ``{"sensors.lidar.rate": 5}``) merged last.
    """
    cfg = OmegaConf.load(conf_dir() / "default.yaml")
    ov = OmegaConf.create({}) if overrides is None else _as_conf(overrides)
    name = biome or OmegaConf.select(ov, "world.biome") or cfg.world.biome
    path = conf_dir() / "biome" / f"{name}.yaml"
    if not path.exists():
        raise ValueError(f"unknown biome {name!r}; available: {biomes()}")
    cfg = OmegaConf.merge(cfg, OmegaConf.load(path), ov)
    cfg.world.biome = name
    assert isinstance(cfg, DictConfig)
    return cfg


def _as_conf(overrides: Mapping[str, Any] | DictConfig) -> DictConfig:
    if isinstance(overrides, DictConfig):
        return overrides
    flat = {k: v for k, v in overrides.items() if "." in k}
    nested = {k: v for k, v in overrides.items() if "." not in k}
    conf = OmegaConf.create(nested)
    for k, v in flat.items():
        OmegaConf.update(conf, k, v, force_add=True)
    return conf
