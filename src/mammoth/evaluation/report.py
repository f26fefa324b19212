"""``mammoth-report``: the closed-loop results laid out like the paper's tables, with plots.

Every number comes from a ``summary.json`` written by ``mammoth-eval`` / ``mammoth.evaluation.tables``; the
only typed-in figures are the paper's own (:mod:`mammoth.evaluation.paper_values`), shown beside ours.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mammoth.evaluation import paper_values  # noqa: E402
from mammoth.evaluation.tables import table_specs  # noqa: E402
from mammoth.training.callbacks import atomic_write_text  # noqa: E402

TITLES = {
    "table1": "Table I: end-to-end baselines (exploration CR/UB day and night, navigation SR by day)",
    "table2": "Table II: MAMMOTH with one modality missing (exploration)",
    "table3": "Table III: RGB plus one other modality (exploration)",
    "table4": "Table IV: architectural ablations (exploration)",
}


def load_summaries(results_root: Path) -> dict[tuple[str, str, str], dict[str, Any]]:
    """``(table, experiment, condition_key) -> summary`` for every ``summary.json`` below the root."""
    out = {}
    for f in sorted(Path(results_root).glob("*/*/*/summary.json")):
        s = json.loads(f.read_text())
        table, exp, cond = f.parts[-4], f.parts[-3], f.parts[-2]
        s["_dir"] = str(f.parent)
        out[(table, exp, cond)] = s
    return out


def _fmt(value: float | None, pct: bool = False) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.0%}" if pct else f"{value:.2f}"


def _cell(ours: float | None, paper: float | None, pct: bool = False) -> str:
    return f"{_fmt(ours, pct)} ({_fmt(paper, pct)})"


def _exp_name(exp: str) -> str:
    return exp.replace("/", "_")


def table_rows(name: str, summaries: dict) -> tuple[list[str], list[list[str]], list[dict]]:
    """Header, Markdown rows and plot records of one table."""
    spec = table_specs()[name]
    paper = getattr(paper_values, name.upper())
    got = {(e, c): s for (t, e, c), s in summaries.items() if t == name}
    plot: list[dict] = []
    if name in ("table1", "table4"):
        header = ["E2E policy" if name == "table1" else "Ablation", "Day CR", "Day UB", "Night CR", "Night UB"]
        if name == "table1":
            header.append("Day SR")
        rows = []
        for exp in spec.experiments:
            e = _exp_name(exp)
            day, night = got.get((e, "explore-day-all")), got.get((e, "explore-night-all"))
            if day is None and night is None:
                continue
            ref = paper.get(e, (None,) * 5)
            row = [e, _cell(day and day["CR"], ref[0]), _cell(day and day["UB"], ref[1]),
                   _cell(night and night["CR"], ref[2]), _cell(night and night["UB"], ref[3])]
            if name == "table1":
                nav = got.get((e, "nav-day-all"))
                row.append(_cell(nav.get("SR") if nav else None, ref[4], pct=True))
            rows.append(row)
            plot.append({"label": e, "ours": [x and x["CR"] for x in (day, night)] + [x and x["UB"] for x in (day, night)],
                         "paper": [ref[0], ref[2], ref[1], ref[3]]})
        return header, rows, plot
    header = ["Missing modality" if name == "table2" else "Available modalities", "Day CR", "Day UB", "Night CR",
              "Night UB"]
    rows = []
    labels = list(dict.fromkeys(label for label, _ in spec.conditions))
    for label in labels:
        conds = {c.night: c for lab, c in spec.conditions if lab == label}
        day, night = got.get(("mammoth", conds[False].key)), got.get(("mammoth", conds[True].key))
        if day is None and night is None:
            continue
        ref = paper.get(label, (None,) * 4)
        rows.append([label, _cell(day and day["CR"], ref[0]), _cell(day and day["UB"], ref[1]),
                     _cell(night and night["CR"], ref[2]), _cell(night and night["UB"], ref[3])])
        plot.append({"label": label, "ours": [x and x["CR"] for x in (day, night)] + [x and x["UB"] for x in (day, night)],
                     "paper": [ref[0], ref[2], ref[1], ref[3]]})
    return header, rows, plot


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def plot_bars(records: list[dict], title: str, out_png: Path) -> Path:
    """Grouped bars: CR and UB by day and night, ours (solid) next to the paper's (hatched)."""
    metrics = ["CR day", "CR night", "UB day", "UB night"]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8), sharey=False)
    x = np.arange(len(records))
    for j, (ax, m) in enumerate(zip(axes, metrics)):
        ours = [r["ours"][j] if r["ours"][j] is not None else np.nan for r in records]
        ref = [r["paper"][j] if r["paper"][j] is not None else np.nan for r in records]
        ax.bar(x - 0.2, ours, 0.4, label="ours", color="#1f77b4")
        ax.bar(x + 0.2, ref, 0.4, label="paper", color="#cccccc", hatch="//", edgecolor="#666666")
        ax.set_xticks(x, [r["label"] for r in records], rotation=45, ha="right", fontsize=8)
        ax.set_title(m + " (per min)")
    axes[0].legend()
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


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


def write_report(results_root: Path, runs_root: Path, out_dir: Path, scale: str = "smoke") -> Path:
    """Write ``index.md`` with every table found plus PNG plots; returns the index path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summaries = load_summaries(Path(results_root))
    parts = [f"# MAMMOTH reproduction report ({scale} scale)", ""]
    if scale != "paper":
        parts += [f"> **{scale.upper()} SCALE**: small data and few training steps, same code path. These numbers test",
                  "> the pipeline; they are not comparable with the paper's. Use `SCALE=paper` on a GPU for that.", ""]
    parts += ["Each cell is **ours (paper)**. CR: collisions per autonomous minute. UB: undesirable behaviours per",
              "autonomous minute (trail departures, rough/ditch entries with a safer option nearby, stuck/flipped/out-of-bounds",
              "interventions). SR: share of visual-goal navigation runs that reached the goal. Paper values: "
              + paper_values.SOURCE + ".", ""]
    for name in table_specs():
        header, rows, plot = table_rows(name, summaries)
        if not rows:
            continue
        parts += [f"## {TITLES[name]}", "", markdown_table(header, rows), ""]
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
    load_png = plot_expert_load(Path(runs_root), out_dir / "expert_load.png")
    if load_png:
        parts += ["## Expert load per modality router", "", f"![expert load]({load_png.name})", ""]
    index = out_dir / "index.md"
    atomic_write_text(index, "\n".join(parts))
    return index


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Gather closed-loop results into the paper's tables.")
    p.add_argument("--root", default=".", type=Path, help="project root holding results/ and runs/")
    p.add_argument("--scale", default="smoke")
    a = p.parse_args(argv)
    root = a.root.resolve()
    index = write_report(root / "results" / a.scale, root / "runs" / a.scale, root / "report" / a.scale, a.scale)
    print(f"report: {index}")


if __name__ == "__main__":
    main()
