"""Fixtures for the navigation tests: small real policies (composed from the Hydra config) and inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from framework.helpers import compose_config, small_model_overrides
from mammoth.models.builder import build_policy
from mammoth.navigation.config import load_navigation_config


def small_policy(extra: list[str] | None = None, seed: int = 0):
    """A small MAMMOTH policy (same code paths as the paper model) in eval mode."""
    torch.manual_seed(seed)
    cfg = compose_config([*small_model_overrides(), *(extra or [])])
    return build_policy(cfg.model).eval(), cfg


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory):
    """A self-describing checkpoint in the format MammothModule.load_from_checkpoint reads."""
    import lightning

    from mammoth.training.module import MammothModule

    torch.manual_seed(0)
    cfg = compose_config(small_model_overrides())
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema)
    path = tmp_path_factory.mktemp("ckpt") / "small.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
                "pytorch-lightning_version": lightning.__version__}, path)
    return path


@pytest.fixture(scope="session")
def policy():
    return small_policy()[0]


@pytest.fixture(scope="session")
def nomad_policy():
    return small_policy(["experiment=nomad"])[0]


@pytest.fixture()
def nav_cfg():
    return load_navigation_config()


def fake_sensors(rng: np.random.Generator, points: int = 300) -> dict[str, object]:
    """One observation per modality, sized like a real robot's (not 96x96) to exercise the resizing."""
    pts = np.stack([rng.uniform(0.5, 20, points), rng.uniform(-15, 15, points), rng.uniform(-1.5, 1.5, points),
                    rng.uniform(0, 1, points)], 1).astype(np.float32)
    return {
        "rgb": rng.integers(0, 256, (120, 160, 3), dtype=np.uint8),
        "thermal": rng.integers(25315, 32315, (60, 80), dtype=np.uint16),
        "lidar": pts,
        "velocity": float(rng.uniform(0, 1.5)),
    }


def feed(nav, t: float, rng: np.random.Generator, skip: tuple[str, ...] = (), override: dict | None = None) -> None:
    """Observe one fresh frame of every modality at time ``t`` (except ``skip``)."""
    data = fake_sensors(rng)
    data.update(override or {})
    for m, d in data.items():
        if m not in skip:
            nav.observe(m, t, d)
