"""The scan ceiling: the grid puts returns where they are, a readout learns a turn the scan shows, and
tells a turn whose side the scan does not show (only its size) apart from one it does."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from mammoth.data.storage import DatasetIntegrityError
from mammoth.evaluation.scan_ceiling import (
    FitSettings,
    GridSettings,
    ScanReadout,
    ScanReadoutDriver,
    ScanSamples,
    bev_grid,
    fit_readout,
    load_scan_samples,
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
    grids, waypoints, scans = [], [], []
    for _ in range(n):
        y = rng.uniform(-1.8, 1.8)
        pts = np.array([[2.0 + 0.1 * k, y, 0.8, 0.0] for k in range(6)], np.float32)
        grids.append(bev_grid(pts, SMALL))
        scans.append(pts)
        size = 1.0 - abs(y) / 1.8
        side = -np.sign(y) if side_visible else rng.choice([-1.0, 1.0])
        wp = np.zeros((4, 2), np.float32)
        wp[:, 0] = np.arange(1, 5) * 0.3
        wp[:, 1] = side * size * np.arange(1, 5) / 4
        waypoints.append(wp)
    val = np.zeros(n, bool)
    val[: n // 4] = True
    return ScanSamples(np.stack(grids), np.full(n, 1.0, np.float32), np.stack(waypoints), val, scans)


FAST = FitSettings(steps=300, batch_size=32, eval_every=300, turn_m=0.3)
#: the policy's PointPillars encoder, shrunk to the toy scans' 4 x 4 m (0.25 m pillars, thin backbone)
TINY_PILLARS = {"embed_dim": 32, "voxel_size": [0.25, 0.25, 4.0], "x_range": [0.0, 4.0], "y_range": [-2.0, 2.0],
                "z_range": [-2.0, 2.0], "pillar_channels": 16, "backbone_channels": [16, 16], "pool_channels": 8}


def test_a_turn_the_scan_shows_is_learnt_signed():
    out = fit_readout(_samples(320, side_visible=True, seed=0), "signed", FAST)[0]["final"]
    assert out["val_r"] > 0.7 and out["val_side_agreement"] > 0.8


def test_a_turn_whose_side_is_hidden_is_learnt_in_size_only():
    samples = _samples(480, side_visible=False, seed=0)
    signed = fit_readout(samples, "signed", FAST)[0]["final"]
    size = fit_readout(samples, "magnitude", FAST)[0]["final"]
    assert abs(signed["val_r"]) < 0.4 < 0.8 < size["val_r"]


def test_the_policy_lidar_encoder_learns_the_turn_as_a_readout(monkeypatch):
    """net=pointpillars trains the policy's own encoder on the same samples (here shrunk to the toy scans)
    and round-trips through disk with its settings."""
    import mammoth.evaluation.scan_ceiling as sc

    monkeypatch.setattr(sc, "lidar_encoder_config", lambda: dict(TINY_PILLARS))
    samples = _samples(320, side_visible=True, seed=0)
    summary, readout = fit_readout(samples, "signed", replace(FAST, net="pointpillars"), SMALL)
    assert readout.net.kind == "pointpillars"
    assert summary["final"]["val_r"] > 0.7 and summary["final"]["val_side_agreement"] > 0.8
    with pytest.raises(ValueError, match="scans"):
        fit_readout(replace(samples, scans=None), "signed", replace(FAST, net="pointpillars", steps=1))
    with pytest.raises(ValueError, match="net="):
        fit_readout(samples, "signed", replace(FAST, net="mlp"))


def test_a_saved_pillar_readout_drives_as_it_predicts(monkeypatch, tmp_path):
    import mammoth.evaluation.scan_ceiling as sc

    monkeypatch.setattr(sc, "lidar_encoder_config", lambda: dict(TINY_PILLARS))
    readout = fit_readout(_samples(64, True, 0), "signed", replace(FAST, net="pointpillars", steps=20), SMALL)[1]
    loaded = ScanReadout.load(readout.save(tmp_path / "pillars.pt"))
    assert loaded.net.kind == "pointpillars" and loaded.net.encoder_config == TINY_PILLARS
    scan = _obs(0.6)["lidar"][:6]
    want = readout.predict_scans([scan], torch.ones(1))[0].numpy()
    driver = ScanReadoutDriver(loaded)
    assert np.allclose(driver.act(_obs(0.6), 0.0, {}).waypoints, want, atol=1e-5)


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
    main([str(dataset_dir), "--steps", "2", "--horizon", "4", "--out", str(out), "--targets", "signed"])
    assert "signed" in json.loads(out.read_text()) and "magnitude" not in json.loads(out.read_text())
    for bad in (["--steps", "0"], ["--save-model", str(tmp_path / "readout.ckpt")],
                ["--targets", "magnitude", "--save-model", str(model)]):
        with pytest.raises(SystemExit):
            main([str(dataset_dir), *bad])


def test_several_datasets_are_read_as_one_sample_set_each_split_as_training_splits_it(dataset_dir, tmp_path, capsys):
    """A DAgger round's data joins the expert's: the anchors of every folder, in order, each with its own split."""
    one = load_scan_samples(dataset_dir, GridSettings(), horizon=4, val_fraction=0.5, keep_scans=True)
    two = load_scan_samples([dataset_dir, dataset_dir], GridSettings(), horizon=4, val_fraction=0.5, keep_scans=True)
    n = len(one.grids)
    assert len(two.grids) == 2 * n and len(two.scans) == 2 * n
    for half in (slice(0, n), slice(n, 2 * n)):
        assert np.array_equal(two.grids[half], one.grids) and np.array_equal(two.val[half], one.val)
        assert np.array_equal(two.waypoints[half], one.waypoints) and np.array_equal(two.speed[half], one.speed)
    assert all(np.array_equal(a, b) for a, b in zip(two.scans[n:], one.scans))
    out = tmp_path / "ceiling.json"
    main([str(dataset_dir), str(dataset_dir), "--steps", "2", "--horizon", "4", "--out", str(out), "--targets", "signed"])
    result = json.loads(out.read_text())
    assert result["dataset"] == [str(dataset_dir)] * 2
    assert result["samples"]["train"] + result["samples"]["val"] == 2 * n
    with pytest.raises(DatasetIntegrityError, match="nowhere"):
        load_scan_samples([dataset_dir, tmp_path / "nowhere"], GridSettings(), horizon=4)
    with pytest.raises(ValueError, match="no dataset"):
        load_scan_samples([], GridSettings())


def test_mammoth_eval_drives_a_saved_readout_in_the_simulator(dataset_dir, tmp_path):
    """`mammoth-eval checkpoint=FILE.pt`: the readout drives a closed-loop condition like any policy; with
    `split=val` on the validation worlds, into a tree of its own."""
    import subprocess
    import sys

    model = tmp_path / "readout.pt"
    main([str(dataset_dir), "--steps", "4", "--horizon", "8", "--out", str(tmp_path / "c.json"), "--save-model", str(model)])
    cmd = [sys.executable, "-m", "mammoth.evaluation.evaluate", f"checkpoint={model}", "worlds=1", "minutes=0.1",
           f"results_dir={tmp_path / 'results'}", "video=false", "strip_frames=0", "progress=false",
           f"hydra.run.dir={tmp_path / 'hydra'}", "split=val"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    found = next((tmp_path / "results").rglob("summary.json"))
    summary = json.loads(found.read_text())
    assert summary["autonomous_minutes"] > 0 and "CR" in summary
    assert summary["split"] == "val" and found.relative_to(tmp_path / "results").parts[0] == "split-val"
    bad = subprocess.run([*cmd, "ranking=consensus"], capture_output=True, text=True, timeout=600)
    assert bad.returncode != 0 and "scan readout" in bad.stderr


def test_the_policy_lidar_encoder_starts_from_a_pillar_readout(monkeypatch, tmp_path):
    """model.encoders.lidar.pretrained_path: the readout's encoder weights, exactly; other settings or other
    readouts are refused by name."""
    import mammoth.evaluation.scan_ceiling as sc
    from mammoth.models.encoders.pointpillars import PointPillarsEncoder

    monkeypatch.setattr(sc, "lidar_encoder_config", lambda: dict(TINY_PILLARS))
    readout = fit_readout(_samples(64, True, 0), "signed", replace(FAST, net="pointpillars", steps=5), SMALL)[1]
    path = readout.save(tmp_path / "pillars.pt")
    enc = PointPillarsEncoder(**TINY_PILLARS, pretrained_path=str(path)).eval()
    points, frame, n = readout.net.scan_inputs([_obs(0.6)["lidar"][:6]])
    assert torch.equal(enc(points, frame, n), readout.net.encoder.eval()(points, frame, n))
    torch.save(enc.state_dict(), tmp_path / "state.pt")  # a plain state dict of the encoder loads too
    assert torch.equal(PointPillarsEncoder(**TINY_PILLARS, pretrained_path=str(tmp_path / "state.pt")).pfn.weight, enc.pfn.weight)
    with pytest.raises(ValueError, match="pillar_channels"):
        PointPillarsEncoder(**{**TINY_PILLARS, "pillar_channels": 8}, pretrained_path=str(path))
    bev = fit_readout(_samples(16, True, 0), "signed", FitSettings(steps=1, eval_every=1), SMALL)[1]
    with pytest.raises(ValueError, match="'bev'"):
        PointPillarsEncoder(**TINY_PILLARS, pretrained_path=str(bev.save(tmp_path / "bev.pt")))
    with pytest.raises(FileNotFoundError, match="pretrained_path"):
        PointPillarsEncoder(**TINY_PILLARS, pretrained_path=str(tmp_path / "none.pt"))


def test_lidar_retention_scores_the_readout_its_own_way_and_tells_kept_from_overwritten(monkeypatch):
    """mammoth-lidar-retention's maths: the readout scored by its own head gives the fit's held-out r, a
    re-initialised encoder reads the turn worse than the readout's through a ridge, the drift is the relative
    weight change, and the readout's weights are left as they were."""
    import mammoth.evaluation.scan_ceiling as sc
    from mammoth.evaluation.lidar_retention import encoder_state, retention, untrained_state, weight_drift

    monkeypatch.setattr(sc, "lidar_encoder_config", lambda: dict(TINY_PILLARS))
    samples = _samples(320, side_visible=True, seed=0)
    summary, readout = fit_readout(samples, "signed", replace(FAST, net="pointpillars"), SMALL)
    own = {k: v.clone() for k, v in readout.net.encoder.state_dict().items()}
    doubled = {k: (2 * v if v.dim() >= 2 else v.clone()) for k, v in own.items()}
    train = np.nonzero(~samples.val)[0]
    out = retention(readout, {"readout": own, "doubled": doubled, "untrained": untrained_state(readout, 0)}, samples,
                    train, lambdas=(10.0,))
    assert out["readout"]["readout_head_val_r"] == pytest.approx(summary["final"]["val_r"], abs=1e-5)
    assert out["readout"]["drift_median"] == 0.0 and out["doubled"]["drift_median"] == pytest.approx(1.0)
    assert out["untrained"]["ridge_val_r"]["10"] < out["readout"]["ridge_val_r"]["10"]
    assert out["readout"]["ridge_val_r"]["10"] > 0.7
    assert all(torch.equal(v, own[k]) for k, v in readout.net.encoder.state_dict().items())
    assert weight_drift({"w": torch.full((2, 2), 3.0), "b": torch.zeros(2)}, {"w": torch.ones(2, 2), "b": torch.ones(2)}) == {"w": 2.0}
    with pytest.raises(ValueError, match="missing"):
        weight_drift({}, {"w": torch.ones(2, 2)})
    state = {"policy.encoders.lidar.pfn.weight": torch.ones(2, 2), "policy.head.w": torch.zeros(1)}
    picked = encoder_state(state, "policy.encoders.lidar.")
    assert list(picked) == ["pfn.weight"] and picked["pfn.weight"].data_ptr() != state["policy.encoders.lidar.pfn.weight"].data_ptr()
    with pytest.raises(ValueError, match="no LiDAR encoder"):
        encoder_state(state, "ema.shadow.encoders.lidar.")
    with pytest.raises(ValueError, match="scans"):
        retention(readout, {"readout": own}, replace(samples, scans=None), train)


def test_lidar_retention_refuses_runs_it_cannot_read(tmp_path):
    from omegaconf import OmegaConf

    from mammoth.evaluation.lidar_retention import retention_run

    with pytest.raises(FileNotFoundError, match="not a train.py run directory"):
        retention_run(tmp_path)
    (tmp_path / ".hydra").mkdir()  # a run written before train.py saved its own config.yaml: Hydra's is read
    OmegaConf.save(OmegaConf.create({"model": {"encoders": {}}}), tmp_path / ".hydra" / "config.yaml")
    with pytest.raises(ValueError, match="did not start its LiDAR encoder from a readout"):
        retention_run(tmp_path)
    OmegaConf.save(OmegaConf.create({"model": {"encoders": {"lidar": {"pretrained_path": None}}}}), tmp_path / "config.yaml")
    with pytest.raises(ValueError, match="did not start its LiDAR encoder from a readout"):
        retention_run(tmp_path)
    OmegaConf.save(OmegaConf.create({"model": {"encoders": {"lidar": {"pretrained_path": "r.pt"}}}}), tmp_path / "config.yaml")
    with pytest.raises(FileNotFoundError, match="last.ckpt"):
        retention_run(tmp_path)
