"""Lightning callbacks specific to mammoth."""

from __future__ import annotations

import json
import os
from pathlib import Path

import lightning as L


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file and rename, so readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


class ExpertLoadWriter(L.Callback):
    """After each validation, write the share of tokens each router sent to each expert (for report plots)."""

    def __init__(self, path: str) -> None:
        self.path = path

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        load = getattr(pl_module, "last_expert_load", None)
        if load and trainer.is_global_zero and not trainer.sanity_checking:
            atomic_write_text(self.path, json.dumps({"epoch": trainer.current_epoch, "load": load}, indent=1))
