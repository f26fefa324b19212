"""The scan ceiling: the grid puts returns where they are, a readout learns a turn the scan shows, and
tells a turn whose side the scan does not show (only its size) apart from one it does."""

import json

import numpy as np
import pytest

from mammoth.evaluation.scan_ceiling import (
    FitSettings,
    GridSettings,
    ScanSamples,
    bev_grid,
    fit_readout,
    main,
)

SMALL = GridSettings(forward_m=4.0, half_width_m=2.0, cell_m=0.25)


def test_the_grid_bins_returns_by_cell_and_height():
    ground = np.stack([np.linspace(0.5, 3.5, 40), np.linspace(-1.5, 1.5, 40), np.zeros(40), np.zeros(40)], 1)
    trunk = np.array([[3.1, 0.6, 0.8, 0.0]] * 5)           # obstacle height, 3.1 m ahead, 0.6 m left
    canopy = np.array([[1.1, -1.1, 3.0, 0.0]])
    outside = np.array([[-1.0, 0.0, 0.8, 0.0], [9.0, 0.0, 0.8, 0.0], [1.0, 5.0, 0.8, 0.0]])
    g = bev_grid(np.concatenate([ground, trunk, canopy, outside]).astype(np.float32), SMALL)
    assert g.shape == (3, 16, 16)
    assert g[0, 12, 10] == pytest.approx(np.log1p(5)) and g[0].sum() == pytest.approx(np.log1p(5))  # only the trunk
    assert g[2, 4, 3] == pytest.approx(np.log1p(1)) and g[2].sum() == pytest.approx(np.log1p(1))
    assert np.expm1(g[1]).sum() == pytest.approx(40)
    assert not bev_grid(np.zeros((0, 4), np.float32), SMALL).any()


def _samples(n: int, side_visible: bool, seed: int) -> ScanSamples:
    """Each scan shows one obstacle ahead at a random lateral offset; the driver turns away from it by more
    the closer it is to the centre line. With ``side_visible`` false the side is a coin flip instead."""
    rng = np.random.default_rng(seed)
    grids, waypoints = [], []
    for _ in range(n):
        y = rng.uniform(-1.8, 1.8)
        pts = np.array([[2.0 + 0.1 * k, y, 0.8, 0.0] for k in range(6)], np.float32)
        grids.append(bev_grid(pts, SMALL))
        size = 1.0 - abs(y) / 1.8
        side = -np.sign(y) if side_visible else rng.choice([-1.0, 1.0])
        wp = np.zeros((4, 2), np.float32)
        wp[:, 0] = np.arange(1, 5) * 0.3
        wp[:, 1] = side * size * np.arange(1, 5) / 4
        waypoints.append(wp)
    val = np.zeros(n, bool)
    val[: n // 4] = True
    return ScanSamples(np.stack(grids), np.full(n, 1.0, np.float32), np.stack(waypoints), val)


FAST = FitSettings(steps=300, batch_size=32, eval_every=300, turn_m=0.3)


def test_a_turn_the_scan_shows_is_learnt_signed():
    out = fit_readout(_samples(320, side_visible=True, seed=0), "signed", FAST)["final"]
    assert out["val_r"] > 0.7 and out["val_side_agreement"] > 0.8


def test_a_turn_whose_side_is_hidden_is_learnt_in_size_only():
    samples = _samples(480, side_visible=False, seed=0)
    signed = fit_readout(samples, "signed", FAST)["final"]
    size = fit_readout(samples, "magnitude", FAST)["final"]
    assert abs(signed["val_r"]) < 0.4 < 0.8 < size["val_r"]


def test_bad_inputs_are_refused():
    s = _samples(8, True, 0)
    with pytest.raises(ValueError, match="target"):
        fit_readout(s, "sideways", FAST)
    with pytest.raises(ValueError, match="held-out"):
        ScanSamples(s.grids, s.speed, s.waypoints, np.zeros(8, bool))
    with pytest.raises(ValueError, match="grid settings"):
        GridSettings(cell_m=0.0)


def test_cli_on_a_preprocessed_dataset(dataset_dir, tmp_path, capsys):
    out = tmp_path / "ceiling.json"
    main([str(dataset_dir), "--steps", "4", "--horizon", "4", "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["samples"]["train"] > 0 and result["samples"]["val"] > 0
    assert {"signed", "magnitude"} <= set(result) and result["signed"]["final"]["step"] == 4
    assert "held-out r" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([str(dataset_dir), "--steps", "0"])
