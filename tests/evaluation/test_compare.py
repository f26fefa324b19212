"""mammoth-compare: rows pooled over draws, the dispersion tests that say when pooling is optimistic, and the
exact rate ratio against a reference row, from real closed-loop summary.json cells."""

import json
import math

import numpy as np
import pytest

from mammoth.evaluation.compare import compare, load_cell, main, parse_row
from mammoth.evaluation.stats import dispersion_test, poisson_interval


def test_dispersion_test_known_values():
    d = dispersion_test([0, 20], [1.0, 1.0])  # 10 expected in each: (10^2 / 10) * 2
    assert d.chi2 == pytest.approx(20.0) and d.df == 1 and d.p == pytest.approx(7.744e-6, rel=1e-3)
    same = dispersion_test([5, 10], [1.0, 2.0])  # one rate exactly
    assert same.chi2 == pytest.approx(0.0) and same.p == pytest.approx(1.0)
    assert dispersion_test([0, 0, 0], [1, 2, 3]).p == 1.0
    for bad in (([1], [1.0]), ([1, 2], [1.0]), ([1, 2], [1.0, 0.0]), ([-1, 2], [1.0, 1.0])):
        with pytest.raises(ValueError):
            dispersion_test(*bad)


def test_dispersion_test_is_calibrated_under_one_rate():
    """Under one Poisson rate the p-value is about uniform: about 5% of draws fall below 0.05."""
    rng = np.random.default_rng(0)
    minutes = [2.0, 2.0, 1.5, 2.0, 1.0, 2.0]
    ps = [dispersion_test(list(rng.poisson(2.0 * np.array(minutes))), minutes).p for _ in range(2000)]
    assert 0.03 < np.mean(np.array(ps) < 0.05) < 0.07


def _cell(folder, collisions, minutes, worlds):
    folder.mkdir(parents=True)
    per_world = [{"world": i, "minutes": m, "collisions": k, "UB": 0, "distance_m": 50.0 * m}
                 for i, (k, m) in enumerate(worlds)]
    (folder / "summary.json").write_text(json.dumps({
        "collisions": collisions, "ub_events": 0, "autonomous_minutes": minutes,
        "distance_m": 50.0 * minutes, "per_world": per_world}))
    return folder


def test_rows_pool_their_draws_and_flag_overdispersion(tmp_path, capsys):
    even = [(4, 2.0)] * 6
    a = _cell(tmp_path / "a", 24, 12.0, even)
    b = _cell(tmp_path / "b", 24, 12.0, even)
    good = _cell(tmp_path / "good", 2, 12.0, [(0, 2.0)] * 4 + [(1, 2.0)] * 2)
    bad = _cell(tmp_path / "bad", 20, 12.0, [(20, 2.0)] + [(0, 2.0)] * 5)  # one world holds every collision
    result = compare([parse_row(f"straight={a},{b}", "CR"), parse_row(f"draws={good},{bad}", "CR")])
    straight, draws = result["rows"]
    assert straight["events"] == 48 and straight["minutes"] == 24.0 and straight["rate"] == 2.0
    assert straight["ci"] == list(poisson_interval(48, 24.0)) and straight["m_per_min"] == 50.0
    assert straight["draws_dispersion_p"] == pytest.approx(1.0)
    assert draws["draws_dispersion_p"] < 1e-3  # 2 against 20 collisions in the same minutes
    assert draws["draws"][1]["worlds_dispersion_p"] < 1e-6 and draws["draws"][0]["worlds_dispersion_p"] > 0.05
    vs = result["against"][0]
    assert vs["row"] == "draws" and vs["against"] == "straight" and vs["optimistic"]
    assert vs["ratio"] == pytest.approx(22 / 48) and vs["ci"][0] < vs["ratio"] < vs["ci"][1] < 1.0
    out = tmp_path / "cmp.json"
    main([f"straight={a},{b}", f"draws={good},{bad}", "--json", str(out)])
    text = capsys.readouterr().out
    assert "optimistic: counts overdispersed" in text and "| straight | 2 | 2.00" in text
    assert json.loads(out.read_text())["against"][0]["row"] == "draws"
    main([f"one={good}", f"two={bad}", "--against", "two", "--metric", "UB"])
    assert "| one | two |" in capsys.readouterr().out


def test_a_single_draw_has_no_between_draw_test(tmp_path):
    row = compare([parse_row(f"x={_cell(tmp_path / 'x', 3, 6.0, [(3, 6.0)])}", "CR")])["rows"][0]
    assert math.isnan(row["draws_dispersion_p"]) and math.isnan(row["draws"][0]["worlds_dispersion_p"])


def test_bad_input_is_refused_by_name(tmp_path, capsys):
    (tmp_path / "notjson").mkdir()
    (tmp_path / "notjson" / "summary.json").write_text("{")
    (tmp_path / "other.json").write_text(json.dumps({"CR": 1.0}))
    cell = _cell(tmp_path / "ok", 1, 2.0, [(1, 2.0)])
    with pytest.raises(FileNotFoundError, match="nowhere"):
        load_cell(tmp_path / "nowhere", "CR")
    with pytest.raises(ValueError, match="not JSON"):
        load_cell(tmp_path / "notjson", "CR")
    with pytest.raises(ValueError, match="no collisions, autonomous_minutes"):
        load_cell(tmp_path / "other.json", "CR")
    with pytest.raises(ValueError, match="metric"):
        load_cell(cell, "SR")
    with pytest.raises(ValueError, match="LABEL=CELL"):
        parse_row(str(cell), "CR")
    with pytest.raises(ValueError, match="repeat"):
        compare([parse_row(f"x={cell}", "CR"), parse_row(f"x={cell}", "CR")])
    with pytest.raises(ValueError, match="not a row"):
        compare([parse_row(f"x={cell}", "CR")], against="y")
    with pytest.raises(SystemExit):
        main([f"x={tmp_path / 'nowhere'}"])
    assert "nowhere" in capsys.readouterr().err
