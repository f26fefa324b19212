"""The topological memory's Bayes-filter localiser (topomap.NodeFilter) against NoMaD's per-step argmin."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mammoth.navigation.config import load_navigation_config
from mammoth.navigation.topomap import NodeFilter, TopoMap, TopoPlanner

BEHIND = 20.0  # what the distance head is trained to say for a node behind (negative mining: max_goal_distance)


def _map(n: int) -> TopoMap:
    return TopoMap(np.zeros((n, 4, 4, 3), np.uint8))


def _distances(window, true_node: float, per_node: float = 4.4) -> np.ndarray:
    """Ideal predictions: samples to drive to a node ahead, the negative label for a node behind."""
    ahead = np.asarray(window, dtype=float) - true_node
    return np.where(ahead >= -0.5, np.abs(ahead) * per_node, BEHIND)


def _planner(localiser: str, n: int = 30, start: int = 0) -> TopoPlanner:
    cfg = load_navigation_config("default", [f"topomap.localiser={localiser}"])["topomap"]
    return TopoPlanner.from_config(_map(n), cfg, start=start)


def test_filter_tracks_a_robot_on_clean_predictions():
    """With ideal predictions the filter localises where NoMaD's argmin does, on the true node."""
    argmin, filt = _planner("argmin"), _planner("filter")
    for step in range(60):
        true_node = min(step * 0.25, 29)
        a = argmin.update(_distances(argmin.candidates(), true_node), argmin.candidates())
        f = filt.update(_distances(filt.candidates(), true_node), filt.candidates())
        assert abs(f.closest - true_node) <= 1, step
        assert abs(a.closest - true_node) <= 1, step


def test_one_wrong_prediction_moves_argmin_not_the_filter():
    """A single step whose prediction calls a node 4 back the nearest throws argmin there; the filter stays."""
    argmin, filt = _planner("argmin", start=10), _planner("filter", start=10)
    for p in (argmin, filt):
        for _ in range(5):  # settle on node 10
            p.update(_distances(p.candidates(), 10), p.candidates())
        window = p.candidates()
        d = _distances(window, 10)
        d[window.index(6)] = 0.0  # one outlier
        p.update(d, window)
    assert argmin.closest == 6
    assert filt.closest == 10


def test_filter_finds_a_relocated_robot():
    """Consistent evidence for a node 6 ahead (an operator relocation) moves the filter there in a few steps: the
    motion prior drifts the mode forward until the node enters the window. (A robot more than ``radius`` nodes
    behind the mode is not found: report/cpu/localiser/world011_filter.png.)"""
    filt = _planner("filter", start=5)
    for _ in range(5):
        filt.update(_distances(filt.candidates(), 5), filt.candidates())
    steps = 0
    while filt.closest != 11 and steps < 30:
        steps += 1
        filt.update(_distances(filt.candidates(), 11), filt.candidates())
    assert filt.closest == 11 and steps <= 15, steps


def test_filter_mode_outside_the_window_is_its_own_subgoal():
    """A mode the window holds no prediction for is headed for (not "reached"), and the window follows it."""
    p = TopoPlanner(_map(20), radius=1, close_threshold=3.0, start=0,
                    node_filter=NodeFilter(20, 0, stay=0.0, forward=1.0, back=0.0, uniform=0.0))
    plan = p.update([np.inf, np.inf], [0, 1])  # no evidence: the motion prior alone moves the mode to 1
    assert plan.closest == 1
    plan = p.update([np.inf, np.inf], [0, 1])  # mode 2, outside [0, 1]
    assert plan.closest == 2 and plan.subgoal == 2 and not plan.reached
    assert p.candidates() == [1, 2, 3]


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 15), start=st.data(), rounds=st.lists(
    st.lists(st.one_of(st.floats(0, 40), st.just(np.inf)), min_size=1, max_size=9), min_size=1, max_size=6))
def test_belief_stays_a_distribution(n, start, rounds):
    f = NodeFilter(n, start.draw(st.integers(0, n - 1)))
    for d in rounds:
        window = list(range(min(len(d), n)))
        mode = f.update(window, np.asarray(d[: len(window)]))
        assert 0 <= mode < n
        assert np.all(f.belief >= 0) and np.isclose(f.belief.sum(), 1.0)


@pytest.mark.parametrize("kwargs, message", [
    ({"stay": 0.5, "forward": 0.25, "back": 0.05}, "sum to 1"),
    ({"back": -0.05, "stay": 0.8}, ">= 0"),
    ({"uniform": 1.0}, "uniform"),
    ({"temperature": 0.0}, "temperature"),
])
def test_filter_refuses_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        NodeFilter(5, 0, **kwargs)


def test_unknown_localiser_is_refused():
    cfg = dict(load_navigation_config()["topomap"], localiser="particles")
    with pytest.raises(ValueError, match="topomap.localiser='particles'"):
        TopoPlanner.from_config(_map(3), cfg)
