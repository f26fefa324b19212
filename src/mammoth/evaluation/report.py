"""``mammoth-report``: the closed-loop results laid out like the paper's tables, with plots.

Every number comes from a ``summary.json`` written by ``mammoth-eval`` / ``mammoth.evaluation.tables``; the
only typed-in figures are the paper's own (:mod:`mammoth.evaluation.paper_values`), shown beside ours.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mammoth.evaluation import paper_values
from mammoth.evaluation.bar import bar_section
from mammoth.evaluation.tables import table_specs
from mammoth.training.callbacks import atomic_write_text

TITLES = {
    "table1": "Table I: end-to-end baselines (exploration CR/UB day and night, navigation SR by day)",
    "table2": "Table II: MAMMOTH with one modality missing (exploration)",
    "table3": "Table III: RGB plus one other modality (exploration)",
    "table4": "Table IV: architectural ablations (exploration)",
}


def load_summaries(results_root: Path) -> dict[tuple[str, str, str], dict[str, Any]]:
    """``(table, experiment, condition_key) -> summary`` for every ``summary.json`` below the root (the
    reference drivers' results are the table ``references``)."""
    out = {}
    for f in sorted(Path(results_root).glob("*/*/*/summary.json")):
        s = json.loads(f.read_text())
        table, exp, cond = f.parts[-4], f.parts[-3], f.parts[-2]
        s["_dir"] = str(f.parent)
        out[(table, exp, cond)] = s
    return out


def load_not_run(results_root: Path) -> dict[tuple[str, str], str]:
    """``(table, experiment) -> reason`` for rows that could not be run here (``not_run.json``)."""
    out = {}
    for f in sorted(Path(results_root).glob("*/*/not_run.json")):
        out[(f.parts[-3], f.parts[-2])] = str(json.loads(f.read_text()).get("reason", "not run"))
    return out


def _fmt(value: float | None, pct: bool = False) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.0%}" if pct else f"{value:.2f}"


def _exp_name(exp: str) -> str:
    return exp.replace("/", "_")


def rate_cell(s: dict | None, metric: str, paper: float | None = None) -> str:
    """``rate [95% CI] (paper)``; a CR cell adds its collisions and distinct sites on a second line."""
    if s is None:
        return "-"
    key = "CR" if metric == "CR" else "UB"
    ci = s.get(f"{key}_ci") or [float("nan")] * 2
    text = f"{_fmt(s[key])} [{_fmt(ci[0])}, {_fmt(ci[1])}]"
    if paper is not None:
        text += f" ({_fmt(paper)})"
    if metric == "CR":
        text += f"<br>{int(s['collisions'])} at {int(s.get('collision_sites', s['collisions']))} sites"
    return text


def sr_cell(s: dict | None, paper: float | None = None) -> str:
    """``SR [Wilson 95% CI] successes/runs (paper)``."""
    if s is None or "SR" not in s:
        return "-" if paper is None else f"- ({_fmt(paper, pct=True)})"
    ci = s.get("SR_ci") or [float("nan")] * 2
    text = (f"{_fmt(s['SR'], True)} [{_fmt(ci[0], True)}, {_fmt(ci[1], True)}] "
            f"{s.get('nav_successes', '?')}/{s.get('nav_runs', s['runs'])}")
    return text + (f" ({_fmt(paper, pct=True)})" if paper is not None else "")


def _dist(s: dict | None) -> str:
    if s is None or "distance_per_minute" not in s:
        return "-"
    return f"{s['distance_per_minute']:.1f}"


def _exposure(*cells: dict | None) -> str:
    return " / ".join("-" if c is None else f"{c['autonomous_minutes']:.1f} ({c['runs']})" for c in cells)


def _ci_pair(s: dict | None, key: str) -> tuple[float, float]:
    if s is None or not s.get(f"{key}_ci"):
        return (float("nan"), float("nan"))
    return tuple(s[f"{key}_ci"])  # type: ignore[return-value]


def _row(label: str, day: dict | None, night: dict | None, ref: tuple, nav: dict | None = None,
         with_sr: bool = False) -> tuple[list[str], dict]:
    row = [label, rate_cell(day, "CR", ref[0]), rate_cell(day, "UB", ref[1]), _dist(day),
           rate_cell(night, "CR", ref[2]), rate_cell(night, "UB", ref[3]), _dist(night)]
    if with_sr:
        row.append(sr_cell(nav, ref[4] if len(ref) > 4 else None))
    row.append(_exposure(day, night))
    plot = {"label": label, "ours": [x and x["CR"] for x in (day, night)] + [x and x["UB"] for x in (day, night)],
            "ci": [_ci_pair(x, "CR") for x in (day, night)] + [_ci_pair(x, "UB") for x in (day, night)],
            "paper": [ref[0], ref[2], ref[1], ref[3]]}
    return row, plot


