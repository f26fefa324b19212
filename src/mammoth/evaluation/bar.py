"""``mammoth-bar``: does a learned row drive? Issue 12's bar, read against the references on the same worlds.

A closed-loop row means something only beside "knows nothing" (the untrained policy of the same
architecture), "never turns" (the straight-ahead driver) and "knows the map" (the privileged expert). The bar,
for each lighting of the exploration cells:

1. CR at most ``untrained_ratio`` (a third) of the untrained policy's, the row's upper 95% bound below the
   untrained policy's lower bound;
2. CR at most ``straight_ratio`` (a half) of the straight driver's, the intervals apart in the same way;
3. distance per minute at least ``distance_ratio`` (a half) of the expert's, so that a policy that crawls or
   circles cannot pass as safe;

and on the visual-goal navigation cell, 4. the goal reached in at least ``min_sr`` (a half) of the runs.

    mammoth-bar results/cpu/table1/mammoth --references results/cpu/references [--json bar.json]

The row folder holds one folder per condition (``explore-day-all/summary.json`` ...), the references folder one
per reference driver (``untrained/explore-day-all/summary.json`` ...). A reference driven on other worlds,
another split or another run length than the row is not compared (the check says what differs): such a
comparison would measure the worlds, not the policy. The report (:mod:`mammoth.evaluation.report`) gives this section for Table I's rows.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

from mammoth.evaluation.stats import FAILS, HOLDS
from mammoth.training.callbacks import atomic_write_text

#: the verdict of a check whose cells were not driven or are not comparable
NOT_EVALUATED = "not evaluated"
#: the exploration cells the bar reads, by lighting, and the navigation cell
EXPLORE_CELLS = ("explore-day-all", "explore-night-all")
NAV_CELL = "nav-day-all"
#: what a cell must share with the cells it is compared with
SAME_FIELDS = ("split", "worlds", "minutes_per_world")


@dataclass(frozen=True)
class BarSettings:
    """The bar's thresholds (issue 12, "Done when"); the defaults are the issue's."""

    untrained_ratio: float = 1 / 3
    straight_ratio: float = 1 / 2
    distance_ratio: float = 1 / 2
    min_sr: float = 1 / 2

    def __post_init__(self) -> None:
        for name in ("untrained_ratio", "straight_ratio", "distance_ratio", "min_sr"):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0:
                raise ValueError(f"bar setting {name}={value}: must lie in (0, 1]")


@dataclass
class Check:
    """One criterion of the bar on one cell."""

    criterion: str
    cell: str
    row: str
    reference: str
    verdict: str
    reason: str


def _frac(x: float) -> str:
    return str(Fraction(x).limit_denominator(12))


def _cr(s: Mapping[str, Any]) -> str:
    lo, hi = s["CR_ci"]
    return f"{s['CR']:.2f} [{lo:.2f}, {hi:.2f}]"


def _same(x: Any, y: Any) -> bool:
    # a run length the summary could not record is NaN in both cells: the same unknown, not a difference
    both_nan = isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y)
    return both_nan or x == y


def comparable(a: Mapping[str, Any], b: Mapping[str, Any]) -> str:
    """Empty if the two cells drove the same worlds, split and run length, else what differs."""
    diffs = [f"{k} {a.get(k)} vs {b.get(k)}" for k in SAME_FIELDS if k in a and k in b and not _same(a[k], b[k])]
    return "; ".join(diffs)


def cr_check(row: Mapping[str, Any], ref: Mapping[str, Any], ratio: float) -> tuple[str, str]:
    """``(verdict, reason)`` of "CR at most ``ratio`` of the reference's, the intervals apart"."""
    limit = ratio * float(ref["CR"])
    below = float(row["CR"]) <= limit
    apart = float(row["CR_ci"][1]) < float(ref["CR_ci"][0])
    reason = (f"CR {float(row['CR']):.2f} {'<=' if below else '>'} {_frac(ratio)} x {float(ref['CR']):.2f} = "
              f"{limit:.2f}; upper bound {float(row['CR_ci'][1]):.2f} {'<' if apart else '>='} "
              f"lower bound {float(ref['CR_ci'][0]):.2f}")
    return (HOLDS if below and apart else FAILS), reason


def distance_check(row: Mapping[str, Any], expert: Mapping[str, Any], ratio: float) -> tuple[str, str]:
    """``(verdict, reason)`` of "distance per minute at least ``ratio`` of the expert's"."""
    have = float(expert["distance_per_minute"])
    need, got = ratio * have, float(row["distance_per_minute"])
    ok = got >= need
    return (HOLDS if ok else FAILS), f"{got:.1f} m/min {'>=' if ok else '<'} {_frac(ratio)} x {have:.1f} = {need:.1f}"


def sr_check(row: Mapping[str, Any], min_sr: float) -> tuple[str, str]:
    """``(verdict, reason)`` of "the goal reached in at least ``min_sr`` of the navigation runs"."""
    ok = float(row["SR"]) >= min_sr
    lo, hi = row.get("SR_ci") or (float("nan"), float("nan"))
    runs = row.get("nav_runs", row.get("runs"))
    return (HOLDS if ok else FAILS), (f"SR {row.get('nav_successes', '?')}/{runs} = {float(row['SR']):.0%} "
                                      f"[{lo:.0%}, {hi:.0%}] {'>=' if ok else '<'} {float(min_sr):.0%}")


def check_bar(cells: Mapping[str, Mapping[str, Any]], references: Mapping[str, Mapping[str, Mapping[str, Any]]],
              settings: BarSettings | None = None) -> list[Check]:
    """The bar's checks for one row: ``cells`` maps a condition key to its ``summary.json``, ``references``
    a reference name (``untrained``, ``straight``, ``expert``) to its cells. A missing cell gives a check
    "not evaluated", and so do cells of different worlds, splits or run lengths (the reason names them)."""
    settings = settings or BarSettings()
    checks = []
    plan = [(cell, "untrained", f"CR <= {_frac(settings.untrained_ratio)} untrained, apart",
             lambda r, x: cr_check(r, x, settings.untrained_ratio)) for cell in EXPLORE_CELLS]
    plan += [(cell, "straight", f"CR <= {_frac(settings.straight_ratio)} straight, apart",
              lambda r, x: cr_check(r, x, settings.straight_ratio)) for cell in EXPLORE_CELLS]
    plan += [(cell, "expert", f"m/min >= {_frac(settings.distance_ratio)} expert",
              lambda r, x: distance_check(r, x, settings.distance_ratio)) for cell in EXPLORE_CELLS]
    for cell, ref_name, criterion, judge in plan:
        row, ref = cells.get(cell), references.get(ref_name, {}).get(cell)
        if row is None or ref is None:
            missing = "the row's cell" if row is None else f"the {ref_name} reference's cell"
            checks.append(Check(criterion, cell, "-", "-", NOT_EVALUATED, f"{missing} {cell} was not driven"))
            continue
        differs = comparable(row, ref)
        if differs:
            checks.append(Check(criterion, cell, "-", "-", NOT_EVALUATED,
                                f"the row and the {ref_name} reference drove different cells ({differs})"))
            continue
        verdict, reason = judge(row, ref)
        shown = ((_cr(row), _cr(ref)) if ref_name != "expert" else
                 (f"{float(row['distance_per_minute']):.1f} m/min", f"{float(ref['distance_per_minute']):.1f} m/min"))
        checks.append(Check(criterion, cell, *shown, verdict, reason))
    nav = cells.get(NAV_CELL)
    criterion = f"SR >= {float(settings.min_sr):.0%}"
    if nav is None or "SR" not in nav:
        checks.append(Check(criterion, NAV_CELL, "-", "-", NOT_EVALUATED, f"the row's cell {NAV_CELL} was not driven"))
    else:
        expert = references.get("expert", {}).get(NAV_CELL)
        verdict, reason = sr_check(nav, settings.min_sr)
        shown = f"{nav.get('nav_successes', '?')}/{nav.get('nav_runs', nav.get('runs'))}"
        ref_shown = "-" if expert is None else f"expert {expert.get('nav_successes', '?')}/{expert.get('nav_runs')}"
        checks.append(Check(criterion, NAV_CELL, shown, ref_shown, verdict, reason))
    return checks


def overall(checks: list[Check]) -> str:
    """The bar as a whole: holds only if every check holds; does not hold if any check fails."""
    verdicts = {c.verdict for c in checks}
    if FAILS in verdicts:
        return FAILS
    return HOLDS if verdicts == {HOLDS} else NOT_EVALUATED


def bar_lines(label: str, checks: list[Check]) -> list[str]:
    """Markdown: the row's overall verdict and a table of its checks."""
    lines = [f"**{label}**: the bar {overall(checks)}.", "",
             "| criterion | cell | row | reference | verdict | why |", "|---|---|---|---|---|---|"]
    lines += [f"| {c.criterion} | {c.cell} | {c.row} | {c.reference} | {c.verdict} | {c.reason} |" for c in checks]
    return lines + [""]


