"""``mammoth-compare``: closed-loop rates of several rows, each pooled over its draws, side by side.

One closed-loop cell (``summary.json``) measures one draw of data, readout and training; its Poisson
interval says how well that draw was measured, not how much draws differ. On the cpu recipe two draws of the
same settings gave CR 0.86 and 2.41 by day, further apart than either interval. This command makes that
visible instead of leaving it to hand arithmetic::

    mammoth-compare recipe=runs/a/.../explore-day-all,runs/b/.../explore-day-all \\
        straight=report/cpu/cells/references/straight/explore-day-all

Each ``LABEL=CELL[,CELL...]`` is a row; several cells are draws of it (other data seeds, training seeds,
hosts) and are pooled. For each row it prints the pooled rate with its exact interval, every draw's rate,
and two dispersion tests (:func:`~mammoth.evaluation.stats.dispersion_test`): between the draws, and
between the worlds of every draw. Then every row against the reference row (``--against``, default the
first): the exact conditional rate ratio of the pooled counts, with a warning where a dispersion test says
the pooled counts are not one Poisson rate (the test is then optimistic).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mammoth.evaluation.stats import LEVEL, compare_rates, dispersion_test, poisson_interval

#: closed-loop rates: the ``summary.json`` event count behind each
METRICS = {"CR": "collisions", "UB": "ub_events"}
#: dispersion p-values below this flag a row's pooled test as optimistic
DISPERSION_ALPHA = 0.05


@dataclass
class Draw:
    """One closed-loop cell of a row."""

    path: str
    events: int
    minutes: float
    distance_m: float
    world_events: list[int]
    world_minutes: list[float]

    @property
    def rate(self) -> float:
        return self.events / self.minutes


@dataclass
class Row:
    """A row of the comparison: its label and its draws."""

    label: str
    draws: list[Draw] = field(default_factory=list)

    @property
    def events(self) -> int:
        return sum(d.events for d in self.draws)

    @property
    def minutes(self) -> float:
        return sum(d.minutes for d in self.draws)


def load_cell(path: str | Path, metric: str) -> Draw:
    """The ``metric`` counts of the cell at ``path`` (a cell folder or its ``summary.json``)."""
    if metric not in METRICS:
        raise ValueError(f"metric {metric!r}; allowed {list(METRICS)}")
    p = Path(path)
    file = p / "summary.json" if p.is_dir() else p
    if not file.is_file():
        raise FileNotFoundError(f"{p}: no closed-loop summary.json there (a cell folder such as "
                                "results/<scale>/<table>/<row>/explore-day-all)")
    try:
        s = json.loads(file.read_text())
    except ValueError as e:
        raise ValueError(f"{file}: not JSON ({e})") from None
    key = METRICS[metric]
    missing = [k for k in (key, "autonomous_minutes") if k not in s]
    if missing:
        raise ValueError(f"{file}: not a closed-loop summary (no {', '.join(missing)})")
    minutes = float(s["autonomous_minutes"])
    if minutes <= 0:
        raise ValueError(f"{file}: {minutes} autonomous minutes; nothing was driven")
    worlds = s.get("per_world") or []
    world_key = "collisions" if metric == "CR" else "UB"
    return Draw(str(file), int(s[key]), minutes, float(s.get("distance_m", float("nan"))),
                [int(w[world_key]) for w in worlds if float(w.get("minutes", 0)) > 0],
                [float(w["minutes"]) for w in worlds if float(w.get("minutes", 0)) > 0])


def parse_row(spec: str, metric: str) -> Row:
    """``LABEL=CELL[,CELL...]`` as a :class:`Row`."""
    label, sep, cells = spec.partition("=")
    if not sep or not label.strip() or not cells.strip():
        raise ValueError(f"{spec!r}: a row is LABEL=CELL[,CELL...]")
    return Row(label.strip(), [load_cell(c, metric) for c in cells.split(",") if c.strip()])


def _p(value: float) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.3g}"


def row_summary(row: Row, level: float = LEVEL) -> dict[str, Any]:
    """The pooled rate, each draw's rate, and the between-draw and between-world dispersion of ``row``."""
    lo, hi = poisson_interval(row.events, row.minutes, level)
    draws = []
    for d in row.draws:
        dlo, dhi = poisson_interval(d.events, d.minutes, level)
        worlds = dispersion_test(d.world_events, d.world_minutes).p if len(d.world_events) >= 2 else float("nan")
        draws.append({"path": d.path, "events": d.events, "minutes": d.minutes, "rate": d.rate, "ci": [dlo, dhi],
                      "worlds_dispersion_p": worlds})
    between = (dispersion_test([d.events for d in row.draws], [d.minutes for d in row.draws]).p
               if len(row.draws) >= 2 else float("nan"))
    distance = sum(d.distance_m for d in row.draws)
    return {"label": row.label, "events": row.events, "minutes": row.minutes, "rate": row.events / row.minutes,
            "ci": [lo, hi], "m_per_min": distance / row.minutes, "draws": draws, "draws_dispersion_p": between}


