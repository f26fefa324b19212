"""``mammoth-eval``: closed-loop evaluation of a checkpoint in held-out simulator worlds (Hydra).

    mammoth-eval checkpoint=outputs/mammoth/.../checkpoints/last.ckpt lighting=night 'missing=[rgb]'
    mammoth-eval -m checkpoint=... lighting=day,night task=explore,nav

A ``.pt`` checkpoint is a scan readout (``mammoth-scan-ceiling DATASET --save-model FILE.pt``), driven by
:class:`~mammoth.evaluation.scan_ceiling.ScanReadoutDriver` under the same protocol.

Results: ``<results_dir>/<table>/<experiment>/<condition>/world###/{run.json,map.png,strip.png}`` and a
``summary.json`` per condition, which ``mammoth-report`` turns into the paper's tables.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from mammoth.evaluation.closed_loop import Condition, evaluate_condition, log_summary_to_wandb
from mammoth.models.ranking import variant_name
from mammoth.training.module import load_eval_policy
from mammoth.training.train import CONF_DIR

log = logging.getLogger(__name__)


def experiment_of(checkpoint: str) -> str:
    """The experiment name recorded by train.py beside the checkpoint (else the run folder's name); a scan
    readout's file name."""
    from mammoth.evaluation.scan_ceiling import is_scan_readout

    if is_scan_readout(checkpoint):
        return Path(checkpoint).stem
    run_dir = Path(checkpoint).resolve().parents[1]
    saved = run_dir / "config.yaml"
    if saved.is_file():
        name = OmegaConf.load(saved).get("experiment_name")
        if name:
            return str(name)
    return run_dir.name


def load_driver(checkpoint: str | Path, ranking: str | None = None) -> Any:
    """What ``checkpoint`` drives: a scan readout (``.pt``) or a trained policy (a Lightning ``.ckpt``),
    the latter choosing its candidate by ``ranking`` when given (else by the checkpoint's ``model.ranking``)."""
    from mammoth.evaluation.scan_ceiling import ScanReadout, ScanReadoutDriver, is_scan_readout
    from mammoth.models.ranking import check_ranking

    if is_scan_readout(checkpoint):
        if ranking is not None:
            raise ValueError(f"ranking={ranking!r}: {checkpoint} is a scan readout, which has one trajectory")
        return ScanReadoutDriver(ScanReadout.load(checkpoint))
    policy = load_eval_policy(checkpoint)
    if ranking is not None:
        check_ranking(str(ranking), policy.codec.heuristic)
        policy.ranking = str(ranking)
    return policy


def condition_from_config(cfg: DictConfig) -> Condition:
    if cfg.lighting not in ("day", "night"):
        raise ValueError(f"lighting={cfg.lighting!r}; allowed: day, night")
    return Condition(task=str(cfg.task), night=cfg.lighting == "night", missing=list(cfg.missing),
                     degraded=OmegaConf.to_container(cfg.degraded, resolve=True),
                     switches=OmegaConf.to_container(cfg.switches, resolve=True))


def run(cfg: DictConfig) -> dict:
    """Evaluate one checkpoint under one condition; returns the condition summary."""
    condition = condition_from_config(cfg)
    policy = load_driver(cfg.checkpoint, cfg.get("ranking"))
    experiment = cfg.experiment_name or experiment_of(cfg.checkpoint)
    if cfg.get("ranking") is not None:
        # a row of its own, as in the tables: otherwise reuse=true would hand back the runs of the
        # checkpoint's own ranking (or of the last ranking asked for) as this one's
        experiment = variant_name(experiment, str(cfg.ranking))
    split = str(cfg.get("split", "test"))
    # choices made on the validation worlds keep their own tree: nothing there can pass for a test figure
    base = Path(cfg.results_dir) if split == "test" else Path(cfg.results_dir) / f"split-{split}"
    out = base / (cfg.table or "adhoc") / experiment / condition.key
    nav_cfg = OmegaConf.to_container(cfg.navigation, resolve=True)
    worlds = list(range(int(cfg.world_offset), int(cfg.world_offset) + int(cfg.worlds)))
    summary = evaluate_condition(
        policy, nav_cfg, condition, out, worlds=worlds, reuse=bool(cfg.reuse), minutes=float(cfg.minutes),
        nav_max_seconds=float(cfg.nav_max_seconds), biome=cfg.biome, split=split, seed=int(cfg.seed),
        strip_frames=int(cfg.strip_frames), sim_overrides=OmegaConf.to_container(cfg.sim_overrides, resolve=True),
        video=bool(cfg.video), video_fps=float(cfg.video_fps), video_every=int(cfg.video_every),
        video_width=int(cfg.video_width), progress=cfg.progress, workers=int(cfg.workers),
        meta={"experiment": experiment, "table": cfg.table, "checkpoint": str(cfg.checkpoint), "scale": cfg.scale_label,
              "ranking": getattr(policy, "ranking", None)},
    )
    log.info("%s %s: CR %.2f/min, UB %.2f/min%s -> %s", experiment, condition.key, summary["CR"], summary["UB"],
             f", SR {summary['SR']:.0%}" if "SR" in summary else "", out)
    if cfg.wandb:
        log_summary_to_wandb(summary, out, offline=bool(cfg.wandb_offline))
    return summary


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="eval")
def main(cfg: DictConfig) -> float:
    return float(run(cfg)["CR"])


if __name__ == "__main__":
    main()
