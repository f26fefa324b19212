import numpy as np
import pytest

from mammoth.sim.config import biomes, load_config
from mammoth.sim.sim import Simulator
from mammoth.sim.world import generate_world, split_seed


def test_biomes_present():
    assert {"cluttered_forest", "leafy_no_trail", "clear_trail"} <= set(biomes())
    with pytest.raises(ValueError):
        load_config("moon")


def test_world_is_deterministic_and_seeded(fast_cfg):
    cfg = fast_cfg("clear_trail")
    a, b, c = generate_world(5, cfg=cfg), generate_world(5, cfg=cfg), generate_world(6, cfg=cfg)
    assert np.array_equal(a.height, b.height)
    assert [o.pos.tolist() for o in a.obstacles] == [o.pos.tolist() for o in b.obstacles]
    assert not np.array_equal(a.height, c.height)
    assert a.has_trail and a.rough_mask().any()
    # relief is gentle: tens of centimetres, not metres
    assert np.ptp(a.height) < 1.5


def test_biome_features(fast_cfg):
    forest = generate_world(1, cfg=fast_cfg("cluttered_forest"))
    trail = generate_world(1, cfg=fast_cfg("clear_trail"))
    assert not forest.has_trail and trail.has_trail
    n_trunks = lambda w: sum(o.kind == "trunk" for o in w.obstacles)
    assert n_trunks(forest) > n_trunks(trail)
    # obstacles keep the trail and the start free
    on = trail.on_trail(np.array([[o.pos[0], o.pos[1]] for o in trail.obstacles]))
    assert not np.any(on)
    assert trail.sample(trail.clearance, trail.start[:2]) > 1.0


def test_biome_argument_overrides_config_world(fast_cfg):
    w = generate_world(3, biome="clear_trail", cfg=fast_cfg("cluttered_forest"))
    assert w.biome == "clear_trail" and w.has_trail
    assert w.cfg.sensors.rgb.width == 64  # non-world settings are kept


def test_train_test_splits_are_disjoint():
    cfg = load_config()
    train = {split_seed("train", i, cfg)[0] for i in range(200)}
    test = {split_seed("test", i, cfg)[0] for i in range(200)}
    assert not train & test
    assert int(cfg.splits.train.seed_end) < int(cfg.splits.test.seed_start)


def test_steps_deterministically(fast_cfg):
    cfg = fast_cfg("leafy_no_trail")
    runs = []
    for _ in range(2):
        with Simulator(generate_world(2, cfg=cfg), sensors=["imu", "odom", "lidar"], seed=3) as sim:
            sim.set_command(0.8, 0.3)
            sim.advance(1.5)
            runs.append((sim.data.qpos.copy(), sim.read("lidar")))
    assert np.array_equal(runs[0][0], runs[1][0])
    assert np.array_equal(runs[0][1], runs[1][1])
    assert np.hypot(*(runs[0][0][:2] - generate_world(2, cfg=cfg).start[:2])) > 0.5  # it moved
