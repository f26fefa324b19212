"""mammoth-bar: issue 12's bar against the references (thresholds, intervals apart, distance, SR), the cells it
refuses to compare, and the CLI on a results tree."""

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mammoth.evaluation.bar import (
    FAILS,
    HOLDS,
    NOT_EVALUATED,
    BarSettings,
    check_bar,
    comparable,
    cr_check,
    main,
    overall,
)
from mammoth.evaluation.closed_loop import aggregate
from mammoth.evaluation.stats import poisson_interval


def _cell(collisions: int, dist_per_min: float = 50.0, minutes: float = 24.0, runs: int = 12, nav: int | None = None,
          worlds: int = 12) -> dict:
    recs = []
    for i in range(runs):
        c = collisions // runs + (1 if i < collisions % runs else 0)
        r = {"world_index": i, "safe_stops": 0, "steps": 240, "wall_s": 60.0,
             "metrics": {"autonomous_minutes": minutes / runs, "collisions": c, "UB": 0,
                         "distance_m": dist_per_min * minutes / runs, "collision_sites": c, "UB_breakdown": {}}}
        if nav is not None:
            r["success"] = i < nav
        recs.append(r)
    return {**aggregate(recs), "split": "test", "worlds": list(range(worlds)), "minutes_per_world": minutes / runs}


def _refs(untrained: int = 64, straight: int = 48, expert_m_per_min: float = 46.0, **kw) -> dict:
    out = {}
    for name, k, d in (("untrained", untrained, 52.0), ("straight", straight, 50.0), ("expert", 2, expert_m_per_min)):
        out[name] = {c: _cell(k, d, **kw) for c in ("explore-day-all", "explore-night-all")}
    out["expert"]["nav-day-all"] = _cell(0, expert_m_per_min, nav=12, **kw)
    return out


def _row(day: int, night: int, nav: int = 6, dist: float = 55.0) -> dict:
    return {"explore-day-all": _cell(day, dist), "explore-night-all": _cell(night, dist),
            "nav-day-all": _cell(3, dist, nav=nav)}


def test_a_row_far_below_every_reference_holds():
    checks = check_bar(_row(10, 12), _refs())
    assert len(checks) == 7 and all(c.verdict == HOLDS for c in checks), checks
    assert overall(checks) == HOLDS
    sr = checks[-1]
    assert sr.cell == "nav-day-all" and sr.row == "6/12" and sr.reference == "expert 12/12" and "50%" in sr.reason


def test_ratio_alone_is_not_enough_the_intervals_must_be_apart():
    # 2 collisions in 24 min against straight's 6: a third of it, but 6 events give a wide interval
    ok_ratio = cr_check(_cell(2), _cell(6), 1 / 2)
    assert ok_ratio[0] == FAILS and "<= 1/2" in ok_ratio[1] and ">= lower bound" in ok_ratio[1]
    lo, _ = poisson_interval(6, 24.0)
    assert f"{lo:.2f}" in ok_ratio[1]
    # apart but above the ratio: 20 against 48 is 0.42 of it, not a third
    verdict, reason = cr_check(_cell(20), _cell(48), 1 / 3)
    assert verdict == FAILS and "> 1/3" in reason


def test_each_criterion_can_fail_on_its_own():
    by = {(c.criterion.split()[2], c.cell): c.verdict for c in check_bar(_row(10, 30), _refs())}
    assert by[("1/3", "explore-night-all")] == FAILS and by[("1/3", "explore-day-all")] == HOLDS
    crawl = check_bar(_row(10, 12, dist=20.0), _refs())
    assert [c.verdict for c in crawl if c.criterion.startswith("m/min")] == [FAILS, FAILS]
    assert overall(crawl) == FAILS
    lost = check_bar(_row(10, 12, nav=5), _refs())
    assert lost[-1].verdict == FAILS and "5/12" in lost[-1].reason and overall(lost) == FAILS


def test_missing_or_incomparable_cells_are_not_evaluated():
    row = _row(10, 12)
    del row["explore-night-all"], row["nav-day-all"]
    checks = check_bar(row, {"untrained": _refs()["untrained"]})
    assert {c.verdict for c in checks if c.cell == "explore-night-all"} == {NOT_EVALUATED}
    assert [c.verdict for c in checks if c.criterion.startswith("CR <= 1/3")] == [HOLDS, NOT_EVALUATED]
    assert overall(checks) == NOT_EVALUATED
    six_worlds = _refs(worlds=6)
    checks = check_bar(_row(10, 12), six_worlds)
    assert all(c.verdict == NOT_EVALUATED for c in checks[:-1]) and "worlds" in checks[0].reason
    assert overall(checks) == NOT_EVALUATED


@pytest.mark.parametrize("bad", [{"untrained_ratio": 0.0}, {"min_sr": 1.5}, {"straight_ratio": -0.1}])
def test_settings_outside_0_1_are_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        BarSettings(**bad)


@given(row=st.integers(0, 80), ref=st.integers(0, 80), ratio=st.sampled_from([1 / 3, 1 / 2, 1.0]))
def test_cr_check_holds_exactly_when_below_and_apart(row, ref, ratio):
    a, b = _cell(row), _cell(ref)
    want = row / 24.0 <= ratio * ref / 24.0 + 1e-12 and a["CR_ci"][1] < b["CR_ci"][0]
    assert (cr_check(a, b, ratio)[0] == HOLDS) == want


def test_cli_reads_a_results_tree_and_writes_json(tmp_path, capsys):
    def write(folder, cells):
        for cond, s in cells.items():
            (folder / cond).mkdir(parents=True)
            (folder / cond / "summary.json").write_text(json.dumps(s))

    write(tmp_path / "row", _row(10, 30))
    for name, cells in _refs(straight=64).items():  # night's 30 passes the straight half, not the untrained third
        write(tmp_path / "refs" / name, cells)
    out = tmp_path / "bar.json"
    main([str(tmp_path / "row"), "--references", str(tmp_path / "refs"), "--label", "recipe", "--json", str(out)])
    text = capsys.readouterr().out
    assert "**recipe**: the bar does not hold." in text and "| CR <= 1/3 untrained, apart | explore-night-all |" in text
    saved = json.loads(out.read_text())
    assert saved["overall"] == FAILS and len(saved["checks"]) == 7 and saved["settings"]["min_sr"] == 0.5
    main([str(tmp_path / "row"), "--references", str(tmp_path / "refs"), "--untrained-ratio", "0.5"])
    assert "**row**: the bar holds." in capsys.readouterr().out
    (tmp_path / "row" / "explore-day-all" / "summary.json").write_text("{broken")
    with pytest.raises(ValueError, match="explore-day-all/summary.json: not a readable"):
        main([str(tmp_path / "row"), "--references", str(tmp_path / "refs")])
    with pytest.raises(FileNotFoundError, match="nowhere"):
        main([str(tmp_path / "nowhere"), "--references", str(tmp_path / "refs")])
    with pytest.raises(SystemExit, match="no-refs: no such references folder"):
        main([str(tmp_path / "row"), "--references", str(tmp_path / "no-refs")])


def test_comparable_names_what_differs_and_takes_unknown_run_lengths_as_equal():
    a, b = _cell(10), _cell(10)
    assert comparable(a, b) == ""
    assert comparable(a, {**b, "split": "val"}) == "split test vs val"
    nan = float("nan")
    assert comparable({**a, "minutes_per_world": nan}, {**b, "minutes_per_world": nan}) == ""
    assert "minutes_per_world" in comparable({**a, "minutes_per_world": nan}, b)