def table_rows(name: str, summaries: dict, not_run: dict | None = None) -> tuple[list[str], list[list[str]], list[dict]]:
    """Header, Markdown rows and plot records of one table: its rows, the references (same worlds and
    conditions, all sensors), and rows that could not be run here with the reason."""
    from mammoth.evaluation.references import OPTIONAL_REFERENCES, REFERENCE_LABELS, REFERENCES
    from mammoth.evaluation.tables import REFERENCE_DIR

    spec = table_specs()[name]
    paper = getattr(paper_values, name.upper())
    got = {(e, c): s for (t, e, c), s in summaries.items() if t == name}
    refs = {(e, c): s for (t, e, c), s in summaries.items() if t == REFERENCE_DIR}
    plot: list[dict] = []
    rows = []
    with_sr = name == "table1"
    first = {"table1": "E2E policy", "table4": "Ablation", "table2": "Missing modality",
             "table3": "Available modalities"}[name]
    header = [first, "Day CR", "Day UB", "Day m/min", "Night CR", "Night UB", "Night m/min"]
    if with_sr:
        header.append("Day SR")
    header.append("min (runs) day / night")
    if name in ("table1", "table4"):
        for exp in spec.experiments:
            e = _exp_name(exp)
            day, night = got.get((e, "explore-day-all")), got.get((e, "explore-night-all"))
            if day is None and night is None:
                reason = (not_run or {}).get((name, e))
                if reason:
                    rows.append([e, f"not run: {reason}", *[""] * (len(header) - 2)])
                continue
            row, rec = _row(e, day, night, paper.get(e, (None,) * 5), got.get((e, "nav-day-all")), with_sr)
            rows.append(row)
            plot.append(rec)
            # the same checkpoint driven with another ranking (eval.rankings): no paper value to stand beside
            for variant in sorted({v for v, _ in got if v.startswith(f"{e}@")}):
                row, rec = _row(variant, got.get((variant, "explore-day-all")), got.get((variant, "explore-night-all")),
                                (None,) * 5, got.get((variant, "nav-day-all")), with_sr)
                rows.append(row)
                plot.append(rec)
    else:
        labels = list(dict.fromkeys(label for label, _ in spec.conditions))
        for label in labels:
            conds = {c.night: c for lab, c in spec.conditions if lab == label}
            day, night = got.get(("mammoth", conds[False].key)), got.get(("mammoth", conds[True].key))
            if day is None and night is None:
                continue
            row, rec = _row(label, day, night, paper.get(label, (None,) * 4))
            rows.append(row)
            plot.append(rec)
    if rows:  # references only beside rows of our own
        for r in REFERENCES + OPTIONAL_REFERENCES:  # an optional one only where it was driven
            day, night = refs.get((r, "explore-day-all")), refs.get((r, "explore-night-all"))
            if day is None and night is None:
                continue
            row, rec = _row(f"*{REFERENCE_LABELS[r]}*", day, night, (None,) * 5, refs.get((r, "nav-day-all")), with_sr)
            rec["label"] = r
            rows.append(row)
            plot.append(rec)
    return header, rows, plot


