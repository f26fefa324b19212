"""The label-explicability probe (mammoth-data explain): histogram placement, the probe's scores on turns
that a scan does and does not explain, and the CLI on a preprocessed dataset."""

import json

import numpy as np
import pytest

from mammoth.data.cli import main
from mammoth.data.explain import ProbeConfig, obstacle_histogram, turn_probe

CFG = ProbeConfig()


def _cell(x: float, y: float) -> int:
    nx_i = int((x - CFG.x_range[0]) / CFG.cell_m)
    ny = int(round((CFG.y_range[1] - CFG.y_range[0]) / CFG.cell_m))
    return nx_i * ny + int((y - CFG.y_range[0]) / CFG.cell_m)


def test_histogram_counts_only_raised_points_in_their_cell():
    pts = np.array([[3.1, 1.2, 0.8, 0.5]] * 3 + [[3.1, -1.2, 0.1, 0.5], [20.0, 0.0, 1.0, 0.5],
                                                  [np.nan, 0.0, 1.0, 0.5]], np.float32)
    h = obstacle_histogram(pts, CFG)
    assert h[_cell(3.1, 1.2)] == pytest.approx(np.log1p(3))  # left of the robot, raised
    assert h.sum() == pytest.approx(np.log1p(3))            # ground point, out of range and NaN ignored
    assert obstacle_histogram(np.zeros((0, 4)), CFG).shape == h.shape


def _scenes(n: int, rng: np.random.Generator, explained: bool):
    """An obstacle left or right ahead; the label turns away from it (or to a random side)."""
    side = rng.choice([-1.0, 1.0], n)
    x = np.stack([obstacle_histogram(np.array([[4.0, 0.6 * s, 0.8, 0.5]] * 5), CFG) for s in side])
    x += rng.normal(0, 0.05, x.shape)
    turn = -side if explained else rng.choice([-1.0, 1.0], n)
    return x, 0.5 * turn + rng.normal(0, 0.05, n)


@pytest.mark.parametrize("explained", [True, False])
def test_probe_finds_turns_a_scan_explains_and_only_those(explained):
    rng = np.random.default_rng(0)
    tx, ty = _scenes(300, rng, explained)
    vx, vy = _scenes(200, rng, explained)
    res = turn_probe(tx, ty, vx, vy, CFG)
    assert res["val_turning"] == 200 and res["turn_share"] == 1.0
    if explained:
        assert res["turn_agreement"] > 0.95 and res["correlation"] > 0.9
    else:
        assert 0.35 < res["turn_agreement"] < 0.65


def test_probe_rejects_too_few_samples():
    with pytest.raises(ValueError, match="needs >= 2 training"):
        turn_probe(np.zeros((1, 3)), np.zeros(1), np.zeros((1, 3)), np.zeros(1), CFG)


def test_cli_explain_on_a_preprocessed_dataset(dataset_dir, tmp_path, capsys):
    out = tmp_path / "probe.json"
    assert main(["explain", str(dataset_dir), "--split-unit", "block", "--val-fraction", "0.3", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    res = json.loads(out.read_text())
    assert res["train_samples"] > 0 and res["val_samples"] > 0
    # the synthetic bags drive straight: no label turns, which the report says instead of a number
    assert res["val_turning"] == 0 and res["turn_agreement"] is None and "no held-out label turns" in printed