def load_cells(folder: Path) -> dict[str, dict[str, Any]]:
    """``condition key -> summary`` of every ``<folder>/<condition>/summary.json``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such results folder")
    out = {}
    for f in sorted(folder.glob("*/summary.json")):
        try:
            out[f.parent.name] = json.loads(f.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{f}: not a readable summary.json ({e})") from e
    return out


def bar_section(summaries: Mapping[tuple[str, str, str], Mapping[str, Any]], table: str = "table1",
                settings: BarSettings | None = None) -> list[str]:
    """Markdown "does it drive?" section for every row of ``table`` in the report's summaries
    (``(table, experiment, condition) -> summary``), against the references; empty without any."""
    from mammoth.evaluation.tables import REFERENCE_DIR  # here: tables imports the simulator and torch

    refs: dict[str, dict[str, Any]] = {}
    rows: dict[str, dict[str, Any]] = {}
    for (t, exp, cond), s in summaries.items():
        if t == REFERENCE_DIR:
            refs.setdefault(exp, {})[cond] = s
        elif t == table:
            rows.setdefault(exp, {})[cond] = s
    if not rows or not refs:
        return []
    s = settings or BarSettings()
    lines = ["## Does it drive? (issue 12's bar against the references)", "",
             f"Per lighting: CR at most {_frac(s.untrained_ratio)} of the untrained policy's and at most "
             f"{_frac(s.straight_ratio)} of the straight driver's, each with the row's upper 95% bound below the "
             f"reference's lower bound; at least {_frac(s.distance_ratio)} of the expert's distance per minute; "
             f"and a navigation SR of at least {s.min_sr:.0%}. `mammoth-bar` prints the same for any row.", ""]
    for exp in sorted(rows):
        lines += bar_lines(exp, check_bar(rows[exp], refs, s))
    return lines


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``mammoth-bar``."""
    p = argparse.ArgumentParser(prog="mammoth-bar", description=__doc__.split("\n\n")[0])
    p.add_argument("row", type=Path, help="the row's results folder (one folder per condition)")
    p.add_argument("--references", type=Path, required=True,
                   help="folder of the reference drivers' results (untrained/, straight/, expert/)")
    p.add_argument("--label", default=None, help="the row's name in the output (default: the folder's name)")
    defaults = BarSettings()
    for name in ("untrained_ratio", "straight_ratio", "distance_ratio", "min_sr"):
        p.add_argument(f"--{name.replace('_', '-')}", type=float, default=getattr(defaults, name))
    p.add_argument("--json", type=Path, default=None, help="also write the checks here")
    args = p.parse_args(argv)
    settings = BarSettings(args.untrained_ratio, args.straight_ratio, args.distance_ratio, args.min_sr)
    if not args.references.is_dir():
        raise SystemExit(f"{args.references}: no such references folder")
    refs = {d.name: load_cells(d) for d in sorted(args.references.iterdir()) if d.is_dir()}
    cells = load_cells(args.row)
    if not cells:
        raise SystemExit(f"{args.row}: no <condition>/summary.json below it")
    checks = check_bar(cells, refs, settings)
    print("\n".join(bar_lines(args.label or args.row.name, checks)))
    if args.json is not None:
        atomic_write_text(args.json, json.dumps({"row": str(args.row), "references": str(args.references),
                                                 "settings": asdict(settings), "overall": overall(checks),
                                                 "checks": [asdict(c) for c in checks]}, indent=1))


if __name__ == "__main__":
    main()
