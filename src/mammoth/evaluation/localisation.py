"""How well the topological memory knows where the robot is, in visual-goal navigation runs.

At every control step the :class:`~mammoth.navigation.topomap.TopoPlanner` localises the robot at the node
whose predicted temporal distance is smallest. The simulator knows the truth: the route node nearest to the
chassis. A run's trace pairs the two, so a failed run can be told apart into "lost its place on the map"
(localised far from the true node) and "knew where it was but could not drive there".

Trace rows: ``[t_s, localised node, subgoal node, true nearest node, predicted distance to the localised,
metres from the chassis to the true nearest node]`` (the last tells "off the route" from "lost on it").
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: localised within this many nodes of the true nearest counts as "on the map"
ON_MAP_NODES = 1


def nearest_node(route_xy: np.ndarray, xy: Sequence[float]) -> tuple[int, float]:
    """Index of the route node nearest to ``xy`` (metres, world frame) and its distance in metres."""
    d = np.linalg.norm(np.asarray(route_xy)[:, :2] - np.asarray(xy)[:2], axis=1)
    return int(np.argmin(d)), float(d.min())


def summarise(trace: Sequence[Sequence[float]], goal_index: int) -> dict[str, Any]:
    """Figures of one run's trace: mean absolute node error, the share of steps within :data:`ON_MAP_NODES`
    of the truth, the share localised behind / ahead of it, how far along the route the truth and the
    localisation got (node index / goal index), and the median and largest distance from the route (m)."""
    if not len(trace):
        return {"steps": 0}
    a = np.asarray(trace, dtype=np.float64)
    err = a[:, 1] - a[:, 3]
    return {"steps": int(len(a)), "error_nodes_mean": float(np.abs(err).mean()),
            "on_map_share": float((np.abs(err) <= ON_MAP_NODES).mean()),
            "behind_share": float((err < -ON_MAP_NODES).mean()), "ahead_share": float((err > ON_MAP_NODES).mean()),
            "true_progress": float(a[:, 3].max() / max(goal_index, 1)),
            "localised_progress": float(a[:, 1].max() / max(goal_index, 1)), "goal_index": int(goal_index),
            "off_route_m_median": float(np.median(a[:, 5])), "off_route_m_max": float(a[:, 5].max())}


def pooled(records: Sequence[Mapping[str, Any]]) -> dict[str, float] | None:
    """Step-weighted figures over the runs that carry a ``localisation`` summary (None: no such run)."""
    runs = [r["localisation"] for r in records if (r.get("localisation") or {}).get("steps")]
    if not runs:
        return None
    steps = sum(r["steps"] for r in runs)
    keys = ("error_nodes_mean", "on_map_share", "behind_share", "ahead_share")
    return {"runs": len(runs), "steps": steps, **{k: sum(r[k] * r["steps"] for r in runs) / steps for k in keys}}


def plot(trace: Sequence[Sequence[float]], goal_index: int, out_png: str | Path, title: str = "") -> Path:
    """Node index over time: where the robot truly was, where the planner localised it, and its subgoal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    a = np.asarray(trace, dtype=np.float64).reshape(-1, 6)
    fig, ax = plt.subplots(figsize=(7, 3.2), dpi=110)
    ax.plot(a[:, 0], a[:, 3], color="black", lw=2, label="true nearest node")
    ax.plot(a[:, 0], a[:, 1], color="tab:orange", lw=1.2, label="localised node")
    ax.scatter(a[:, 0], a[:, 2], s=4, color="tab:blue", label="subgoal")
    ax.axhline(goal_index, color="tab:green", ls="--", lw=1, label="goal")
    ax.set_xlabel("time in run (s)")
    ax.set_ylabel("route node")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    out = Path(out_png)
    fig.savefig(out)
    plt.close(fig)
    return out
