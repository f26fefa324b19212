"""The paper's central claims, checked on closed-loop results (``make claims SCALE=cpu``).

    python -m mammoth.evaluation.claims --scale cpu

Trains what the claims need (reusing finished runs: mammoth, nomad, concat_fusion, mammoth_no_heuristic),
evaluates the conditions they compare (plus the references), and writes the report with a claims section:

(a) MAMMOTH's night CR is lower than NoMaD's (RGB only; at night it is evaluated like every other row);
(b) MAMMOTH with LiDAR missing has a higher CR than with all sensors (day, night);
(c) MAMMOTH has a lower CR than concat fusion (day, night);
(d) the heuristic lowers UB: MAMMOTH's UB is lower than MAMMOTH without heuristic's (day, night).

Each comparison is the exact conditional test of two Poisson rates (:func:`mammoth.evaluation.stats.compare_rates`)
at the two-sided 95% level: it *holds* if the claimed direction is significant, *does not hold* if the
opposite direction is, and is *undecided* otherwise. A claim with day and night parts holds if every part
holds, does not hold if any part does not, and is undecided otherwise. Seven comparisons are made with no
multiplicity correction (each is reported with its own p-value). The rule is fixed here, before any result.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mammoth.evaluation.stats import FAILS, HOLDS, UNDECIDED, compare_rates, poisson_interval, rate_verdict

log = logging.getLogger(__name__)

#: the comparison and verdict rule, as the report states it
VERDICT_RULE = ("Each part compares two Poisson rates with the exact conditional (binomial) test at the two-sided "
                "95% level: it *holds* if the claimed direction is significant (one-sided p < 0.025), *does not "
                "hold* if the opposite direction is, and is *undecided* otherwise. A claim holds if every part "
                "holds, does not hold if any part does not, else it is undecided. Seven comparisons, no "
                "multiplicity correction; the rule was fixed before any result.")

Cell = tuple[str, str, str]  # (table, experiment, condition key)


@dataclass(frozen=True)
class Comparison:
    """One part of a claim: ``metric`` of cell ``a`` is ``direction`` ("lower"/"higher") than of cell ``b``."""

    part: str
    metric: str       # CR or UB
    a: Cell
    b: Cell
    direction: str


@dataclass(frozen=True)
class Claim:
    key: str
    text: str
    parts: tuple[Comparison, ...]


def _dn(metric: str, a: tuple[str, str, str], b: tuple[str, str, str], direction: str) -> tuple[Comparison, ...]:
    """Day and night parts; ``a``/``b`` hold ``{}`` where the lighting goes in the condition key."""
    return tuple(Comparison(light, metric, (a[0], a[1], a[2].format(light)), (b[0], b[1], b[2].format(light)),
                            direction) for light in ("day", "night"))


CLAIMS: tuple[Claim, ...] = (
    Claim("a", "MAMMOTH's night CR is lower than NoMaD's (RGB only)",
          (Comparison("night", "CR", ("table1", "mammoth", "explore-night-all"),
                      ("table1", "nomad", "explore-night-all"), "lower"),)),
    Claim("b", "MAMMOTH with LiDAR missing has a higher CR than with all sensors",
          _dn("CR", ("table2", "mammoth", "explore-{}-missing_lidar"), ("table2", "mammoth", "explore-{}-all"),
              "higher")),
    Claim("c", "MAMMOTH beats concat fusion on CR",
          _dn("CR", ("table1", "mammoth", "explore-{}-all"), ("table1", "concat_fusion", "explore-{}-all"), "lower")),
    Claim("d", "the heuristic lowers UB (MAMMOTH vs MAMMOTH w/o heuristic)",
          _dn("UB", ("table1", "mammoth", "explore-{}-all"), ("table1", "mammoth_no_heuristic", "explore-{}-all"),
              "lower")),
)


def _events(summary: Mapping[str, Any], metric: str) -> int:
    return int(summary["collisions"] if metric == "CR" else summary["ub_events"])


def _find(summaries: Mapping[Cell, Mapping[str, Any]], cell: Cell) -> Mapping[str, Any] | None:
    """The summary of ``cell``; the same experiment and condition from another table if that one is missing."""
    if cell in summaries:
        return summaries[cell]
    for (_t, e, c), s in sorted(summaries.items()):
        if e == cell[1] and c == cell[2]:
            return s
    return None


def evaluate_claims(summaries: Mapping[Cell, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Every claim with its parts' figures and verdicts (parts without both cells are ``not evaluated``)."""
    out = []
    for claim in CLAIMS:
        parts = []
        for cmp in claim.parts:
            sa, sb = _find(summaries, cmp.a), _find(summaries, cmp.b)
            row: dict[str, Any] = {"part": cmp.part, "metric": cmp.metric, "a": list(cmp.a), "b": list(cmp.b),
                                   "direction": cmp.direction}
            if sa is None or sb is None or not sa["autonomous_minutes"] or not sb["autonomous_minutes"]:
                row["verdict"] = "not evaluated"
                row["missing"] = [list(c) for c, s in ((cmp.a, sa), (cmp.b, sb)) if s is None]
                parts.append(row)
                continue
            ka, ta = _events(sa, cmp.metric), float(sa["autonomous_minutes"])
            kb, tb = _events(sb, cmp.metric), float(sb["autonomous_minutes"])
            res = compare_rates(ka, ta, kb, tb)
            row.update({"a_events": ka, "a_minutes": ta, "a_rate": ka / ta, "a_ci": list(poisson_interval(ka, ta)),
                        "a_runs": int(sa["runs"]), "b_events": kb, "b_minutes": tb, "b_rate": kb / tb,
                        "b_ci": list(poisson_interval(kb, tb)), "b_runs": int(sb["runs"]),
                        "ratio": res.ratio, "ratio_ci": [res.ratio_lo, res.ratio_hi],
                        "p_claimed": res.p_lower if cmp.direction == "lower" else res.p_higher,
                        "p_opposite": res.p_higher if cmp.direction == "lower" else res.p_lower,
                        "verdict": rate_verdict(res, cmp.direction)})
            parts.append(row)
        verdicts = [p["verdict"] for p in parts]
        if "not evaluated" in verdicts:
            overall = "not evaluated"
        elif all(v == HOLDS for v in verdicts):
            overall = HOLDS
        elif FAILS in verdicts:
            overall = FAILS
        else:
            overall = UNDECIDED
        out.append({"claim": claim.key, "text": claim.text, "verdict": overall, "parts": parts})
    return out


