"""The scan ceiling: the grid puts returns where they are, a readout learns a turn the scan shows, and
tells a turn whose side the scan does not show (only its size) apart from one it does."""

import json

import numpy as np
import pytest
import torch

from mammoth.evaluation.scan_ceiling import (
    FitSettings,
    GridSettings,
    ScanReadout,
    ScanReadoutDriver,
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
    out = fit_readout(_samples(320, side_visible=True, seed=0), "signed", FAST)[0]["final"]
    assert out["val_r"] > 0.7 and out["val_side_agreement"] > 0.8


def test_a_turn_whose_side_is_hidden_is_learnt_in_size_only():
    samples = _samples(480, side_visible=False, seed=0)
    signed = fit_readout(samples, "signed", FAST)[0]["final"]
    size = fit_readout(samples, "magnitude", FAST)[0]["final"]
    assert abs(signed["val_r"]) < 0.4 < 0.8 < size["val_r"]


def _obs(obstacle_y: float | None, lidar: bool = True) -> dict:
    """An env observation (``mammoth.sim.env``): 64 LiDAR rows, the obstacle's returns first, the rest
    all-zero rows without a return; the speed 1 m/s."""
    scan = np.zeros((64, 4), np.float32)
    if obstacle_y is not None:
        scan[:6] = [[2.0 + 0.1 * k, obstacle_y, 0.8, 0.0] for k in range(6)]
    mask = np.array([1, 1, int(lidar), 1, 1, 1], np.int8)
    return {"lidar": scan, "velocity": np.array([1.0, 0.0], np.float32), "mask": mask}


def test_a_saved_readout_drives_away_from_what_its_scan_shows(tmp_path):
    """The readout round-trips through disk, and as a closed-loop driver it turns away from an obstacle
    seen on either side (the zero rows of rays without a return are not read as returns)."""
    summary, readout = fit_readout(_samples(320, side_visible=True, seed=0), "signed", FAST, SMALL)
    path = readout.save(tmp_path / "readout.pt", meta={"val_r": summary["final"]["val_r"]})
    loaded = ScanReadout.load(path)
    assert loaded.grid == SMALL and loaded.horizon == 4 and not list(tmp_path.glob("*.tmp"))
    grids = torch.from_numpy(np.stack([bev_grid(np.array([[2.5, y, 0.8, 0.0]], np.float32), SMALL) for y in (-1, 1)]))
    assert torch.equal(loaded.predict(grids, torch.ones(2)), readout.predict(grids, torch.ones(2)))
    driver = ScanReadoutDriver(loaded)
    driver.begin(None, "explore", 0)
    left, right = (driver.act(_obs(y), 0.0, {}).waypoints for y in (0.6, -0.6))
    assert left.shape == (4, 2) and left[-1, 1] < -0.2 and right[-1, 1] > 0.2
    blind = driver.act(_obs(0.6, lidar=False), 0.0, {}).waypoints  # LiDAR missing: an empty grid, no error
    assert np.isfinite(blind).all()
    with pytest.raises(ValueError, match="explore"):
        driver.begin(None, "nav", 0)
    with pytest.raises(ValueError, match="signed"):
        ScanReadoutDriver(fit_readout(_samples(16, True, 0), "magnitude", FitSettings(steps=1, eval_every=1), SMALL)[1])


def test_other_files_are_not_read_as_readouts(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="junk.pt"):
        ScanReadout.load(junk)
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a scan readout"):
        ScanReadout.load(tmp_path / "other.pt")


def test_bad_inputs_are_refused():
    s = _samples(8, True, 0)
    with pytest.raises(ValueError, match="target"):
        fit_readout(s, "sideways", FAST)
    with pytest.raises(ValueError, match="held-out"):
        ScanSamples(s.grids, s.speed, s.waypoints, np.zeros(8, bool))
    with pytest.raises(ValueError, match="grid settings"):
        GridSettings(cell_m=0.0)


def test_cli_on_a_preprocessed_dataset(dataset_dir, tmp_path, capsys):
    out, model = tmp_path / "ceiling.json", tmp_path / "readout.pt"
    main([str(dataset_dir), "--steps", "4", "--horizon", "4", "--out", str(out), "--save-model", str(model)])
    result = json.loads(out.read_text())
    assert result["samples"]["train"] > 0 and result["samples"]["val"] > 0
    assert {"signed", "magnitude"} <= set(result) and result["signed"]["final"]["step"] == 4
    assert "held-out r" in capsys.readouterr().out
    assert ScanReadout.load(model).horizon == 4
    for bad in (["--steps", "0"], ["--save-model", str(tmp_path / "readout.ckpt")]):
        with pytest.raises(SystemExit):
            main([str(dataset_dir), *bad])


def test_mammoth_eval_drives_a_saved_readout_in_the_simulator(dataset_dir, tmp_path):
    """`mammoth-eval checkpoint=FILE.pt`: the readout drives a closed-loop condition like any policy."""
    import subprocess
    import sys

    model = tmp_path / "readout.pt"
    main([str(dataset_dir), "--steps", "4", "--horizon", "8", "--out", str(tmp_path / "c.json"), "--save-model", str(model)])
    cmd = [sys.executable, "-m", "mammoth.evaluation.evaluate", f"checkpoint={model}", "worlds=1", "minutes=0.1",
           f"results_dir={tmp_path / 'results'}", "video=false", "strip_frames=0", "progress=false",
           f"hydra.run.dir={tmp_path / 'hydra'}"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(next((tmp_path / "results").rglob("summary.json")).read_text())
    assert summary["autonomous_minutes"] > 0 and "CR" in summary
    bad = subprocess.run([*cmd, "ranking=consensus"], capture_output=True, text=True, timeout=600)
    assert bad.returncode != 0 and "scan readout" in bad.stderr
