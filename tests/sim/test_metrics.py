import numpy as np

from mammoth.sim.metrics import MetricTracker, success_rate
from mammoth.sim.world import custom_world


def _drive(tracker, xs, ys, dt=0.05, speed=0.8, cmd=0.8, up=1.0):
    out = []
    for i, (x, y) in enumerate(zip(xs, ys)):
        out += tracker.update(i * dt, dt, np.array([x, y]), up, speed, cmd)
    return out


def test_trail_departure_counted_once_per_excursion(fast_cfg):
    cfg = fast_cfg("clear_trail")
    w = custom_world(cfg, trail=np.array([(-9, 0), (9, 0)]), half_extent=10)
    tr = MetricTracker(w, cfg)
    ys = np.concatenate([np.zeros(20), np.linspace(0, 3, 30), np.full(20, 3), np.linspace(3, 0, 30), np.zeros(10),
                         np.linspace(0, -3, 30)])
    xs = np.linspace(-8, 8, len(ys))
    ev = _drive(tr, xs, ys)
    assert [e.kind for e in ev] == ["trail_departure", "trail_departure"]
    assert tr.summary()["UB"] == 2


def test_rough_entry_stuck_flip_and_cr(fast_cfg):
    cfg = fast_cfg("cluttered_forest")
    w = custom_world(cfg, rough_patches=[(0, 0, 2.0)], half_extent=10)
    tr = MetricTracker(w, cfg)
    xs = np.linspace(-6, 6, 200)
    ev = _drive(tr, xs, np.zeros_like(xs))
    assert [e.kind for e in ev] == ["rough_entry"]
    # commanded to move but not moving for longer than stuck_time
    n = int(cfg.metrics.stuck_time / 0.05) + 2
    ev = _drive(tr, np.full(n, 6.0), np.zeros(n), speed=0.0)
    assert [e.kind for e in ev] == ["stuck"]
    tr.pause(0.0)  # the operator's reset after the takeover
    ev = _drive(tr, [6.0], [0.0], up=0.1)
    assert [e.kind for e in ev] == ["flipped"]
    tr.add_collision(1.0, (0, 0), "trunk")
    s = tr.summary()
    assert s["collisions"] == 1 and np.isclose(s["CR"], 1 / s["autonomous_minutes"])
    assert s["interventions"] == 2 and s["UB"] == 3


def test_one_takeover_per_intervention_until_reset(fast_cfg):
    """A vehicle outside the world (or flipped) is one operator takeover, however many metric ticks pass
    before the caller resets it; those ticks are not autonomous time. After the reset it counts again."""
    cfg = fast_cfg()
    w = custom_world(cfg, half_extent=10)
    tr = MetricTracker(w, cfg)
    _drive(tr, np.zeros(20), np.zeros(20))
    t_inside = tr.autonomous_time
    ev = _drive(tr, np.full(5, 11.0), np.zeros(5))
    assert [e.kind for e in ev] == ["out_of_bounds"]
    assert np.isclose(tr.autonomous_time, t_inside + 0.05) and np.isclose(tr.recovery_time, 4 * 0.05)
    assert _drive(tr, [0.0], [0.0], up=0.1) == []  # still the operator's: no second event
    tr.pause(0.0)
    assert [e.kind for e in _drive(tr, [0.0, 0.0], [0.0, 0.0], up=0.1)] == ["flipped"]
    tr.pause(0.0)
    assert [e.kind for e in _drive(tr, [11.0], [0.0])] == ["out_of_bounds"]
    assert tr.summary()["UB_breakdown"]["out_of_bounds"] == 2 and tr.summary()["interventions"] == 3


def test_recovery_time_excluded(fast_cfg):
    cfg = fast_cfg()
    w = custom_world(cfg, half_extent=10)
    tr = MetricTracker(w, cfg)
    tr.pause(1.0)
    _drive(tr, np.zeros(40), np.zeros(40), dt=0.05)
    assert np.isclose(tr.autonomous_time, 1.0) and np.isclose(tr.recovery_time, 1.0)


def test_success_rate():
    assert success_rate([True, False, True, True]) == 0.75 and success_rate([]) == 0.0
