"""Soak: minutes of closed-loop driving while sensors fail and recover at random; nothing breaks."""

import numpy as np
import pytest
import torch

from framework.helpers import compose_config, small_model_overrides
from mammoth.evaluation.closed_loop import Condition, drive
from mammoth.models.builder import build_policy
from mammoth.navigation.config import load_navigation_config
from mammoth.navigation.navigator import Navigator

SMALL_SIM = {"env.lidar_points": 800, "sensors.rgb.width": 64, "sensors.rgb.height": 48,
             "sensors.thermal.width": 64, "sensors.thermal.height": 48}


@pytest.mark.slow
def test_random_faults_for_simulated_minutes(tmp_path, monkeypatch):
    torch.manual_seed(0)
    policy = build_policy(compose_config(small_model_overrides()).model).eval()
    rng = np.random.default_rng(0)
    # Simulator-level faults switched on and off at random every few seconds, over every modality.
    switches = []
    for t in np.arange(3.0, 120.0, 4.0):
        mode = str(rng.choice(["missing", "noise", "frozen", "dropout", "none"]))
        switches.append({"at_s": float(t), "modality": str(rng.choice(["rgb", "thermal", "lidar", "velocity"])),
                         "mode": mode, "params": {"std": 20.0} if mode == "noise" else {"p": 0.5} if mode == "dropout" else {}})
    # Driver-level corruption the simulator cannot produce: NaN/inf values and wrong shapes.
    real_observe = Navigator.observe
    corrupt = np.random.default_rng(1)

    def flaky_observe(self, modality, stamp, data):
        r = corrupt.random()
        if r < 0.05:
            data = np.full_like(np.asarray(data, dtype=np.float32), np.nan)
        elif r < 0.08:
            data = np.zeros((3, 3), np.float32)
        elif r < 0.10 and modality == "velocity":
            data = float("inf")
        return real_observe(self, modality, stamp, data)

    monkeypatch.setattr(Navigator, "observe", flaky_observe)
    nav = dict(load_navigation_config())
    record = drive(policy, nav, Condition(switches=switches), 0, tmp_path, minutes=2.0, nav_max_seconds=0.0,
                   strip_frames=0, sim_overrides=SMALL_SIM)
    assert record["steps"] >= 200, record["steps"]  # ~2 minutes at 2 Hz, recoveries included
    assert record["nonfinite_outputs"] == 0
    assert record["steps_with_masked_modality"] > 0  # the faults really reached the runtime
    assert np.isfinite(record["metrics"]["CR"])


@pytest.mark.slow
def test_flownav_drives_with_the_simulators_depth(tmp_path, monkeypatch):
    """FlowNav's depth-prior token is fed from the simulator's depth camera in closed loop."""
    torch.manual_seed(0)
    policy = build_policy(compose_config(["experiment=flownav", *small_model_overrides()]).model).eval()
    seen = []
    real_step = Navigator.step

    def spy(self, now, noise=None):
        out = real_step(self, now, noise)
        seen.append(out.mask)
        return out

    monkeypatch.setattr(Navigator, "step", spy)
    record = drive(policy, dict(load_navigation_config()), Condition(), 0, tmp_path, minutes=0.05,
                   nav_max_seconds=0.0, strip_frames=0, sim_overrides=SMALL_SIM)
    assert record["steps"] >= 5 and record["nonfinite_outputs"] == 0
    assert any(m["depth"] for m in seen[1:]), "the depth modality was never used"
