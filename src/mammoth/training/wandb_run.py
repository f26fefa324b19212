"""Weights & Biases glue: logger settings from the config, one W&B run per training run across restarts, media.

* :func:`wandb_logger_kwargs` resolves ``conf/logger/wandb.yaml``: ``offline`` must decode to a bool
  (``MAMMOTH_WANDB_OFFLINE=false`` goes online; the string "false" is truthy, hence ``oc.decode``), and
  ``group`` falls back to the experiment name when ``table`` is null.
* :class:`WandbRunId` stores the W&B run id in every checkpoint; :func:`saved_run_id` reads it back so a run
  resumed with ``ckpt_path=`` continues the same W&B run (``resume="allow"``) instead of starting a new one.
* :func:`log_images` / :func:`log_table` / :func:`log_folder_media` send report pictures (maps, strips, bar
  plots, expert-load heat maps) as ``wandb.Image`` and per-world rows as ``wandb.Table``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf

from mammoth.models.builder import ConfigError

log = logging.getLogger(__name__)

#: checkpoint key holding ``{"id": <W&B run id>, "project": ...}``
CHECKPOINT_KEY = "mammoth_wandb"
#: environment variable that ``conf/logger/wandb.yaml`` and ``conf/eval.yaml`` read for ``offline``
OFFLINE_ENV = "MAMMOTH_WANDB_OFFLINE"


def decode_offline(value: Any, where: str = "logger.offline") -> bool:
    """``offline`` as a real bool; strings such as "false"/"0"/"no" (an undecoded env var) are decoded here too,
    anything else is refused, naming ``where`` and the environment variable."""
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("true", "1", "yes", "on"):
        return True
    if text in ("false", "0", "no", "off"):
        return False
    raise ConfigError(f"{where}={value!r} is not a boolean (set {OFFLINE_ENV}=true or false)")


def offline_from_env(default: bool = True) -> bool:
    """``MAMMOTH_WANDB_OFFLINE`` decoded (``default`` when unset)."""
    raw = os.environ.get(OFFLINE_ENV)
    return default if raw is None else decode_offline(raw, OFFLINE_ENV)


def wandb_logger_kwargs(cfg: DictConfig) -> dict[str, Any]:
    """Keyword arguments for ``WandbLogger`` from the composed training config (without ``_target_``).

    ``offline`` is a bool whatever the environment spelled; ``group`` is the table, else the experiment name.
    """
    kwargs = OmegaConf.to_container(cfg.logger, resolve=True)
    assert isinstance(kwargs, dict)
    kwargs.pop("_target_", None)
    kwargs["offline"] = decode_offline(kwargs.get("offline", True))
    if not kwargs.get("group"):
        kwargs["group"] = cfg.get("table") or cfg.experiment_name
    return kwargs


def saved_run_id(ckpt_path: str | os.PathLike | None) -> str | None:
    """The W&B run id stored in a mammoth checkpoint, or None (no path, no file, or saved without W&B)."""
    if not ckpt_path or not Path(ckpt_path).is_file():
        return None
    # mmap: only the small dict entry is read, not every weight of a large checkpoint
    ckpt = torch.load(str(ckpt_path), map_location="cpu", weights_only=False, mmap=True)
    entry = ckpt.get(CHECKPOINT_KEY) if isinstance(ckpt, Mapping) else None
    return str(entry["id"]) if entry and entry.get("id") else None


class WandbRunId(L.Callback):
    """Writes the W&B run id of the trainer's W&B logger(s) into every checkpoint (see :func:`saved_run_id`)."""

    def on_save_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict) -> None:
        from lightning.pytorch.loggers import WandbLogger

        for logger in trainer.loggers:
            if isinstance(logger, WandbLogger) and logger.version:
                checkpoint[CHECKPOINT_KEY] = {"id": str(logger.version), "project": logger.name}
                return


def _wandb():
    import wandb

    return wandb


def log_images(run: Any, images: Mapping[str, str | os.PathLike], caption: str | None = None) -> list[str]:
    """Log existing image files as ``wandb.Image`` under their keys; returns the keys logged."""
    wandb = _wandb()
    media = {k: wandb.Image(str(p), caption=caption or Path(p).stem) for k, p in images.items() if Path(p).is_file()}
    if media:
        run.log(media)
    return sorted(media)


def log_table(run: Any, key: str, rows: Sequence[Mapping[str, Any]]) -> bool:
    """Log a list of flat dicts as one ``wandb.Table`` (columns: the union of keys, in first-seen order)."""
    if not rows:
        return False
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    data = [[_cell(row.get(c)) for c in columns] for row in rows]
    run.log({key: _wandb().Table(columns=columns, data=data)})
    return True


def _cell(value: Any) -> Any:
    """Table cells must be scalars or strings: nested values are written as their text."""
    return value if value is None or isinstance(value, (bool, int, float, str)) else str(value)


def log_folder_media(run: Any, folder: str | os.PathLike, pattern: str = "**/*.png", prefix: str = "") -> list[str]:
    """Every picture under ``folder`` matching ``pattern``, keyed by its relative path without suffix."""
    root = Path(folder)
    images = {prefix + p.relative_to(root).with_suffix("").as_posix(): p for p in sorted(root.glob(pattern))}
    return log_images(run, images)
