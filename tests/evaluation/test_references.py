"""The reference drivers plug into closed-loop evaluation like any policy (same evaluate_condition path)."""

import json

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from framework.helpers import compose_config, small_model_overrides
from mammoth.evaluation.closed_loop import Condition, evaluate_condition
from mammoth.evaluation.references import (
    StraightDriver,
    architecture_digest,
    reference_driver,
    untrained_policy,
)
from mammoth.navigation.config import load_navigation_config
from mammoth.sim.config import load_config

SMALL_SIM = {"env.lidar_points": 800, "sensors.rgb.width": 64, "sensors.rgb.height": 48,
             "sensors.thermal.width": 64, "sensors.thermal.height": 48}


@pytest.mark.parametrize("name", ["expert", "straight", "untrained", "reactive"])
def test_each_reference_drives_through_evaluate_condition(tmp_path, name):
    model_cfg = compose_config(small_model_overrides()).model
    nav = dict(load_navigation_config())
    driver = reference_driver(name, model_cfg, nav, load_config(None, SMALL_SIM), seed=0)
    summary = evaluate_condition(driver, nav, Condition(night=True), tmp_path, worlds=[0], minutes=0.05,
                                 nav_max_seconds=0.0, strip_frames=2, sim_overrides=SMALL_SIM,
                                 meta={"experiment": name})
    assert summary["runs"] == 1 and summary["steps"] >= 5 and summary["driver"] == name
    assert summary["autonomous_minutes"] > 0 and len(summary["CR_ci"]) == 2 and summary["CR_ci"][1] > 0
    assert np.isfinite(summary["distance_per_minute"])
    run = json.loads((tmp_path / "world000" / "run.json").read_text())
    assert run["driver"] == name and run["nonfinite_outputs"] == 0
    assert (tmp_path / "world000" / "map.png").is_file()
    if name != "untrained":  # the expert and the straight driver move off at once
        assert summary["distance_m"] > 0.5


def test_untrained_policy_is_seeded_and_leaves_the_global_rng_alone():
    cfg = compose_config(small_model_overrides()).model
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a, b = untrained_policy(cfg, seed=4), untrained_policy(cfg, seed=4)
    assert torch.rand(1) == before  # building the reference did not advance the caller's stream
    pa, pb = dict(a.named_parameters()), dict(b.named_parameters())
    assert all(torch.equal(pa[k], pb[k]) for k in pa) and not a.training
    c = untrained_policy(cfg, seed=5)
    assert any(not torch.equal(pa[k], v) for k, v in c.named_parameters())


def test_straight_driver_waypoints_point_ahead():
    step = StraightDriver(8, 0.4).act({}, 0.0, {})
    assert step.waypoints.shape == (8, 2) and np.allclose(step.waypoints[:, 1], 0)
    assert np.allclose(step.waypoints[:, 0], 0.4 * np.arange(1, 9))


@pytest.mark.slow  # spawning two interpreters that import torch and MuJoCo: ~15 s on an idle 2-core machine
def test_worlds_in_parallel_processes_give_the_same_results(tmp_path):
    nav = dict(load_navigation_config())
    kw = {"worlds": [0, 1], "minutes": 0.05, "nav_max_seconds": 0.0, "strip_frames": 0, "sim_overrides": SMALL_SIM}
    driver = reference_driver("expert", None, nav, load_config(None, SMALL_SIM))
    serial = evaluate_condition(driver, nav, Condition(), tmp_path / "serial", **kw)
    parallel = evaluate_condition(driver, nav, Condition(), tmp_path / "parallel", workers=2, **kw)
    for key in ("autonomous_minutes", "collisions", "ub_events", "distance_m", "per_world"):
        assert serial[key] == parallel[key], key


def test_validation_split_drives_its_own_worlds_and_is_never_reused_as_test(tmp_path):
    """``split=val`` drives the validation worlds (disjoint seeds) and says so in run.json and summary.json;
    a folder of validation runs is refused as test runs (and the other way round) instead of being mixed."""
    cfg = load_config(None, SMALL_SIM)
    nav = dict(load_navigation_config())
    kw = {"worlds": [0], "minutes": 0.03, "nav_max_seconds": 0.0, "strip_frames": 0, "sim_overrides": SMALL_SIM,
          "video": False}
    val = evaluate_condition(StraightDriver(), nav, Condition(), tmp_path, split="val", **kw)
    run = json.loads((tmp_path / "world000" / "run.json").read_text())
    assert val["split"] == run["split"] == "val"
    assert run["world_seed"] == int(cfg.splits.val.seed_start) != int(cfg.splits.test.seed_start)
    with pytest.raises(ValueError, match="'val' split, not 'test'"):
        evaluate_condition(StraightDriver(), nav, Condition(), tmp_path, **kw)
    with pytest.raises(ValueError, match="unknown world split 'dev'"):
        evaluate_condition(StraightDriver(), nav, Condition(), tmp_path / "dev", split="dev", **kw)


