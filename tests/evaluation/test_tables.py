"""A miniature `make table2`: train (tiny, synthetic), drive every condition in the simulator, report."""

import json
import re

import pytest

from framework.helpers import small_model_overrides
from mammoth.evaluation.closed_loop import Condition, aggregate
from mammoth.evaluation.tables import TableSpec, extra_rankings, run_table, table_rows, table_specs


def test_table_specs_cover_the_papers_rows():
    specs = table_specs()
    assert len(specs["table1"].experiments) == 8 and len(specs["table4"].experiments) == 8
    t2 = {label for label, _ in specs["table2"].conditions}
    assert t2 == {"rgb", "thermal", "lidar", "velocity", "none"}
    t3 = {label: c.missing for label, c in specs["table3"].conditions if not c.night}
    assert t3["rgb"] == ["lidar", "thermal", "velocity"] and t3["all"] == []


def test_rows_pick_a_tables_experiments_in_its_order():
    spec = table_rows("table1", ["mammoth", "nomad"])
    assert spec.experiments == ["nomad", "mammoth"] and spec.conditions == table_specs()["table1"].conditions
    assert table_rows("table1", None).experiments == table_specs()["table1"].experiments
    with pytest.raises(SystemExit, match="not a row of table2.*mammoth"):
        table_rows("table2", ["nomad"])


def test_condition_validation_and_keys():
    assert Condition(missing=["rgb", "lidar"], night=True).key == "explore-night-missing_lidar+rgb"
    with pytest.raises(ValueError, match="sonar"):
        Condition(missing=["sonar"])
    with pytest.raises(ValueError, match="task"):
        Condition(task="fly")


def test_aggregate_pools_minutes():
    recs = [{"metrics": {"autonomous_minutes": 1.0, "collisions": 1, "UB": 2}, "safe_stops": 0, "steps": 4},
            {"metrics": {"autonomous_minutes": 3.0, "collisions": 1, "UB": 0}, "safe_stops": 1, "steps": 4,
             "success": True}]
    a = aggregate(recs)
    assert a["CR"] == 0.5 and a["UB"] == 0.5 and a["SR"] == 1.0
    assert "goal_approach_m_mean" not in a  # runs before the measure existed carry none
    nav = [{**recs[1], "success": ok, "goal_approach_m": m} for ok, m in ((True, 0.8), (False, 5.2))]
    assert aggregate(nav)["goal_approach_m_mean"] == pytest.approx(3.0)  # a mean over the nav runs


#: a two-step training of the small model and one short world per condition: the tables' code path in minutes
MINI_TRAIN = ["data=synthetic", "data.batch_size=2", "data.points_per_scan=32", "trainer.max_steps=2",
              "trainer.limit_val_batches=1", "logger=none", "callbacks.lr_monitor=null", *small_model_overrides()]
MINI_EVAL = {"worlds": 1, "minutes": 0.05, "strip_frames": 2, "wandb": False,
             "sim_overrides": {"env.lidar_points": 1000, "sensors.rgb.width": 64, "sensors.rgb.height": 48,
                               "sensors.thermal.width": 64, "sensors.thermal.height": 48}}


