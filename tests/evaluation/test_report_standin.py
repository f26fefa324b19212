"""The report says, under Table I, what stands in for the released NoMaD / FlowNav weights: one sentence per row,
from each run's config (the GNM-format stand-in corpus for the plain rows, the base row's checkpoint fine-tuned on
the robot data for the -FT rows)."""

import json

import yaml

from mammoth.evaluation.report import standin_lines, write_report

from .test_report import _summary, _write


def _run(root, exp, cfg):
    (root / exp).mkdir(parents=True)
    (root / exp / "config.yaml").write_text(yaml.safe_dump(cfg))


def test_report_states_what_stands_in_for_the_released_weights(tmp_path):
    runs = tmp_path / "runs"
    _run(runs, "nomad", {"init_from": None, "data": {"datasets": [], "prepare": {
        "_target_": "mammoth.sim.gnm_export.ensure_gnm_standin", "minutes": 40.0, "worlds": 24}}})
    _run(runs, "nomad_ft", {"init_from": str(runs / "nomad" / "checkpoints" / "last.ckpt"), "data": {"prepare": {
        "_target_": "mammoth.sim.embedded.ensure_embedded_dataset", "minutes": 40.0, "worlds": 24}}})
    _run(runs, "flownav_ft", {"init_from": "/weights/flownav_release.ckpt", "data": {"prepare": {
        "_target_": "mammoth.sim.embedded.ensure_embedded_dataset"}}})
    lines = {ln.split("**")[1]: ln for ln in standin_lines(runs) if ln.startswith("* **")}
    assert list(lines) == ["nomad", "nomad_ft", "flownav", "flownav_ft"]  # one sentence per row
    assert ("GNM-format data only, the project's stand-in corpus (40 min of simulated expert driving over 24 worlds "
            "of the `gnm` split") in lines["nomad"]
    assert "cost unknown" in lines["nomad"] and "depth" not in lines["nomad"]
    assert "starts from the nomad row's checkpoint (`init_from`)" in lines["nomad_ft"]
    assert "robot data (the embedded dataset, 40 min over 24 training worlds)" in lines["nomad_ft"]
    assert "corpus (simulated expert driving in worlds of the `gnm` split" in lines["flownav"]  # not trained yet
    assert "depth camera as FlowNav's prior" in lines["flownav"]
    assert "starts from `flownav_release.ckpt` (`init_from`)" in lines["flownav_ft"]  # e.g. a user's own weights
    res = tmp_path / "results"
    for light in ("day", "night"):
        _write(res, "table1", "nomad", f"explore-{light}-all", _summary(3, 3))
    text = write_report(res, runs, tmp_path / "report", scale="cpu").read_text()
    t1 = text.split("## Table I")[1].split("## ")[0]
    assert "What stands in for the released weights" in t1 and lines["nomad_ft"] in t1
    json.loads((tmp_path / "report" / "claims.json").read_text())