def standin_lines(runs_root: Path) -> list[str]:
    """One sentence per NoMaD / FlowNav row of Table I saying what stands in here for the authors' released,
    GNM-trained weights (from each run's ``config.yaml`` when it was trained)."""
    import yaml

    from mammoth.evaluation.tables import FT_BASE

    names = {"nomad": "NoMaD", "flownav": "FlowNav"}
    out = ["**What stands in for the released weights** (the paper's NoMaD and FlowNav rows are the authors' "
           "GNM-trained models, the -FT rows those fine-tuned on the robot's data; nothing is downloaded here):", ""]
    for exp in ("nomad", "nomad_ft", "flownav", "flownav_ft"):
        f = Path(runs_root) / exp / "config.yaml"
        cfg = yaml.safe_load(f.read_text()) if f.is_file() else {}
        data = cfg.get("data") or {}
        prep = data.get("prepare") or {}
        base = FT_BASE.get(exp, exp)
        if exp in FT_BASE:
            init = cfg.get("init_from")
            own = init and Path(runs_root).resolve() / base in Path(init).resolve().parents
            start = (f"the {base} row's checkpoint" if own or not init else f"`{Path(init).name}`") + " (`init_from`)"
            size = f", {prep['minutes']:g} min over {prep['worlds']} training worlds" if "minutes" in prep else ""
            out.append(f"* **{exp}** (the released {names[base]} fine-tuned on the robot data): starts from {start} "
                       f"and fine-tunes on the simulator's robot data (the embedded dataset{size}).")
        elif str(prep.get("_target_", "")).endswith("ensure_gnm_standin") or not cfg:
            size = f"{prep['minutes']:g} min of simulated expert driving over {prep['worlds']} worlds" \
                if "minutes" in prep else "simulated expert driving in worlds"
            prior = " plus the simulator's depth camera as FlowNav's prior" if exp == "flownav" else ""
            out.append(f"* **{exp}** (stands in for the released {names[exp]} weights): trained from scratch on "
                       f"GNM-format data only, the project's stand-in corpus ({size} of the `gnm` split, which neither "
                       f"the robot data nor the evaluation use; RGB{prior}, cost unknown; `mammoth.sim.gnm_export`).")
        else:
            paths = ", ".join(f"`{d.get('path')}`" for d in data.get("datasets") or []) or "its configured data"
            out.append(f"* **{exp}** (stands in for the released {names[exp]} weights): trained from scratch on "
                       f"{paths}.")
    return [*out, ""]


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def plot_bars(records: list[dict], title: str, out_png: Path) -> Path:
    """Grouped bars: CR and UB by day and night with their 95% intervals, ours (solid) next to the
    paper's (hatched)."""
    metrics = ["CR day", "CR night", "UB day", "UB night"]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8), sharey=False)
    x = np.arange(len(records))
    for j, (ax, m) in enumerate(zip(axes, metrics)):
        ours = np.array([r["ours"][j] if r["ours"][j] is not None else np.nan for r in records], float)
        ci = np.array([r.get("ci", [(np.nan, np.nan)] * 4)[j] for r in records], float).reshape(-1, 2)
        err = np.stack([np.clip(ours - ci[:, 0], 0, None), np.clip(ci[:, 1] - ours, 0, None)])
        ref = [r["paper"][j] if r["paper"][j] is not None else np.nan for r in records]
        ax.bar(x - 0.2, ours, 0.4, yerr=np.nan_to_num(err), capsize=2, label="ours (95% CI)", color="#1f77b4")
        ax.bar(x + 0.2, ref, 0.4, label="paper", color="#cccccc", hatch="//", edgecolor="#666666")
        ax.set_xticks(x, [r["label"] for r in records], rotation=45, ha="right", fontsize=8)
        ax.set_title(m + " (per min)")
    axes[0].legend()
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def claims_section(claims: list[dict]) -> list[str]:
    """Markdown of the claims with their figures and verdicts (:mod:`mammoth.evaluation.claims`)."""
    from mammoth.evaluation import claims as claims_mod

    if not any(p["verdict"] != "not evaluated" for c in claims for p in c["parts"]):
        return []

    def side(p: dict, k: str) -> str:
        return (f"{p[k + '_rate']:.2f} [{p[k + '_ci'][0]:.2f}, {p[k + '_ci'][1]:.2f}] "
                f"({p[k + '_events']} in {p[k + '_minutes']:.1f} min, {p[k + '_runs']} runs)")

    out = ["## The paper's claims", "", claims_mod.VERDICT_RULE, "",
           "| claim | part | A | B | A / B rate ratio [95% CI] | p (claimed direction) | verdict |",
           "|---|---|---|---|---|---|---|"]
    for c in claims:
        for i, p in enumerate(c["parts"]):
            label = f"({c['claim']}) {c['text']}: **{c['verdict']}**" if i == 0 else ""
            a, b = f"{p['a'][1]} {p['a'][2]}", f"{p['b'][1]} {p['b'][2]}"
            if p["verdict"] == "not evaluated":
                out.append(f"| {label} | {p['part']} {p['metric']} | {a} | {b} | - | - | not evaluated |")
                continue
            ratio = f"{p['ratio']:.2f} [{p['ratio_ci'][0]:.2f}, {p['ratio_ci'][1]:.2f}]"
            out.append(f"| {label} | {p['part']} {p['metric']} ({p['direction']}) | {a}: {side(p, 'a')} | "
                       f"{b}: {side(p, 'b')} | {ratio} | {p['p_claimed']:.3g} | {p['verdict']} |")
    return [*out, ""]


