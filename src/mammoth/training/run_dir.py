"""What a finished ``train.py`` run directory holds, for the tools that read one back (probe, head stage, ...)."""

from __future__ import annotations

from pathlib import Path


def run_config_path(run_dir: str | Path) -> Path:
    """The config the run trained with: ``train.py``'s own ``config.yaml`` (resolved after the data were prepared:
    it names the readout the LiDAR encoder started from and the action scale), else Hydra's
    ``.hydra/config.yaml`` (runs written before train.py saved its own). Runs started by ``mammoth.evaluation.tables``
    have only the former. A clear error names the folder when it has neither."""
    run = Path(run_dir)
    for path in (run / "config.yaml", run / ".hydra" / "config.yaml"):
        if path.is_file():
            return path
    raise FileNotFoundError(f"{run} is not a train.py run directory: neither config.yaml nor .hydra/config.yaml is there")
