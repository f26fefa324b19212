"""Reproduce a paper table: train every row it needs (reusing finished runs), evaluate every condition in
closed loop (reusing finished runs), then write the report.

    python -m mammoth.evaluation.tables table2 --scale smoke
    make table2 SCALE=paper          # same code path, the paper's schedule (GPU)

Layout: ``<root>/runs/<scale>/<experiment>/`` (training outputs, checkpoints/last.ckpt) and
``<root>/results/<scale>/<table>/<experiment>/<condition>/`` (closed-loop results).
"""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from mammoth.evaluation.closed_loop import Condition, evaluate_condition, log_summary_to_wandb
from mammoth.training.module import load_eval_policy
from mammoth.training.train import CONF_DIR

log = logging.getLogger(__name__)
REPO = Path(CONF_DIR).parent
ALL = ("rgb", "thermal", "lidar", "velocity")


@dataclass
class TableSpec:
    """The training runs a table compares and the closed-loop conditions it evaluates them under."""

    experiments: list[str]
    conditions: list[tuple[str, Condition]]  # (row/column label, condition)
    evaluate: list[str] = field(default_factory=list)  # experiments evaluated (default: all)


def _day_night(task: str = "explore", missing: list[str] | None = None, label: str = "") -> list[tuple[str, Condition]]:
    return [(label, Condition(task=task, night=n, missing=list(missing or []))) for n in (False, True)]


def table_specs() -> dict[str, TableSpec]:
    """Tables I-IV of the paper as training runs x closed-loop conditions."""
    explore = _day_night()
    t2 = [c for m in ("rgb", "thermal", "lidar", "velocity", None) for c in _day_night(missing=[m] if m else [],
                                                                                       label=m or "none")]
    avail = {"rgb": ["rgb"], "rgb+thermal": ["rgb", "thermal"], "rgb+lidar": ["rgb", "lidar"],
             "rgb+velocity": ["rgb", "velocity"], "all": list(ALL)}
    t3 = [c for label, keep in avail.items() for c in _day_night(missing=[m for m in ALL if m not in keep], label=label)]
    return {
        "table1": TableSpec(
            ["nomad", "nomad_ft", "flownav", "flownav_ft", "concat_fusion", "modified_nomad", "mammoth_no_heuristic",
             "mammoth"],
            [*explore, ("", Condition(task="nav", night=False))],
        ),
        "table2": TableSpec(["mammoth"], t2),
        "table3": TableSpec(["mammoth"], t3),
        "table4": TableSpec(
            ["ablation/pretrained", "ablation/experts_8", "ablation/experts_32", "ablation/top2", "ablation/top8",
             "ablation/softmax_gating", "ablation/joint_router", "mammoth"],
            explore,
        ),
    }


#: what the fine-tuning rows start from (stand-ins for released weights: our own from-scratch runs)
FT_BASE = {"nomad_ft": "nomad", "flownav_ft": "flownav"}

SCALES = {
    "smoke": {"train": ["scale=smoke", "trainer.limit_train_batches=20", "logger=wandb"],
              "eval": {"worlds": 1, "minutes": 0.5, "nav_max_seconds": 60.0}},
    "demo": {"train": ["scale=smoke", "logger=wandb"], "eval": {"worlds": 1, "minutes": 1.5, "nav_max_seconds": 60.0}},
    "paper": {"train": ["scale=paper", "trainer=gpu", "logger=wandb"], "eval": {"worlds": 5, "minutes": 8.0, "nav_max_seconds": 300.0}},
}


def run_dir(root: Path, scale: str, experiment: str) -> Path:
    return root / "runs" / scale / experiment.replace("/", "_")


