"""The context probe's maths: a ridge readout fitted on training rows finds a signal that the held-out rows
share, even in a low-variance direction, and finds nothing in noise."""

import pytest
import torch

from mammoth.evaluation.context_probe import MLPSettings, mlp_probe, pearson, ridge_probe
from mammoth.evaluation.scan_geometry import (
    GeometrySettings,
    batch_geometry,
    current_scan_columns,
    scan_features,
)


def _contexts(n: int, signal: bool, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 64, generator=g) * torch.linspace(0.05, 3.0, 64)  # per-dimension spreads differ 60x
    y = torch.randn(n, generator=g)
    if signal:
        x[:, 0] += 0.1 * y  # the turn lives in the smallest-variance dimension (best r 0.89)
    return x, y


def test_ridge_finds_a_low_variance_signal_on_held_out_rows():
    xt, yt = _contexts(400, True, 0)
    xv, yv = _contexts(200, True, 1)
    r = ridge_probe(xt, yt, xv, yv, lam=10.0)
    assert r["val_r"] > 0.75 and r["train_r"] >= r["val_r"] - 0.05


def test_ridge_on_noise_overfits_training_rows_only():
    xt, yt = _contexts(100, False, 0)
    xv, yv = _contexts(200, False, 1)
    r = ridge_probe(xt, yt, xv, yv, lam=1.0)
    assert r["train_r"] > 0.5 and abs(r["val_r"]) < 0.2  # memorised, not carried


def test_pearson_and_bad_penalty():
    a = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert pearson(a, 2 * a + 1) == pytest.approx(1.0) and pearson(a, -a) == pytest.approx(-1.0)
    assert pearson(a, torch.ones(4)) == 0.0
    with pytest.raises(ValueError, match="must be > 0"):
        ridge_probe(torch.zeros(3, 2), torch.zeros(3), torch.zeros(3, 2), torch.zeros(3), lam=0.0)


def test_collect_keeps_only_the_requested_sensors():
    from mammoth.evaluation.context_probe import collect
    from mammoth.training.module import MammothModule

    from .helpers import compose_config, small_model_overrides, synthetic_batch

    cfg = compose_config(small_model_overrides())
    torch.manual_seed(0)
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema, {"explore": True}).eval()
    policy = module.eval_policy.eval()
    batch = synthetic_batch(4)
    sub = collect(module, policy, [batch], None, modalities=["lidar", "velocity"])
    keep = policy.availability(batch) & torch.tensor([m in ("lidar", "velocity") for m in policy.modalities]).view(1, -1, 1)
    with torch.no_grad():
        direct = policy.condition(batch, keep, torch.zeros_like(batch["goal_available"])).context
    valid = batch["action_valid"]
    torch.testing.assert_close(sub["ctx"], direct[valid].float())
    assert not torch.allclose(sub["ctx"], collect(module, policy, [batch], None)["ctx"])
    with pytest.raises(ValueError, match="probe modalities"):
        collect(module, policy, [batch], None, modalities=["sonar"])
    # the scan-geometry reference comes with every valid sample: the whole window, speed last
    settings = GeometrySettings()
    assert sub["geo"].shape == (int(valid.sum()), policy.context * settings.per_frame + 1)
    torch.testing.assert_close(sub["geo"], batch_geometry(batch, policy.context, settings)[valid])


