"""Reproduce a paper table: train every row it needs (reusing finished runs), evaluate every condition in
closed loop (reusing finished runs), then write the report.

    python -m mammoth.evaluation.tables table2 --scale smoke
    python -m mammoth.evaluation.tables table1 --scale cpu --rows mammoth   # one row and the references
    make table2 SCALE=paper          # same code path, the paper's schedule (GPU)

Layout: ``<root>/runs/<scale>/<experiment>/`` (training outputs, checkpoints/last.ckpt, tables_train.json with
the command and wall time), ``<root>/results/<scale>/<table>/<experiment>/<condition>/`` (closed-loop results),
``<root>/results/<scale>/references/<expert|untrained|straight>/<condition>/`` (the reference drivers, shared
by the tables of a scale) and ``<table>/<experiment>/not_run.json`` for a row that cannot run here.

On a terminal a progress bar counts the table's cells (row x condition, references included) and, below it,
the simulated seconds of the condition being driven; ``--no-progress``, ``--eval progress=false`` or
``MAMMOTH_PROGRESS=0`` turn them off (they are off by themselves when stderr is not a terminal).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from mammoth.evaluation.closed_loop import Condition, evaluate_condition, log_summary_to_wandb
from mammoth.models.ranking import variant_name
from mammoth.navigation.video import progress_bar
from mammoth.training.callbacks import atomic_write_text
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
    # `make demo` (conf/scale/demo.yaml): 3 held-out worlds x 1.5 autonomous minutes by day and by night, the
    # references beside MAMMOTH; sized with the CPU recipe's evaluation speed to fit the 30-minute budget.
    "demo": {"train": ["scale=demo", "logger=csv"],
             "eval": {"worlds": 3, "minutes": 1.5, "nav_max_seconds": 60.0, "workers": 2}},
    "paper": {"train": ["scale=paper", "trainer=gpu", "logger=wandb"], "eval": {"worlds": 5, "minutes": 8.0, "nav_max_seconds": 300.0}},
    # The 2-core CPU recipe (conf/scale/cpu.yaml). Evaluation: 6 held-out worlds (two of each test biome) x 2
    # autonomous minutes = 12 minutes per condition, enough for exact Poisson intervals to separate a rate
    # of ~0.3/min (4 events: CI 0.09-0.85) from ~1.4/min (17 events: 0.82-2.27). workers=2: two worlds at
    # once, one per core. Measured 2026-12-15 on the shared 2-core machine: full-size MAMMOTH costs 0.50
    # CPU-min per autonomous minute (sim + rendering + policy, one torch thread), so one condition is about
    # 6 CPU-min (about 3 min wall on 2 idle cores; 12 min wall at load 8); the expert / straight references
    # (no rendering) take about 1 min per condition.
    # rankings: the recipe ranks by consensus (conf/scale/cpu.yaml, chosen on the validation worlds: over three
    # checkpoints 0.97 [0.75, 1.23] collisions/min against cost's 2.17 [1.84, 2.54], straight 2.24 [1.46, 3.28],
    # expert 0.00 [0.00, 0.31]), so MAMMOTH's checkpoint is driven a second
    # time with the paper's cost ranking (row "mammoth@cost"). Test worlds, seen before the choice: over three
    # runs consensus drove at 1.05 [0.74, 1.45] by day and 0.62 [0.39, 0.94] by night, cost at 1.95 / 1.57,
    # against straight 1.98 [1.25, 2.97], untrained 2.68 [1.82, 3.80] and expert 0.08 [0.00, 0.46]
    # (report/cpu/REPRODUCE.md, "Which sample drives", "A fresh draw", "The ranking chosen on validation worlds").
    "cpu": {"train": ["scale=cpu", "logger=csv"],
            "eval": {"worlds": 6, "minutes": 2.0, "nav_max_seconds": 120.0, "workers": 2,
                     "rankings": {"mammoth": ["cost"]}}},
}

#: the tables whose rows are experiments, where ``eval.rankings`` adds a row per extra ranking
RANKED_TABLES = ("table1", "table4")

#: where reference drivers' results live (shared by all tables of a scale): results/<scale>/references/<name>/
REFERENCE_DIR = "references"


def run_dir(root: Path, scale: str, experiment: str) -> Path:
    return root / "runs" / scale / experiment.replace("/", "_")


def not_run_reason(root: Path, experiment: str) -> str | None:
    """Why ``experiment`` cannot be trained on this machine (None if it can)."""
    if experiment in FT_BASE:
        base = not_run_reason(root, FT_BASE[experiment])
        return f"its base run {FT_BASE[experiment]} was not run: {base}" if base else None
    if experiment == "ablation/pretrained":
        weights = Path(os.environ.get("MAMMOTH_EFFICIENTNET_WEIGHTS", root / "weights" / "efficientnet_b0.pth"))
        if not weights.is_file():
            return (f"no local pretrained EfficientNet-B0 weights at {weights} (nothing is downloaded; save "
                    "torchvision's ImageNet weights there or set MAMMOTH_EFFICIENTNET_WEIGHTS, see README)")
    return None


def ensure_trained(root: Path, scale: str, experiment: str, table: str, extra: list[str]) -> Path | None:
    """Train ``experiment`` unless a finished run exists; returns its last checkpoint (None if it cannot be
    run here, see :func:`not_run_reason`). The command and wall time go to ``tables_train.json`` in the run."""
    out = run_dir(root, scale, experiment)
    ckpt = out / "checkpoints" / "last.ckpt"
    if (out / "metrics.json").is_file() and ckpt.is_file():
        log.info("reusing trained %s (%s)", experiment, ckpt)
        return ckpt
    reason = not_run_reason(root, experiment)
    if reason:
        log.warning("skipping %s: %s", experiment, reason)
        return None
    args = [f"experiment={experiment}", f"table={table}", f"hydra.run.dir={out}", *SCALES[scale]["train"], *extra]
    if experiment in FT_BASE:
        base = ensure_trained(root, scale, FT_BASE[experiment], table, extra)
        if base is None:
            return None
        args.append(f"init_from={base}")
    if ckpt.is_file():  # an interrupted run: resume it
        args.append(f"ckpt_path={ckpt}")
    log.info("training %s: python train.py %s", experiment, " ".join(args))
    env = dict(os.environ, MAMMOTH_ROOT=str(root))
    t0 = time.perf_counter()
    # One `train.py` per row rather than one Hydra multirun over the rows (which would also give SLURM through
    # hydra/launcher=mammoth_slurm): a sweep's jobs are independent grid points, but here each row has its own
    # fixed run dir that is reused or resumed from its own last.ckpt, *_ft rows need their base row's checkpoint
    # first (init_from), and rows without local weights are skipped. A multirun needs ckpt_path resolved per job
    # (an "auto" resume) and the two-stage base/fine-tune order; left for the tables rewrite (issue 16 note).
    subprocess.run([sys.executable, str(REPO / "train.py"), *args], check=True, env=env, cwd=root)
    log_file = out / "tables_train.json"
    prev = json.loads(log_file.read_text()) if log_file.is_file() else {"wall_s": 0.0, "commands": []}
    prev["wall_s"] = float(prev["wall_s"]) + time.perf_counter() - t0  # a resumed run adds its part
    prev["commands"].append("python train.py " + " ".join(args))
    atomic_write_text(log_file, json.dumps(prev, indent=1))
    return ckpt


def reference_conditions(spec: TableSpec) -> list[Condition]:
    """The conditions a table's references are driven under: its all-sensor conditions (by day and night,
    and navigation where the table has it); missing-sensor rows compare with these."""
    seen: dict[str, Condition] = {}
    for _, c in spec.conditions:
        if not c.missing and not c.degraded and not c.switches:
            seen.setdefault(c.key, c)
    return list(seen.values())


def reference_model_config(root: Path, scale: str, train_overrides: list[str]) -> Any:
    """The model config of this scale's MAMMOTH run (its saved config.yaml), else the composed one with the
    waypoint normalisation resolved from the scale's data as train.py resolves it: the architecture the
    untrained reference is built with. Unresolved, a standardised config decodes with center 0 / spread 1,
    so its untrained policy crawls (10 m/min against 52 on the cpu recipe) and looks safe for that reason."""
    saved = run_dir(root, scale, "mammoth") / "config.yaml"
    if saved.is_file():
        return OmegaConf.load(saved).model
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from mammoth.training.train import resolve_action_normalisation

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["experiment=mammoth", *SCALES[scale]["train"], *train_overrides,
                                           f"paths.root_dir={root.resolve()}"])  # its data, as ensure_trained's
    resolve_action_normalisation(cfg, instantiate(cfg.data))
    return cfg.model


def _copy_finished_runs(results: Path, table: str, experiment: str, cond_key: str, out: Path, checkpoint: str,
                        minutes: float) -> None:
    """Reuse runs of the same checkpoint, condition and length that another table already drove (Table I's
    MAMMOTH day run is Table II's "none" and Table III's "all" row), instead of driving them again."""
    for other in sorted(results.glob(f"*/{experiment}/{cond_key}/summary.json")):
        if other.parts[-4] == table:
            continue
        s = json.loads(other.read_text())
        if s.get("checkpoint") != checkpoint or float(s.get("minutes_per_world", -1)) != float(minutes):
            continue
        for run in sorted(other.parent.glob("world*/run.json")):
            dst = out / run.parent.name
            if not (dst / "run.json").is_file():
                shutil.copytree(run.parent, dst, dirs_exist_ok=True)
                log.info("reusing %s from table %s", run.parent, other.parts[-4])


def _eval_kwargs(ev: dict) -> dict[str, Any]:
    return {"minutes": float(ev["minutes"]), "nav_max_seconds": float(ev["nav_max_seconds"]),
            "seed": int(ev.get("seed", 0)), "strip_frames": int(ev.get("strip_frames", 6)),
            "sim_overrides": ev.get("sim_overrides") or {}, "workers": int(ev.get("workers", 1)),
            "progress": ev.get("progress"),
            **{k: ev[k] for k in ("video", "video_fps", "video_every", "video_width") if k in ev}}


def _worlds(ev: dict) -> list[int]:
    return list(range(int(ev.get("world_offset", 0)), int(ev.get("world_offset", 0)) + int(ev["worlds"])))


def run_references(root: Path, scale: str, conditions: list[Condition], ev: dict, nav_cfg: dict,
                   train_overrides: list[str] | None = None, names: tuple[str, ...] | None = None,
                   bar: Any = None) -> None:
    """Drive the reference drivers (expert, untrained, straight-ahead) under ``conditions`` on the same worlds,
    seeds and lengths as the rows; results under ``results/<scale>/references/<name>/<condition>/``.
    ``bar`` (a table's progress bar) advances by one per condition."""
    from mammoth.evaluation.references import REFERENCES, architecture_digest, reference_driver
    from mammoth.sim.config import load_config

    sim_cfg = load_config(None, ev.get("sim_overrides") or {})
    names = tuple(names or REFERENCES)
    model_cfg = reference_model_config(root, scale, list(train_overrides or [])) if "untrained" in names else None
    for name in names:
        driver = reference_driver(name, model_cfg, nav_cfg, sim_cfg, seed=int(ev.get("seed", 0)))
        for cond in conditions:
            _advance(bar, 0, f"{name} | {cond.key}")
            if cond.task == "nav" and name == "untrained" and driver.policy.goal_encoder is None:
                _advance(bar)
                continue
            out = root / "results" / scale / REFERENCE_DIR / name / cond.key
            meta = {"experiment": name, "table": REFERENCE_DIR, "scale": scale, "reference": True}
            if name == "untrained":  # no checkpoint: its architecture and seed say which policy drove
                meta |= {"architecture": architecture_digest(model_cfg), "init_seed": int(ev.get("seed", 0))}
            summary = evaluate_condition(driver, nav_cfg, cond, out, worlds=_worlds(ev), **_eval_kwargs(ev),
                                         meta=meta)
            log.info("reference %s | %s: CR %.2f [%.2f, %.2f] UB %.2f, %.1f m/min", name, cond.key, summary["CR"],
                     *summary["CR_ci"], summary["UB"], summary["distance_per_minute"])
            _advance(bar)


def _advance(bar: Any, cells: int = 1, doing: str | None = None) -> None:
    """Count ``cells`` finished table cells on ``bar`` (if any) and say what comes next."""
    if bar is None:
        return
    if doing is not None:
        bar.set_postfix_str(doing, refresh=False)
    bar.update(cells)


def extra_rankings(ev: dict, table: str, experiment: str, policy: Any) -> list[str]:
    """The rankings ``eval.rankings`` (experiment -> list) asks ``experiment`` to be driven with besides its
    own, in a table whose rows are experiments; one the policy cannot use (``cost`` without the heuristic) is
    refused by name."""
    from mammoth.models.ranking import check_ranking

    wanted = (ev.get("rankings") or {}).get(experiment) or []
    if table not in RANKED_TABLES:
        return []
    for ranking in wanted:
        try:
            check_ranking(str(ranking), policy.codec.heuristic)
        except ValueError as e:
            raise ValueError(f"eval.rankings.{experiment}: {e}") from e
    return [str(r) for r in dict.fromkeys(wanted) if str(r) != policy.ranking]


def run_table(name: str, root: Path, scale: str = "smoke", train_overrides: list[str] | None = None,
              eval_overrides: dict | None = None, spec: TableSpec | None = None) -> Path:
    """Train and evaluate everything table ``name`` needs (or ``spec``, a subset of it), then write the
    report; returns the report path."""
    from mammoth.evaluation.report import write_report
    from mammoth.navigation.config import load_navigation_config

    spec = spec or table_specs()[name]
    root.mkdir(parents=True, exist_ok=True)  # a fresh --root: training runs with it as the working folder
    ev = {**SCALES[scale]["eval"], **(eval_overrides or {})}
    nav_cfg = OmegaConf.to_container(load_navigation_config(), resolve=True)
    results = root / "results" / scale
    from mammoth.evaluation.references import REFERENCES

    references = ev.get("references", True)
    bar = progress_bar(len(spec.experiments) * len(spec.conditions)
                       + (len(REFERENCES) * len(reference_conditions(spec)) if references else 0),
                       enabled=ev.get("progress"), desc=f"{name} ({scale})", unit="cell")
    for exp in spec.experiments:
        _advance(bar, 0, f"training {exp}")
        bar.clear()  # train.py draws its own bars meanwhile
        ckpt = ensure_trained(root, scale, exp, name, list(train_overrides or []))
        bar.refresh()
        marker = results / name / exp.replace("/", "_") / "not_run.json"
        if ckpt is None:  # the report shows the row as "not run" with this reason
            atomic_write_text(marker, json.dumps({"experiment": exp, "reason": not_run_reason(root, exp)
                                                  or "training was skipped"}, indent=1))
            _advance(bar, len(spec.conditions))
            continue
        marker.unlink(missing_ok=True)
        policy = load_eval_policy(ckpt)
        exp_name = OmegaConf.load(run_dir(root, scale, exp) / "config.yaml").experiment_name
        own, extra = policy.ranking, extra_rankings(ev, name, exp, policy)
        if extra and bar.total is not None:  # the variant rows' cells, known once the policy is
            bar.total += len(extra) * len(spec.conditions)
        for ranking in [own, *extra]:
            policy.ranking = ranking
            row = exp_name if ranking == own else variant_name(exp_name, ranking)
            for _, cond in spec.conditions:
                _evaluate_cell(policy, row, cond, ckpt, name, scale, results, ev, nav_cfg, bar)
    if references:
        run_references(root, scale, reference_conditions(spec), ev, nav_cfg, list(train_overrides or []), bar=bar)
    bar.close()
    return write_report(results, root / "runs" / scale, root / "report" / scale, scale=scale)


def _evaluate_cell(policy: Any, row: str, cond: Condition, ckpt: Path, table: str, scale: str, results: Path,
                   ev: dict, nav_cfg: dict, bar: Any) -> None:
    """Drive one table cell (``row`` under ``cond``), reusing what another table drove with the same
    checkpoint; a navigation cell of a policy without a goal encoder is skipped."""
    _advance(bar, 0, f"{row} | {cond.key}")
    if cond.task == "nav" and policy.goal_encoder is None:
        _advance(bar)
        return
    out = results / table / row / cond.key
    _copy_finished_runs(results, table, row, cond.key, out, str(ckpt), float(ev["minutes"]))
    summary = evaluate_condition(policy, nav_cfg, cond, out, worlds=_worlds(ev), **_eval_kwargs(ev),
                                 meta={"experiment": row, "table": table, "scale": scale, "checkpoint": str(ckpt),
                                       "ranking": policy.ranking})
    if ev.get("wandb", True):
        log_summary_to_wandb(summary, out, offline=bool(ev.get("wandb_offline", True)))
    log.info("%s | %s | %s: CR %.2f [%.2f, %.2f] UB %.2f, %.1f m/min%s", table, row, cond.key,
             summary["CR"], *summary["CR_ci"], summary["UB"], summary["distance_per_minute"],
             f" SR {summary['SR']:.0%}" if "SR" in summary else "")
    _advance(bar)


def table_rows(name: str, rows: list[str] | None) -> TableSpec:
    """Table ``name`` restricted to ``rows`` (its experiments, in the table's order; None: all of them); a row
    the table does not have is refused with the table's rows named."""
    spec = table_specs()[name]
    if not rows:
        return spec
    unknown = [r for r in rows if r not in spec.experiments]
    if unknown:
        raise SystemExit(f"--rows {' '.join(unknown)}: not a row of {name}; its rows are {spec.experiments}")
    return TableSpec([e for e in spec.experiments if e in rows], spec.conditions)


def add_run_arguments(p: argparse.ArgumentParser, default_scale: str) -> None:
    """The options every train-and-evaluate command shares (tables, claims): scale, root, overrides."""
    p.add_argument("--scale", default=os.environ.get("SCALE", default_scale), choices=list(SCALES))
    p.add_argument("--root", default=os.environ.get("MAMMOTH_ROOT", "."), type=Path)
    p.add_argument("--train-override", action="append", default=[], help="extra train.py override (repeatable)")
    p.add_argument("--eval", action="append", default=[], help="evaluation setting key=value (repeatable)")


def eval_overrides(dotlist: list[str]) -> dict:
    """``--eval key=value`` settings as a dict (empty when none)."""
    return OmegaConf.to_container(OmegaConf.from_dotlist(dotlist)) if dotlist else {}  # type: ignore[return-value]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("tables", nargs="+", choices=[*table_specs(), "all"])
    add_run_arguments(p, "smoke")
    p.add_argument("--no-progress", action="store_true", help="no progress bars (also MAMMOTH_PROGRESS=0)")
    p.add_argument("--rows", nargs="+", metavar="EXPERIMENT",
                   help="train and evaluate only these rows of each table (with the references), e.g. --rows mammoth")
    a = p.parse_args(argv)
    from tqdm.contrib.logging import logging_redirect_tqdm

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    names = list(table_specs()) if "all" in a.tables else a.tables
    ev = eval_overrides(a.eval)
    if a.no_progress:
        ev["progress"] = False
    root = a.root.resolve()
    with logging_redirect_tqdm():  # log lines go above the bars instead of through them
        for name in names:
            report = run_table(name, root, a.scale, a.train_override, ev, spec=table_rows(name, a.rows))
    print(f"report: {report}")


if __name__ == "__main__":
    main()
