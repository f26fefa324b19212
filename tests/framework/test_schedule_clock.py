"""optim.schedule_clock: the warm-up / cosine schedule follows the steps (the paper) or, with
``steps_or_time``, the share of trainer.max_time spent where that is further, so a run the time limit stops
early still ends at the schedule's floor."""

import lightning as L
import pytest
from hypothesis import given
from hypothesis import strategies as st
from lightning.pytorch.callbacks import Timer

from mammoth.models.builder import ConfigError
from mammoth.training.config_checks import validate_config
from mammoth.training.module import MammothModule, schedule_position, warmup_cosine

from .helpers import compose_config, small_model_overrides


@given(st.integers(0, 1000), st.integers(1, 1000), st.floats(0, 5000), st.floats(1, 5000))
def test_the_position_is_the_further_of_steps_and_time_and_stops_at_the_end(step, total, elapsed, budget):
    at = schedule_position(step, total, elapsed, budget)
    assert at >= step and at >= min(1.0, elapsed / budget) * total - 1e-9
    assert at <= max(step, total) + 1e-9
    assert schedule_position(step, total, elapsed + 10, budget) >= at  # more time spent: never back
    assert schedule_position(step, total) == step == schedule_position(step, total, None, budget)


def _multiplier(clock: str, elapsed: float, budget: float = 100.0):
    cfg = compose_config([*small_model_overrides(), f"optim.schedule_clock={clock}", "optim.warmup_fraction=0.1"])
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema, {"explore": False})
    trainer = L.Trainer(max_steps=100, max_time={"seconds": budget}, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False)
    module.trainer = trainer
    timer = next(c for c in trainer.callbacks if isinstance(c, Timer))
    timer.time_elapsed = lambda stage="train": elapsed  # the wall clock, pinned
    sched = module.configure_optimizers()["lr_scheduler"]["scheduler"]
    return sched.lr_lambdas[0]


def test_a_run_behind_its_time_budget_follows_the_clock_and_ends_at_the_floor():
    ahead = _multiplier("steps_or_time", elapsed=50.0)
    assert ahead(20) == pytest.approx(warmup_cosine(50, 100, 10))  # half the time spent, a fifth of the steps
    assert ahead(80) == pytest.approx(warmup_cosine(80, 100, 10))  # the steps are further: they lead
    assert _multiplier("steps_or_time", elapsed=100.0)(30) == pytest.approx(0.0)  # time is up: the floor
    steps = _multiplier("steps", elapsed=100.0)
    assert steps(30) == pytest.approx(warmup_cosine(30, 100, 10))  # the paper's clock ignores the time


def test_a_clock_without_a_time_limit_or_unknown_is_refused():
    with pytest.raises(ConfigError, match="trainer.max_time"):
        validate_config(compose_config(["optim.schedule_clock=steps_or_time"]))  # no max_time by default
    with pytest.raises(ConfigError, match="schedule_clock"):
        validate_config(compose_config(["optim.schedule_clock=sundial"]))
    cfg = compose_config([*small_model_overrides(), "optim.schedule_clock=steps_or_time"])
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema, {"explore": False})
    module.trainer = L.Trainer(max_steps=10, logger=False, enable_checkpointing=False)
    with pytest.raises(ValueError, match="max_time"):
        module.configure_optimizers()
