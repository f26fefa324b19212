"""Claims verdicts on hand-made summaries, and the report: references, intervals, distance, sites, not-run rows."""

import json
import re

import pytest

from mammoth.evaluation.claims import evaluate_claims
from mammoth.evaluation.closed_loop import aggregate
from mammoth.evaluation.report import write_report
from mammoth.evaluation.stats import poisson_interval


def _summary(collisions: int, ub: int, minutes: float = 12.0, runs: int = 6, dist: float = 300.0,
             nav=None) -> dict:
    recs = []
    for i in range(runs):
        c = collisions // runs + (1 if i < collisions % runs else 0)
        u = ub // runs + (1 if i < ub % runs else 0)
        r = {"world_index": i, "safe_stops": 0, "steps": 240, "wall_s": 60.0,
             "metrics": {"autonomous_minutes": minutes / runs, "collisions": c, "UB": u, "distance_m": dist / runs,
                         "collision_sites": c, "UB_breakdown": {"rough_entry": u}}}
        if nav is not None:
            r["success"] = i < nav
        recs.append(r)
    return {**aggregate(recs), "minutes_per_world": minutes / runs, "commit": "abc123", "runs": runs}


def _write(root, table, exp, cond, summary):
    d = root / table / exp / cond
    d.mkdir(parents=True, exist_ok=True)
    (d / "summary.json").write_text(json.dumps(summary))


def _cells(low: int, high: int) -> dict:
    """Summaries where MAMMOTH has ``low`` events and every row it is compared with ``high`` (12 min each)."""
    s = {}
    for light in ("day", "night"):
        s[("table1", "mammoth", f"explore-{light}-all")] = _summary(low, low)
        s[("table1", "nomad", f"explore-{light}-all")] = _summary(high, high)
        s[("table1", "concat_fusion", f"explore-{light}-all")] = _summary(high, high)
        s[("table1", "mammoth_no_heuristic", f"explore-{light}-all")] = _summary(high, high)
        s[("table2", "mammoth", f"explore-{light}-missing_lidar")] = _summary(high, high)
    return s


def test_claims_hold_when_rates_separate():
    claims = {c["claim"]: c for c in evaluate_claims(_cells(2, 20))}
    assert all(c["verdict"] == "holds" for c in claims.values()), claims
    part = claims["a"]["parts"][0]
    assert part["a_events"] == 2 and part["b_events"] == 20 and part["p_claimed"] < 0.025
    assert part["a_ci"] == pytest.approx(list(poisson_interval(2, 12.0)))
    # (b) looks the all-sensor cell up in another table (Table I's MAMMOTH) when Table II has none
    assert claims["b"]["parts"][0]["b"] == ["table2", "mammoth", "explore-day-all"]


def test_claims_do_not_hold_when_reversed_and_are_undecided_when_close():
    claims = {c["claim"]: c for c in evaluate_claims(_cells(20, 2))}
    assert all(c["verdict"] == "does not hold" for c in claims.values())
    claims = {c["claim"]: c for c in evaluate_claims(_cells(6, 8))}
    assert all(c["verdict"] == "undecided" for c in claims.values())
    # one part holding and one undecided: the claim is undecided
    s = _cells(6, 8)
    s[("table1", "mammoth", "explore-day-all")] = _summary(1, 1)
    c = next(c for c in evaluate_claims(s) if c["claim"] == "c")
    assert [p["verdict"] for p in c["parts"]] == ["holds", "undecided"] and c["verdict"] == "undecided"


def test_claims_without_results_are_not_evaluated():
    claims = evaluate_claims({})
    assert all(c["verdict"] == "not evaluated" for c in claims)


