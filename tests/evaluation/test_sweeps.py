"""Sweep files name real experiments and real config keys."""

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("sweep", sorted((REPO / "sweeps").glob("*.yaml")), ids=lambda p: p.name)
def test_sweep_experiments_exist(sweep):
    spec = yaml.safe_load(sweep.read_text())
    assert spec["method"] == "grid" and "${args_no_hyphens}" in spec["command"]
    params = spec["parameters"]
    for exp in params.get("experiment", {}).get("values", []):
        assert (REPO / "conf" / "experiment" / f"{exp}.yaml").is_file(), exp
    if spec["program"] == "mammoth-eval":
        keys = yaml.safe_load((REPO / "conf" / "eval.yaml").read_text())
        assert set(params) <= set(keys), set(params) - set(keys)
