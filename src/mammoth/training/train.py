"""Hydra entry point: ``python train.py experiment=mammoth`` (or the ``mammoth-train`` console script)."""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
from pathlib import Path

import hydra
import lightning as L
from hydra.utils import instantiate
from lightning.pytorch.callbacks import LearningRateMonitor
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig, OmegaConf, open_dict

from mammoth.models.builder import ConfigError
from mammoth.resources import config_dir
from mammoth.training.callbacks import atomic_write_text
from mammoth.training.config_checks import validate_config
from mammoth.training.goal_warm_start import resolve_goal_warm_start
from mammoth.training.module import MammothModule
from mammoth.training.wandb_run import WandbRunId, saved_run_id, wandb_logger_kwargs
from mammoth.training.warm_start import resolve_lidar_warm_start

log = logging.getLogger(__name__)

#: exit status of a run stopped by SIGTERM (128 + 15, what a shell reports for a terminated job)
PREEMPTED_EXIT_CODE = 143

#: the configs: the installed package's ``mammoth.conf`` data, else the checkout's ``conf/`` (mammoth.resources)
CONF_DIR = str(config_dir())


def run_tags(cfg: DictConfig) -> list[str]:
    """W&B tags for every ablation axis, derived from the composed config (never typed by hand)."""
    f = cfg.model.fusion
    tags = [
        f"experiment={cfg.experiment_name}",
        f"fusion={f.type}",
        f"heuristic={'on' if cfg.model.heuristic else 'off'}",
        f"head={cfg.model.head._target_.rsplit('.', 1)[-1]}",
        "modalities=" + "+".join(cfg.model.modalities),
        f"masking_joint_p={cfg.model.masking.joint_p}",
    ]
    if f.type == "moe":
        tags += [f"router={f.router}", f"gating={f.gating}", f"experts={f.num_experts}", f"top_k={f.top_k}"]
    if cfg.get("table"):
        tags.append(f"table={cfg.table}")
    return tags


def is_wandb(cfg: DictConfig) -> bool:
    """Whether the configured logger is W&B."""
    return cfg.logger is not None and str(cfg.logger.get("_target_") or "").endswith("WandbLogger")


def build_logger(cfg: DictConfig):
    """Instantiate the configured logger (or none), adding W&B group/tags/config.

    A W&B run resumed with ``ckpt_path=`` continues the W&B run whose id that checkpoint carries.
    """
    if cfg.logger is None or cfg.logger.get("_target_") is None:
        return False
    if is_wandb(cfg):
        kwargs = wandb_logger_kwargs(cfg)
        run_id = saved_run_id(cfg.get("ckpt_path"))
        if run_id:
            kwargs.update(id=run_id, resume="allow")
            log.info("continuing W&B run %s from %s", run_id, cfg.ckpt_path)
        logger = instantiate({"_target_": cfg.logger._target_, **kwargs}, tags=run_tags(cfg))
        logger.log_hyperparams(OmegaConf.to_container(cfg, resolve=True))
        return logger
    return instantiate(cfg.logger)


def _finish_wandb(logger, preempted: bool) -> None:
    """End this process's W&B run so the next job of a multirun (same process) starts its own run."""
    if getattr(logger, "_experiment", None) is None:
        return
    run = logger.experiment
    if preempted and hasattr(run, "mark_preempting"):
        run.mark_preempting()
    run.finish(exit_code=PREEMPTED_EXIT_CODE if preempted else 0)


def apply_finetune_budget(cfg: DictConfig) -> None:
    """Shorten a fine-tuning row (``finetune: true``) to ``finetune_share`` of a step-budget scale's
    ``trainer.max_steps`` (range checked by :func:`validate_config`). The paper's -FT rows fine-tune 5 epochs after 30 on GNM data (its ``max_epochs``
    says so at paper scale); the cpu and demo scales give every row one step budget, which would give a
    fine-tuning row as many steps as the from-scratch row it starts from."""
    share = cfg.get("finetune_share")
    if not cfg.get("finetune") or share is None or int(cfg.trainer.get("max_steps", -1) or -1) <= 0:
        return
    steps = max(1, round(int(cfg.trainer.max_steps) * float(share)))
    log.info("fine-tuning row: %d of the scale's %d steps (finetune_share=%s)", steps, cfg.trainer.max_steps, share)
    with open_dict(cfg):
        cfg.trainer.max_steps = steps