def test_report_shows_references_intervals_distance_sites_and_rows_not_run(tmp_path):
    res = tmp_path / "results"
    for (t, e, c), s in _cells(2, 20).items():
        _write(res, t, e, c, s)
    _write(res, "table1", "mammoth", "nav-day-all", _summary(0, 0, nav=3))
    hits = _summary(4, 6)
    hits["collision_sites"] = 2  # two hits on each of two obstacles
    _write(res, "table1", "mammoth", "explore-day-all", hits)
    for ref, k in (("expert", 0), ("untrained", 30), ("straight", 40)):
        for light in ("day", "night"):
            _write(res, "references", ref, f"explore-{light}-all", _summary(k, k, dist=50.0 * (k + 1)))
    (res / "table4" / "ablation_pretrained").mkdir(parents=True)
    (res / "table4" / "ablation_pretrained" / "not_run.json").write_text(
        json.dumps({"reason": "no local pretrained EfficientNet-B0 weights at /x.pth"}))
    _write(res, "table4", "mammoth", "explore-day-all", _summary(4, 6))
    index = write_report(res, tmp_path / "runs", tmp_path / "report", scale="cpu")
    text = index.read_text()
    assert "CPU SCALE" in text and "6 held-out worlds x 2 autonomous min" in text and "`abc123`" in text
    t1 = text.split("## Table I")[1].split("## Table")[0]
    rows = {m.group(1): m.group(2) for m in re.finditer(r"^\| ([^|]+?) \| (.*) \|$", t1, re.M)}
    lo, hi = poisson_interval(4, 12.0)
    assert rows["mammoth"].startswith(f"{4 / 12:.2f} [{lo:.2f}, {hi:.2f}] (0.70)<br>4 at 2 sites")
    assert "50% [19%, 81%] 3/6 (33%)" in rows["mammoth"]  # Wilson interval of 3/6
    assert "| 25.0 |" in "| " + rows["mammoth"] + " |"  # 300 m in 12 min
    for label in ("*expert (privileged map, reference)*", "*untrained policy (reference)*",
                  "*straight-ahead (reference)*"):
        assert label in rows, rows.keys()
    assert "12.0 (6) / 12.0 (6)" in rows["*straight-ahead (reference)*"]
    reactive = "*reactive driver (LiDAR field of view only, reference)*"
    assert reactive not in rows  # an optional reference appears only where it was driven
    t4 = text.split("## Table IV")[1]
    assert "| ablation_pretrained | not run: no local pretrained EfficientNet-B0 weights at /x.pth |" in t4
    assert "*expert (privileged map, reference)*" in t4
    assert "## The paper's claims" in text and "**holds**" in text
    drive = text.split("## Does it drive?")[1].split("## ")[0]  # issue 12's bar, from the same cells
    assert "**mammoth**: the bar holds." in drive and "| SR >= 50% | nav-day-all | 3/6 |" in drive
    claims = json.loads((index.parent / "claims.json").read_text())
    assert {c["claim"] for c in claims} == {"a", "b", "c", "d"}
    assert (index.parent / "table1_bars.png").stat().st_size > 0
    for light in ("day", "night"):
        _write(res, "references", "reactive", f"explore-{light}-all", _summary(1, 1))
    text = write_report(res, tmp_path / "runs", tmp_path / "report", scale="cpu").read_text()
    assert reactive in text.split("## Table I")[1].split("## Table")[0]


def test_make_claims_evaluates_every_cell_the_claims_compare():
    from mammoth.evaluation.claims import CLAIMS, claims_specs

    made = {(t, e.replace("/", "_"), c.key) for t, spec in claims_specs().items() for e in spec.experiments
            for _, c in spec.conditions}
    for claim in CLAIMS:
        for part in claim.parts:
            for cell in (part.a, part.b):
                assert cell in made, (claim.key, cell)


def test_bundled_report_is_self_contained(tmp_path):
    res, runs = tmp_path / "results", tmp_path / "runs"
    _write(res, "table1", "mammoth", "explore-day-all", _summary(2, 3))
    (res / "table1" / "mammoth" / "explore-day-all" / "world000").mkdir()
    (res / "table1" / "mammoth" / "explore-day-all" / "world000" / "map.png").write_bytes(b"png")
    (res / "table1" / "mammoth" / "explore-day-all" / "world000" / "run.mp4").write_bytes(b"mp4")
    _write(res, "references", "straight", "explore-day-all", _summary(20, 20))
    (runs / "mammoth" / "checkpoints").mkdir(parents=True)
    (runs / "mammoth" / "checkpoints" / "last.ckpt").write_bytes(b"weights")
    (runs / "mammoth" / "metrics.json").write_text('{"val/cos_sim": 0.9}')
    index = write_report(res, runs, tmp_path / "report", scale="cpu", bundle=True)
    out = index.parent
    assert (out / "cells" / "table1" / "mammoth" / "explore-day-all" / "summary.json").is_file()
    assert (out / "cells" / "references" / "straight" / "explore-day-all" / "summary.json").is_file()
    assert (out / "runs" / "mammoth" / "metrics.json").is_file()
    assert (out / "cells" / "table1" / "mammoth" / "explore-day-all" / "world000" / "run.mp4").read_bytes() == b"mp4"
    assert not list(out.rglob("*.ckpt"))  # never checkpoints
    links = re.findall(r"\]\(([^)]+map\.png)\)", index.read_text())
    assert links and all((out / link).resolve().is_file() and ".." not in link for link in links)