@pytest.mark.slow
def test_miniature_table2_end_to_end(tmp_path):
    train, ev = MINI_TRAIN, MINI_EVAL
    index = run_table("table2", tmp_path, "smoke", train, ev)
    text = index.read_text()
    assert "SMOKE SCALE" in text
    rows = {m.group(1): m.group(2) for m in re.finditer(r"^\| (rgb|thermal|lidar|velocity|none) \| (.*) \|$", text, re.M)}
    assert set(rows) == {"rgb", "thermal", "lidar", "velocity", "none"}
    # every cell is computed from the run summaries: check one against its summary.json
    s = json.loads((tmp_path / "results/smoke/table2/mammoth/explore-night-missing_lidar/summary.json").read_text())
    lo, hi = s["CR_ci"]
    assert rows["lidar"].split(" | ")[3].startswith(f"{s['CR']:.2f} [{lo:.2f}, {hi:.2f}] (0.90)")
    # the references drove the same worlds and all-sensor conditions, and appear in the table
    for ref in ("expert", "untrained", "straight"):
        assert (tmp_path / f"results/smoke/references/{ref}/explore-night-all/summary.json").is_file()
    assert "*straight-ahead (reference)*" in text
    # Table II's all-sensor row reused nothing but its own runs here (no other table), and was driven
    assert (tmp_path / "results/smoke/table2/mammoth/explore-day-all/world000/run.json").is_file()
    assert (index.parent / "table2_bars.png").stat().st_size > 0
    # a rerun reuses the trained model and every finished run
    before = (tmp_path / "runs/smoke/mammoth/metrics.json").stat().st_mtime
    run_table("table2", tmp_path, "smoke", train, ev)
    assert (tmp_path / "runs/smoke/mammoth/metrics.json").stat().st_mtime == before
    # the same checkpoint through the mammoth-eval CLI (Hydra), with a mid-run sensor failure and another
    # ranking, which makes a row of its own
    import os
    import subprocess
    import sys

    ckpt = tmp_path / "runs/smoke/mammoth/checkpoints/last.ckpt"
    args = [f"checkpoint={ckpt}", "worlds=1", "minutes=0.05", "lighting=night", "missing=[thermal]", "strip_frames=2",
            "switches=[{at_s: 1.0, modality: lidar, mode: missing}]", "table=cli", "+sim_overrides.env.lidar_points=1000",
            "video=false", "progress=false", "ranking=consensus"]
    proc = subprocess.run([sys.executable, "-m", "mammoth.evaluation.evaluate", *args], cwd=tmp_path,
                          env=dict(os.environ, MAMMOTH_ROOT=str(tmp_path)), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = tmp_path / "results/smoke/cli/mammoth@consensus/explore-night-missing_thermal-switches1"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 1 and summary["experiment"] == "mammoth@consensus" and summary["steps"] > 0
    assert summary["ranking"] == "consensus"
    assert (out / "world000" / "map.png").is_file() and (out / "world000" / "strip.png").is_file()
    assert not (out / "world000" / "run.mp4").exists()  # video=false reaches the run


@pytest.mark.slow
def test_eval_rankings_drive_a_rows_checkpoint_again_as_its_own_row(tmp_path):
    """eval.rankings: the same checkpoint, driven with another ranking, is a row of its own
    (``mammoth@consensus``) in the results and the report; the row's own ranking is not driven twice."""
    spec = TableSpec(["mammoth"], [("", Condition(task="explore", night=False))])
    ev = {**MINI_EVAL, "references": False, "rankings": {"mammoth": ["consensus", "cost"]}}
    index = run_table("table1", tmp_path, "smoke", MINI_TRAIN, ev, spec=spec)
    results = tmp_path / "results/smoke/table1"
    own = json.loads((results / "mammoth/explore-day-all/summary.json").read_text())
    other = json.loads((results / "mammoth@consensus/explore-day-all/summary.json").read_text())
    assert own["ranking"] == "cost" and other["ranking"] == "consensus"
    assert other["checkpoint"] == own["checkpoint"] and other["experiment"] == "mammoth@consensus"
    assert sorted(p.name for p in results.iterdir()) == ["mammoth", "mammoth@consensus"]
    assert re.search(r"^\| mammoth@consensus \| ", index.read_text(), re.M)


def test_eval_rankings_are_checked_against_the_policy():
    from types import SimpleNamespace

    plain = SimpleNamespace(codec=SimpleNamespace(heuristic=False), ranking="first")
    ev = {"rankings": {"nomad": ["consensus", "first"], "x": ["cost"]}}
    assert extra_rankings(ev, "table1", "nomad", plain) == ["consensus"]
    assert extra_rankings(ev, "table2", "nomad", plain) == []  # tables of conditions, not rows, are left alone
    assert extra_rankings({}, "table1", "nomad", plain) == []
    with pytest.raises(ValueError, match="eval.rankings.x: .*heuristic"):
        extra_rankings(ev, "table1", "x", plain)
