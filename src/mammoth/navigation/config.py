"""Load the runtime settings (``conf/navigation/default.yaml``) with optional dotlist overrides."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from mammoth.resources import config_dir

#: repository ``conf/navigation``
NAV_CONF_DIR = config_dir() / "navigation"


def load_navigation_config(
    name_or_path: str | Path = "default", overrides: Sequence[str] | None = None
) -> DictConfig:
    """The navigation config by bundled name (``default``) or YAML path, with ``key=value`` overrides.

    Unknown override keys are rejected (the config is struct), so a typo fails loudly.
    """
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = NAV_CONF_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"navigation config {name_or_path!r} not found (looked at {path})")
    cfg = OmegaConf.load(path)
    OmegaConf.set_struct(cfg, True)
    if overrides:
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(overrides)))
    return cfg


def as_plain(cfg: Any) -> Any:
    """A resolved plain-Python copy of a config node (dicts/lists pass through)."""
    return OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