def test_runs_of_one_checkpoint_are_never_reused_as_another_checkpoints(tmp_path):
    """Two checkpoints of one experiment share a row name; with reuse on, the second must be refused the first's
    runs (before: it got them back as its own), and the same checkpoint still reuses them."""
    nav = dict(load_navigation_config())
    kw = {"worlds": [0], "minutes": 0.03, "nav_max_seconds": 0.0, "strip_frames": 0, "sim_overrides": SMALL_SIM,
          "video": False}
    first = {"experiment": "mammoth", "checkpoint": str(tmp_path / "a" / "last.ckpt"), "ranking": "cost"}
    evaluate_condition(StraightDriver(), nav, Condition(), tmp_path / "cell", meta=first, **kw)
    assert json.loads((tmp_path / "cell" / "driver.json").read_text())["checkpoint"] == first["checkpoint"]
    again = evaluate_condition(StraightDriver(), nav, Condition(), tmp_path / "cell", meta=first, **kw)
    assert again["checkpoint"] == first["checkpoint"]
    for other in ({**first, "checkpoint": str(tmp_path / "b" / "last.ckpt")}, {**first, "ranking": "consensus"}):
        with pytest.raises(ValueError, match="cell holds runs of"):
            evaluate_condition(StraightDriver(), nav, Condition(), tmp_path / "cell", meta=other, **kw)
    # reuse=false drives the runs anew and the folder then names the new checkpoint
    second = {**first, "checkpoint": str(tmp_path / "b" / "last.ckpt")}
    evaluate_condition(StraightDriver(), nav, Condition(), tmp_path / "cell", meta=second, reuse=False, **kw)
    assert json.loads((tmp_path / "cell" / "driver.json").read_text())["checkpoint"] == second["checkpoint"]
    with pytest.raises(ValueError, match="cell holds runs of"):
        evaluate_condition(StraightDriver(), nav, Condition(), tmp_path / "cell", meta=first, **kw)
    # a folder from before driver.json existed is judged by its summary's checkpoint
    (tmp_path / "cell" / "driver.json").unlink()
    with pytest.raises(ValueError, match="holds runs of checkpoint"):
        evaluate_condition(StraightDriver(), nav, Condition(), tmp_path / "cell", meta=first, **kw)


def test_architecture_digest_names_the_architecture_not_its_weight_files():
    cfg = compose_config(small_model_overrides()).model
    other = compose_config([*small_model_overrides(), "model.embed_dim=48"]).model
    with_file = OmegaConf.merge(cfg, {"encoders": {"lidar": {"pretrained_path": "/somewhere/readout.pt"}}})
    assert architecture_digest(cfg) == architecture_digest(with_file)
    assert architecture_digest(cfg) != architecture_digest(other)


def test_untrained_references_of_two_architectures_never_share_runs(tmp_path):
    """``references/untrained`` is one folder per scale; the untrained policy has no checkpoint, so before, a
    second config's untrained reference reused the first config's runs as its own."""
    from mammoth.evaluation import tables

    nav = dict(load_navigation_config())
    ev = {"minutes": 0.03, "nav_max_seconds": 0.0, "strip_frames": 0, "sim_overrides": SMALL_SIM, "worlds": 1,
          "progress": False, "video": False}
    saved = tables.run_dir(tmp_path, "smoke", "mammoth") / "config.yaml"
    saved.parent.mkdir(parents=True)
    for embed in (32, 48):
        OmegaConf.save(compose_config([*small_model_overrides(), f"model.embed_dim={embed}"]), saved)
        if embed == 32:
            tables.run_references(tmp_path, "smoke", [Condition()], ev, nav, names=("untrained",))
            cell = tmp_path / "results" / "smoke" / "references" / "untrained" / Condition().key
            first = json.loads((cell / "driver.json").read_text())
            assert first["architecture"] and first["init_seed"] == 0 and first["checkpoint"] is None
            tables.run_references(tmp_path, "smoke", [Condition()], ev, nav, names=("untrained",))  # same: reused
        else:
            with pytest.raises(ValueError, match="holds runs of architecture"):
                tables.run_references(tmp_path, "smoke", [Condition()], ev, nav, names=("untrained",))


def test_untrained_reference_without_a_saved_run_decodes_with_the_datas_normalisation(tmp_path, monkeypatch):
    """Before MAMMOTH's run exists, the untrained reference's config is composed; it must carry the waypoint
    normalisation train.py resolves from the data, else a standardised policy decodes with center 0 / spread 1
    and crawls (the cpu recipe's: 10 m/min against 52), which then passes as a safe "knows nothing"."""
    from mammoth.evaluation import tables

    monkeypatch.setitem(tables.SCALES, "tiny", {"train": ["data=synthetic", *small_model_overrides()], "eval": {}})
    assert not (tables.run_dir(tmp_path, "tiny", "mammoth") / "config.yaml").exists()
    action = tables.reference_model_config(tmp_path, "tiny", []).action
    assert dict(action.platforms) == {"synthetic": pytest.approx(float(action.step_m))}  # resolved, as train.py


def test_a_standardised_reference_on_data_without_displacement_statistics_is_refused_by_name(tmp_path, monkeypatch):
    """The synthetic datamodule has no displacement moments: standardising on it is a config error that names it,
    not an AttributeError from deep inside the reference's set-up."""
    from mammoth.evaluation import tables
    from mammoth.models.builder import ConfigError

    monkeypatch.setitem(tables.SCALES, "tiny", {"train": ["data=synthetic", "model.action.standardise=true",
                                                         *small_model_overrides()], "eval": {}})
    with pytest.raises(ConfigError, match="SyntheticDataModule reports no displacement statistics"):
        tables.reference_model_config(tmp_path, "tiny", [])