def claims_specs() -> dict[str, Any]:
    """The training runs and conditions the claims need, as table subsets (table name -> TableSpec)."""
    from mammoth.evaluation.closed_loop import Condition
    from mammoth.evaluation.tables import TableSpec

    explore = [("", Condition(night=n)) for n in (False, True)]
    lidar = [("lidar", Condition(night=n, missing=["lidar"])) for n in (False, True)]
    none = [("none", Condition(night=n)) for n in (False, True)]
    return {"table1": TableSpec(["nomad", "concat_fusion", "mammoth_no_heuristic", "mammoth"], explore),
            "table2": TableSpec(["mammoth"], [*lidar, *none])}


def run_claims(root: Path, scale: str, train_overrides: list[str] | None = None,
               eval_overrides: dict | None = None) -> Path:
    """Train and evaluate what the claims need, then write the report (with its claims section)."""
    from mammoth.evaluation.tables import run_table

    report = None
    for table, spec in claims_specs().items():
        report = run_table(table, root, scale, train_overrides, eval_overrides, spec=spec)
    assert report is not None
    return report


def main(argv: list[str] | None = None) -> None:
    from mammoth.evaluation.tables import add_run_arguments, eval_overrides

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(p, "cpu")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    report = run_claims(a.root.resolve(), a.scale, a.train_override, eval_overrides(a.eval))
    claims = json.loads((report.parent / "claims.json").read_text())
    for c in claims:
        print(f"({c['claim']}) {c['text']}: {c['verdict']}")
    print(f"report: {report}")


if __name__ == "__main__":
    main()
