"""What a finished ``train.py`` run directory holds, for the tools that read one back (probe, head stage, ...)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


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


def load_run(run_dir: str | Path, checkpoint: str | Path | None = None, weights: str = "ema", untrained: bool = False
             ) -> tuple[Any, Any, Any, Path]:
    """A finished run's module (from ``checkpoint``, default ``checkpoints/last.ckpt``; with ``untrained`` its
    architecture at the run's seed), the policy to probe (``weights``: the EMA copy or the live one), its
    datamodule set up for fitting and the checkpoint path, for the probes to read back."""
    import torch
    from omegaconf import OmegaConf

    from mammoth.training.module import MammothModule

    if weights not in ("ema", "live"):
        raise ValueError(f"weights={weights!r}: expected 'ema' or 'live'")
    run = Path(run_dir)
    cfg = OmegaConf.load(run_config_path(run))
    ckpt = Path(checkpoint) if checkpoint else run / "checkpoints" / "last.ckpt"
    if untrained:
        torch.manual_seed(int(cfg.get("seed", 0)))
        module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema, cfg.get("validation"))
    else:
        if not ckpt.is_file():
            raise FileNotFoundError(f"checkpoint {ckpt} does not exist")
        module = MammothModule.load_from_checkpoint(str(ckpt), map_location="cpu", weights_only=False)
    module.eval()
    policy = (module.eval_policy if weights == "ema" else module.policy).eval()
    return module, policy, run_datamodule(run), ckpt


def run_datamodule(run_dir: str | Path) -> Any:
    """A run's datamodule (from its config), prepared and set up for fitting: its training and held-out splits."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    datamodule = instantiate(OmegaConf.load(run_config_path(Path(run_dir))).data)
    datamodule.prepare_data()
    datamodule.setup("fit")
    return datamodule