def resolve_action_normalisation(cfg: DictConfig, datamodule) -> None:
    """Set ``model.action.step_m`` from the training data's manifests (``model.action.from_data``).

    Each dataset's labels are divided by its own platform's step (the batch's ``action_scale``); the policy
    decodes with ``step_m``, the first training dataset's, which the checkpoint then carries, so evaluation
    and the runtime decode with the training normalisation. ``model.action.platforms`` records every one.
    """
    action = cfg.model.get("action")
    if action is not None and action.get("standardise", False) and not action.get("from_data", False):
        raise ConfigError("model.action.standardise=true needs model.action.from_data=true: the displacement "
                          "statistics are measured in each training dataset's own step units")
    if action is None or not action.get("from_data", False):
        return
    if not hasattr(datamodule, "action_normalisation"):
        raise ConfigError(f"{type(datamodule).__name__} reports no waypoint normalisation: set "
                          "model.action.from_data=false and model.action.step_m (max speed x waypoint period, m)")
    stats = datamodule.action_normalisation()
    if not stats:
        raise ConfigError("model.action.from_data=true but the datamodule has no training dataset")
    with open_dict(cfg.model.action):
        cfg.model.action.step_m = float(stats[0]["step_m"])
        cfg.model.action.platforms = {str(a["name"]): float(a["step_m"]) for a in stats}
    log.info("waypoint normalisation: %.3f m per step (%s); checkpoint decodes with it. Per platform: %s",
             cfg.model.action.step_m, stats[0]["name"], dict(cfg.model.action.platforms))
    if action.get("standardise", False):
        if not hasattr(datamodule, "displacement_statistics"):
            raise ConfigError(f"model.action.standardise=true: {type(datamodule).__name__} reports no displacement "
                              "statistics to standardise with; set model.action.standardise=false")
        moments = datamodule.displacement_statistics()
        with open_dict(cfg.model.action):
            cfg.model.action.center = moments["center"]
            cfg.model.action.spread = moments["spread"]
        log.info("waypoint displacements standardised per axis (model.action.standardise): center %s, spread %s "
                 "(normalised steps); the checkpoint carries them", [round(v, 4) for v in moments["center"]],
                 [round(v, 4) for v in moments["spread"]])


def _as_sigterm(signum: int, frame) -> None:
    os.kill(os.getpid(), signal.SIGTERM)


def forward_preemption_signals(names) -> list[signal.Signals]:
    """Make each signal in ``names`` (``preemption_signals``) act as SIGTERM, whose handling (Lightning's flag,
    :class:`~mammoth.training.resume.AtomicLastCheckpoint`, exit 143) then stops the run resumably."""
    out: list[signal.Signals] = []
    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        log.warning("run() outside the main thread: preemption_signals %s not forwarded", list(names or []))
        return out
    for name in names or []:
        sig = getattr(signal, str(name), None)
        if not isinstance(sig, signal.Signals) or sig in (signal.SIGKILL, signal.SIGSTOP, signal.SIGTERM):
            raise ConfigError(f"preemption_signals: {name!r} is not a catchable signal name other than SIGTERM")
        signal.signal(sig, _as_sigterm)
        out.append(sig)
    return out


def run(cfg: DictConfig) -> dict:
    """Train (or validate) one configuration; returns the final metrics."""
    validate_config(cfg)
    apply_finetune_budget(cfg)
    forward_preemption_signals(cfg.get("preemption_signals"))
    L.seed_everything(int(cfg.seed), workers=True)
    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    datamodule = instantiate(cfg.data)
    resolve_action_normalisation(cfg, datamodule)
    resolve_lidar_warm_start(cfg, datamodule)  # before the policy is built: its LiDAR encoder loads the readout
    resolve_goal_warm_start(cfg, datamodule)  # and its goal encoder the encoder fitted on the distance
    atomic_write_text(output_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema, cfg.get("validation"))
    if cfg.get("init_from"):
        module.load_policy_weights(cfg.init_from)
        log.info("initialised policy weights from %s", cfg.init_from)
    logger = build_logger(cfg)
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    if logger is False:  # Lightning refuses a learning-rate monitor without a logger
        callbacks = [c for c in callbacks if not isinstance(c, LearningRateMonitor)]
    if is_wandb(cfg):
        callbacks.append(WandbRunId())
    trainer: L.Trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=logger)
    if cfg.get("validate_only"):
        results = trainer.validate(module, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
    else:
        try:
            trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
        except SIGTERMException:  # Lightning exits with status 0 here; a pre-empted run is not a finished one
            log.warning("stopped by SIGTERM after step %d; resume with ckpt_path=%s", trainer.global_step,
                        output_dir / "checkpoints" / "last.ckpt")
            if is_wandb(cfg):
                _finish_wandb(logger, preempted=True)
            raise SystemExit(PREEMPTED_EXIT_CODE) from None
        results = [{k: float(v) for k, v in trainer.callback_metrics.items()}]
    if is_wandb(cfg):
        _finish_wandb(logger, preempted=False)
    metrics = {k: float(v) for k, v in (results[0] if results else {}).items()}
    atomic_write_text(output_dir / "metrics.json", json.dumps(metrics, indent=1, sort_keys=True))
    return metrics


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def main(cfg: DictConfig) -> float | None:
    """Hydra main; returns ``val/ade`` so Hydra sweepers can optimise it."""
    metrics = run(cfg)
    return metrics.get("val/ade")