def _overdispersed(summary: dict[str, Any]) -> bool:
    ps = [summary["draws_dispersion_p"], *(d["worlds_dispersion_p"] for d in summary["draws"])]
    return any(not math.isnan(p) and p < DISPERSION_ALPHA for p in ps)


def compare(rows: list[Row], against: str | None = None, metric: str = "CR", level: float = LEVEL) -> dict[str, Any]:
    """Every row's pooled summary and its exact rate ratio against the row labelled ``against`` (default:
    the first)."""
    if not rows:
        raise ValueError("nothing to compare: give at least one LABEL=CELL row")
    labels = [r.label for r in rows]
    if len(set(labels)) != len(labels):
        raise ValueError(f"row labels repeat: {labels}")
    ref = labels[0] if against is None else against
    if ref not in labels:
        raise ValueError(f"--against {ref!r} is not a row; rows: {labels}")
    summaries = {r.label: row_summary(r, level) for r in rows}
    base = next(r for r in rows if r.label == ref)
    vs = []
    for r in rows:
        if r.label == ref:
            continue
        c = compare_rates(r.events, r.minutes, base.events, base.minutes, level)
        vs.append({"row": r.label, "against": ref, "ratio": c.ratio, "ci": [c.ratio_lo, c.ratio_hi],
                   "p_two_sided": min(1.0, 2 * min(c.p_lower, c.p_higher)),
                   "optimistic": _overdispersed(summaries[r.label]) or _overdispersed(summaries[ref])})
    return {"metric": metric, "level": level, "rows": list(summaries.values()), "against": vs}


def markdown(result: dict[str, Any]) -> str:
    """The comparison as two markdown tables and the warnings."""
    m = result["metric"]
    lines = [f"| row | draws | {m} pooled [95%] | events / min | per draw | m/min | draws differ (p) | worlds differ (p) |",
             "|---|---|---|---|---|---|---|---|"]
    for s in result["rows"]:
        per = " ".join(f"{d['rate']:.2f}" for d in s["draws"])
        worlds = " ".join(_p(d["worlds_dispersion_p"]) for d in s["draws"])
        lines.append(f"| {s['label']} | {len(s['draws'])} | {s['rate']:.2f} [{s['ci'][0]:.2f}, {s['ci'][1]:.2f}] | "
                     f"{s['events']} / {s['minutes']:.1f} | {per} | {s['m_per_min']:.1f} | "
                     f"{_p(s['draws_dispersion_p'])} | {worlds} |")
    if result["against"]:
        lines += ["", f"| row | against | {m} ratio [95%] | p (two-sided, exact) | |", "|---|---|---|---|---|"]
        for c in result["against"]:
            flag = "optimistic: counts overdispersed" if c["optimistic"] else ""
            lines.append(f"| {c['row']} | {c['against']} | {c['ratio']:.2f} [{c['ci'][0]:.2f}, {c['ci'][1]:.2f}] | "
                         f"{_p(c['p_two_sided'])} | {flag} |")
    if any(c["optimistic"] for c in result["against"]):
        lines += ["", f"A dispersion p below {DISPERSION_ALPHA} says a row's draws (or one draw's worlds) differ by "
                  "more than one Poisson rate allows: its pooled interval and the exact test understate the "
                  "spread; more draws, not more minutes of one draw, narrow it."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """``mammoth-compare LABEL=CELL[,CELL...] ...``: print (and with ``--json`` write) the comparison."""
    from mammoth.data.storage import atomic_write_json

    parser = argparse.ArgumentParser(prog="mammoth-compare", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("rows", nargs="+", metavar="LABEL=CELL[,CELL...]",
                        help="a row; several comma-separated cells are its draws, pooled")
    parser.add_argument("--metric", default="CR", choices=list(METRICS))
    parser.add_argument("--against", default=None, help="the reference row's label (default: the first row)")
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the comparison as JSON")
    args = parser.parse_args(argv)
    try:
        result = compare([parse_row(r, args.metric) for r in args.rows], args.against, args.metric)
    except (ValueError, FileNotFoundError) as e:
        parser.error(str(e))
    print(markdown(result))
    if args.json:
        atomic_write_json(Path(args.json), result)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