def ensure_trained(root: Path, scale: str, experiment: str, table: str, extra: list[str]) -> Path | None:
    """Train ``experiment`` unless a finished run exists; returns its last checkpoint (None if skipped)."""
    out = run_dir(root, scale, experiment)
    ckpt = out / "checkpoints" / "last.ckpt"
    if (out / "metrics.json").is_file() and ckpt.is_file():
        log.info("reusing trained %s (%s)", experiment, ckpt)
        return ckpt
    args = [f"experiment={experiment}", f"table={table}", f"hydra.run.dir={out}", *SCALES[scale]["train"], *extra]
    if experiment in FT_BASE:
        base = ensure_trained(root, scale, FT_BASE[experiment], table, extra)
        if base is None:
            return None
        args.append(f"init_from={base}")
    if experiment == "ablation/pretrained":
        weights = Path(os.environ.get("MAMMOTH_EFFICIENTNET_WEIGHTS", root / "weights" / "efficientnet_b0.pth"))
        if not weights.is_file():
            log.warning("skipping %s: no local pretrained EfficientNet-B0 weights at %s (see README)", experiment, weights)
            return None
    if ckpt.is_file():  # an interrupted run: resume it
        args.append(f"ckpt_path={ckpt}")
    log.info("training %s: python train.py %s", experiment, " ".join(args))
    env = dict(os.environ, MAMMOTH_ROOT=str(root))
    subprocess.run([sys.executable, str(REPO / "train.py"), *args], check=True, env=env, cwd=root)
    return ckpt


def run_table(name: str, root: Path, scale: str = "smoke", train_overrides: list[str] | None = None,
              eval_overrides: dict | None = None, spec: TableSpec | None = None) -> Path:
    """Train and evaluate everything table ``name`` needs (or ``spec``, a subset of it), then write the
    report; returns the report path."""
    from mammoth.evaluation.report import write_report
    from mammoth.navigation.config import load_navigation_config

    spec = spec or table_specs()[name]
    ev = {**SCALES[scale]["eval"], **(eval_overrides or {})}
    nav_cfg = OmegaConf.to_container(load_navigation_config(), resolve=True)
    for exp in spec.experiments:
        ckpt = ensure_trained(root, scale, exp, name, list(train_overrides or []))
        if ckpt is None:
            continue
        policy = load_eval_policy(ckpt)
        exp_name = OmegaConf.load(run_dir(root, scale, exp) / "config.yaml").experiment_name
        for _, cond in spec.conditions:
            if cond.task == "nav" and policy.goal_encoder is None:
                continue
            out = root / "results" / scale / name / exp_name / cond.key
            worlds = list(range(int(ev.get("world_offset", 0)), int(ev.get("world_offset", 0)) + int(ev["worlds"])))
            summary = evaluate_condition(policy, nav_cfg, cond, out, worlds=worlds, minutes=float(ev["minutes"]),
                                         nav_max_seconds=float(ev["nav_max_seconds"]), seed=int(ev.get("seed", 0)),
                                         strip_frames=int(ev.get("strip_frames", 6)),
                                         sim_overrides=ev.get("sim_overrides") or {},
                                         meta={"experiment": exp_name, "table": name, "scale": scale,
                                               "checkpoint": str(ckpt)})
            if ev.get("wandb", True):
                log_summary_to_wandb(summary, out, offline=bool(ev.get("wandb_offline", True)))
            log.info("%s | %s | %s: CR %.2f UB %.2f%s", name, exp_name, cond.key, summary["CR"], summary["UB"],
                     f" SR {summary['SR']:.0%}" if "SR" in summary else "")
    return write_report(root / "results" / scale, root / "runs" / scale, root / "report" / scale, scale=scale)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("tables", nargs="+", choices=[*table_specs(), "all"])
    p.add_argument("--scale", default=os.environ.get("SCALE", "smoke"), choices=list(SCALES))
    p.add_argument("--root", default=os.environ.get("MAMMOTH_ROOT", "."), type=Path)
    p.add_argument("--train-override", action="append", default=[], help="extra train.py override (repeatable)")
    p.add_argument("--eval", action="append", default=[], help="evaluation setting key=value (repeatable)")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    names = list(table_specs()) if "all" in a.tables else a.tables
    ev = OmegaConf.to_container(OmegaConf.from_dotlist(a.eval)) if a.eval else {}
    root = a.root.resolve()
    for name in names:
        report = run_table(name, root, a.scale, a.train_override, ev)
    print(f"report: {report}")


if __name__ == "__main__":
    main()