def _scale_recipe(scale: str) -> list[str]:
    """The comment header of ``conf/scale/<scale>.yaml`` (the recipe's documentation), quoted."""
    from mammoth.training.train import CONF_DIR

    f = Path(CONF_DIR) / "scale" / f"{scale}.yaml"
    if not f.is_file():
        return []
    lines = [ln[1:].strip() for ln in f.read_text().splitlines() if ln.startswith("#") and "@package" not in ln]
    return [f"> {ln}" for ln in lines] + [""] if lines else []


def header_lines(scale: str, summaries: dict, runs_root: Path) -> list[str]:
    """Scale, evaluation volume per condition, commits, wall times and the protocol, from the results."""
    from mammoth.evaluation.closed_loop import git_commit

    vol = sorted({(int(s["runs"]), float(s.get("minutes_per_world", float("nan")))) for (_t, _e, c), s in
                  summaries.items() if c.startswith("explore")})
    commits = sorted({str(s.get("commit", "unknown")) for s in summaries.values()})
    out = [f"* **Scale** `{scale}`; report written at commit `{git_commit()}`; runs evaluated at "
           + ", ".join(f"`{c}`" for c in commits) + "."]
    if vol:
        out.append("* **Evaluation volume per exploration condition**: "
                   + "; ".join(f"{n} held-out worlds x {m:g} autonomous min" for n, m in vol)
                   + " (same worlds, seeds and lengths for every row and reference).")
    walls = [(t, e, c, s["wall_s"]) for (t, e, c), s in summaries.items() if s.get("wall_s")]
    if walls:
        pol = sorted(w for t, e, c, w in walls if t != "references" and c.startswith("explore"))
        total = sum(w for *_x, w in walls) / 60
        line = f"* **Evaluation wall time**: {total:.0f} min for {len(walls)} conditions"
        if pol:
            line += f"; one policy exploration condition took {pol[len(pol) // 2] / 60:.1f} min (median)"
        out.append(line + " on this machine.")
    trains = []
    for f in sorted(Path(runs_root).glob("*/tables_train.json")):
        t = json.loads(f.read_text())
        trains.append(f"{f.parent.name} {float(t['wall_s']) / 60:.0f} min")
    if trains:
        out.append("* **Training wall time**: " + ", ".join(trains) + " (commands in each run's tables_train.json).")
    out += [("* **Protocol**: after a collision the operator relocates the robot (identically for every row):"
             " to free ground at least `metrics.relocate_distance` m from the contact point, heading along the"
             " longest free ray not facing the obstacle, counted as an intervention (in UB). *sites*: distinct"
             " collision sites (collisions within `metrics.collision_site_radius` m are one site)."),
            ("* **Intervals**: 95%; exact Poisson (Garwood) for CR and UB (events / autonomous minutes pooled over"
             " the worlds), Wilson for SR. *m/min*: metres driven per autonomous minute (reset jumps excluded), so"
             " a policy that crawls or circles cannot look safe."),
            ("* **References** (italic rows) drive the same worlds and conditions with all sensors: the privileged"
             " expert (map-aware planner; its planned path given as waypoints at the policies' 2 Hz, tracked by"
             " the same controller), the untrained policy (MAMMOTH architecture, seeded random initialisation,"
             " no checkpoint) and a straight-ahead driver."), ""]
    return out


def bundle_results(summaries: dict, runs_root: Path, out_dir: Path) -> None:
    """Make the report folder self-contained (to commit or share it): copy every cell's ``summary.json`` and its
    first world's ``map.png``/``strip.png``/``run.mp4`` to ``cells/<table>/<experiment>/<condition>/``, and each training
    run's ``config.yaml``, ``metrics.json``, ``tables_train.json``, ``expert_load.json`` and, where they exist,
    ``head_stage.json`` and ``context_probe.json`` to ``runs/<run>/`` (never checkpoints). Cells' ``_dir`` then points into the bundle, so the index links stay inside it."""
    for (table, exp, cond), s in summaries.items():
        src = Path(s["_dir"])
        dst = out_dir / "cells" / table / exp / cond
        dst.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src / "summary.json", dst / "summary.json")
        for world in sorted(src.glob("world*"))[:1]:
            for name in ("map.png", "strip.png", "run.mp4"):
                if (world / name).is_file():
                    (dst / world.name).mkdir(exist_ok=True)
                    shutil.copy2(world / name, dst / world.name / name)
        s["_dir"] = str(dst)
    for run in sorted(p for p in Path(runs_root).glob("*") if p.is_dir()):
        for name in ("config.yaml", "metrics.json", "tables_train.json", "expert_load.json", "head_stage.json",
                     "context_probe.json"):
            if (run / name).is_file():
                (out_dir / "runs" / run.name).mkdir(parents=True, exist_ok=True)
                shutil.copy2(run / name, out_dir / "runs" / run.name / name)