def test_mlp_readout_finds_a_turn_that_ridge_cannot():
    """The label is a product of two features: linearly invisible, plain to one hidden layer."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1200, 8, generator=g)
    y = x[:, 0] * x[:, 1] + 0.1 * torch.randn(1200, generator=g)
    xt, yt, xv, yv = x[:900], y[:900], x[900:], y[900:]
    assert abs(ridge_probe(xt, yt, xv, yv, lam=1.0)["val_r"]) < 0.2
    assert mlp_probe(xt, yt, xv, yv, MLPSettings(epochs=60))["val_r"] > 0.6
    # and noise stays noise on the held-out rows
    assert abs(mlp_probe(xt, torch.randn(900, generator=g), xv, yv)["val_r"]) < 0.2


def _scan(obstacles: list[tuple[float, float]]) -> torch.Tensor:
    """A flat ground at z = -0.7 m around the sensor plus 30 points of a 1 m tall trunk at each (x, y)."""
    g = torch.Generator().manual_seed(0)
    ground = torch.cat([torch.rand(400, 2, generator=g) * torch.tensor([12.0, 16.0]) - torch.tensor([0.0, 8.0]),
                        torch.full((400, 1), -0.7), torch.zeros(400, 1)], 1)
    parts = [ground]
    for x, y in obstacles:
        z = torch.linspace(-0.6, 0.3, 30).unsqueeze(1)
        parts.append(torch.cat([torch.full((30, 1), x), torch.full((30, 1), y), z, torch.zeros(30, 1)], 1))
    return torch.cat(parts)


def test_scan_features_see_the_nearest_obstacle_in_its_sector_and_nothing_in_the_ground():
    s = GeometrySettings(sectors=6, fov_deg=180.0, max_range_m=12.0)
    empty = scan_features(_scan([]), s)
    assert torch.equal(empty[:6], torch.full((6,), 12.0)) and torch.equal(empty[6:], torch.zeros(6))
    f = scan_features(_scan([(3.0, 1.0), (6.0, 2.0), (2.0, -4.0)]), s)
    # sectors of 30 degrees from -90: (3, 1) and (6, 2) at +18 deg share sector 3, (2, -4) at -63 deg is in sector 0
    assert f[3] == pytest.approx(10 ** 0.5, abs=1e-4) and f[0] == pytest.approx(20 ** 0.5, abs=1e-4)
    above = int((torch.linspace(-0.6, 0.3, 30) > -0.7 + s.obstacle_height_m).sum())  # trunk points above terrain
    assert f[6 + 3] == pytest.approx(torch.log1p(torch.tensor(2.0 * above)).item())
    assert torch.equal(f[[1, 2, 4, 5]], torch.full((4,), 12.0))
    assert torch.equal(scan_features(torch.zeros(0, 4), s), empty)


def test_canopy_overhead_is_not_an_obstacle():
    s = GeometrySettings(sectors=6, fov_deg=180.0, max_range_m=12.0)
    crown = torch.cat([torch.full((30, 1), 2.0), torch.zeros(30, 1), torch.linspace(2.0, 3.0, 30).unsqueeze(1),
                       torch.zeros(30, 1)], 1)  # 2.7-3.7 m above the ground, 2 m ahead: the robot drives under it
    assert torch.equal(scan_features(torch.cat([_scan([]), crown]), s), scan_features(_scan([]), s))


def test_batch_geometry_orders_frames_oldest_first_with_the_current_scan_last():
    s = GeometrySettings(sectors=4)
    scans = [_scan([(2.0 + k, 0.0)]) for k in range(2)] + [_scan([]), _scan([(5.0, 0.5)])]  # 2 samples x 2 frames
    batch = {"lidar_points": torch.cat(scans), "velocity": torch.tensor([0.1, 0.2, 0.3, 0.4]).view(2, 2, 1),
             "lidar_frame": torch.cat([torch.full((len(p),), i) for i, p in enumerate(scans)])}
    geo = batch_geometry(batch, 2, s)
    assert geo.shape == (2, 2 * s.per_frame + 1)
    for b in range(2):
        for k in range(2):
            torch.testing.assert_close(geo[b, k * s.per_frame:(k + 1) * s.per_frame], scan_features(scans[2 * b + k], s))
    assert geo[:, -1].tolist() == pytest.approx([0.2, 0.4])
    cur = current_scan_columns(2, s)
    torch.testing.assert_close(geo[1, cur[:-1]], scan_features(scans[3], s))
    with pytest.raises(ValueError, match="scan geometry"):
        GeometrySettings(sectors=0)