def write_report(results_root: Path, runs_root: Path, out_dir: Path, scale: str = "smoke", bundle: bool = False) -> Path:
    """Write ``index.md`` with every table found (references, intervals, distance per minute, sites, rows not
    run), the claims and PNG plots, plus ``claims.json``; returns the index path. ``bundle`` copies what the
    report shows into its folder (:func:`bundle_results`)."""
    from mammoth.evaluation.claims import evaluate_claims

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summaries = load_summaries(Path(results_root))
    if bundle:
        bundle_results(summaries, Path(runs_root), out_dir)
    not_run = load_not_run(Path(results_root))
    parts = [f"# MAMMOTH reproduction report ({scale} scale)", ""]
    if scale != "paper":
        parts += [f"> **{scale.upper()} SCALE**: less data and fewer training steps than the paper, same code path.",
                  "> These numbers are not comparable with the paper's. Use `SCALE=paper` on a GPU for that.", ""]
    parts += _scale_recipe(scale)
    parts += header_lines(scale, summaries, Path(runs_root))
    parts += ["Each cell is **ours [95% CI] (paper)**. CR: collisions per autonomous minute. UB: undesirable",
              "behaviours per autonomous minute (trail departures, rough/ditch entries with a safer option nearby,",
              "stuck/flipped/out-of-bounds interventions and collision relocations). SR: share of visual-goal",
              "navigation runs that reached the goal. Paper values: " + paper_values.SOURCE + ".", ""]
    for name in table_specs():
        header, rows, plot = table_rows(name, summaries, not_run)
        if not rows:
            continue
        parts += [f"## {TITLES[name]}", "", markdown_table(header, rows), ""]
        if name == "table1":
            parts += standin_lines(Path(runs_root))
            parts += bar_section(summaries, name)
        if plot:
            png = plot_bars(plot, TITLES[name], out_dir / f"{name}_bars.png")
            parts += [f"![{name} bars]({png.name})", ""]
        runs = sorted((k, s) for k, s in summaries.items() if k[0] == name)
        gallery = []
        for (t, exp, cond), s in runs:
            maps = sorted(Path(s["_dir"]).glob("world*/map.png"))
            if maps:
                rel = os.path.relpath(maps[0].resolve(), out_dir.resolve())
                gallery.append(f"[{exp} / {cond}]({rel})")
        if gallery:
            parts += ["Driven paths (top-down maps with collisions and terrain events marked): " + ", ".join(gallery), ""]
    claims = evaluate_claims({k: v for k, v in summaries.items()})
    atomic_write_text(out_dir / "claims.json", json.dumps(claims, indent=1))
    parts += claims_section(claims)
    load_png = plot_expert_load(Path(runs_root), out_dir / "expert_load.png")
    if load_png:
        parts += ["## Expert load per modality router", "", f"![expert load]({load_png.name})", ""]
    index = out_dir / "index.md"
    atomic_write_text(index, "\n".join(parts))
    return index


def plot_expert_load(runs_root: Path, out_png: Path) -> Path | None:
    """Heat map of the share of tokens each router sends to each expert (last validation of each MoE run)."""
    loads = []
    for f in sorted(Path(runs_root).glob("*/expert_load.json")):
        loads.append((f.parent.name, json.loads(f.read_text())["load"]))
    if not loads:
        return None
    fig, axes = plt.subplots(1, len(loads), figsize=(4.5 * len(loads), 3.2), squeeze=False)
    for ax, (name, load) in zip(axes[0], loads):
        routers = list(load)
        grid = np.array([load[r] for r in routers])
        im = ax.imshow(grid, aspect="auto", cmap="viridis", vmin=0)
        ax.set_yticks(range(len(routers)), routers, fontsize=8)
        ax.set_xlabel("expert")
        ax.set_title(name, fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.05)
    fig.suptitle("Expert load per router (share of that router's tokens)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png



def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Gather closed-loop results into the paper's tables.")
    p.add_argument("--root", default=".", type=Path, help="project root holding results/ and runs/")
    p.add_argument("--scale", default="smoke")
    p.add_argument("--bundle", action="store_true", help="copy summaries, first-world maps/strips and run records "
                   "(no checkpoints) into the report folder, so it can be committed or shared on its own")
    a = p.parse_args(argv)
    root = a.root.resolve()
    index = write_report(root / "results" / a.scale, root / "runs" / a.scale, root / "report" / a.scale, a.scale,
                         bundle=a.bundle)
    print(f"report: {index}")


if __name__ == "__main__":
    main()
