"""Pictures: top-down maps of driven paths with metric events, and camera strips."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LightSource
from matplotlib.patches import Circle, Ellipse

from mammoth.sim.world import GROUND_MATERIALS, World

EVENT_STYLE = {
    "collision": {"marker": "X", "color": "red", "s": 90, "label": "collision"},
    "rough_entry": {"marker": "^", "color": "orange", "s": 70, "label": "rough-terrain entry"},
    "ditch_entry": {"marker": "v", "color": "saddlebrown", "s": 70, "label": "ditch entry"},
    "trail_departure": {"marker": "D", "color": "magenta", "s": 60, "label": "left trail"},
    "stuck": {"marker": "s", "color": "black", "s": 60, "label": "stuck"},
    "flipped": {"marker": "P", "color": "black", "s": 80, "label": "flipped"},
    "out_of_bounds": {"marker": "o", "color": "black", "s": 60, "label": "out of bounds"},
}


def draw_world(ax: plt.Axes, world: World) -> None:
    """Shaded terrain coloured by ground material, the trail, rough patches, ditches and obstacles."""
    cfg = world.cfg
    cols = np.array([cfg.materials[m].rgb for m in GROUND_MATERIALS])
    rgb = cols[world.material]
    ls = LightSource(azdeg=315, altdeg=40)
    shade = ls.hillshade(world.height, vert_exag=4.0, dx=world.res, dy=world.res)
    img = np.clip(rgb * (0.55 + 0.6 * shade[..., None]), 0, 1)
    L = world.L
    ax.imshow(img, origin="lower", extent=(-L, L, -L, L), interpolation="bilinear")
    if world.trail_path is not None:
        ax.plot(world.trail_path[:, 0], world.trail_path[:, 1], color="wheat", lw=0.8, ls="--", alpha=0.8)
    rough = world.rough_mask()
    if rough.any():
        ax.contour(np.linspace(-L, L, world.n), np.linspace(-L, L, world.n), rough.astype(float), levels=[0.5],
                   colors="dimgray", linewidths=1.0)
    if world.ditch.any():
        ax.contour(np.linspace(-L, L, world.n), np.linspace(-L, L, world.n), world.ditch.astype(float),
                   levels=[0.5], colors="navy", linewidths=1.0)
    face = {"trunk": "#5a3d24", "rock": "#8a8a86", "bush": "#2f6b22", "log": "#6b4b2e"}
    for o in world.obstacles:
        if o.kind == "log":
            ax.plot(o.fromto[[0, 3]], o.fromto[[1, 4]], color=face["log"], lw=max(1.5, o.size[0] * 25),
                    solid_capstyle="round")
        elif o.kind == "trunk":
            ax.add_patch(Circle((o.pos[0], o.pos[1]), o.size[0], color=face["trunk"]))
        else:
            ax.add_patch(Ellipse((o.pos[0], o.pos[1]), 2 * o.size[0], 2 * o.size[1], angle=np.degrees(o.yaw),
                                 color=face[o.kind], alpha=0.9))
    ax.set_xlim(-L, L)
    ax.set_ylim(-L, L)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def plot_map(world: World, out_png: str | Path, paths: Sequence[np.ndarray] = (),
             events: Iterable[dict[str, Any]] = (), title: str | None = None, goal: np.ndarray | None = None,
             route: np.ndarray | None = None, path_labels: Sequence[str] | None = None) -> Path:
    """Top-down map PNG of ``world`` with driven ``paths`` ((N, 2) arrays; jumps > 1 m, i.e. resets, are
    broken), metric ``events`` (dicts with kind, x, y) marked, an optional ``goal`` and ``route`` nodes."""
    fig, ax = plt.subplots(figsize=(7.5, 7.5), dpi=110)
    draw_world(ax, world)
    colors = ["deepskyblue", "yellow", "white", "cyan"]
    for i, p in enumerate(paths):
        p = np.asarray(p)
        if len(p) < 2:
            continue
        jump = np.hypot(*np.diff(p, axis=0).T) > 1.0
        p = p.astype(float).copy()
        seg = np.insert(p, np.nonzero(jump)[0] + 1, np.nan, axis=0)
        lab = path_labels[i] if path_labels else ("driven path" if i == 0 else None)
        ax.plot(seg[:, 0], seg[:, 1], color=colors[i % len(colors)], lw=2.0, label=lab)
        ax.plot(*p[0], "o", color=colors[i % len(colors)], mec="k", ms=7)
    if route is not None:
        ax.plot(route[:, 0], route[:, 1], ".", color="white", ms=5, label="route nodes")
    if goal is not None:
        ax.plot(goal[0], goal[1], "*", color="gold", mec="k", ms=16, label="goal")
    seen = set()
    for e in events:
        st = dict(EVENT_STYLE.get(e["kind"], {"marker": "o", "color": "k", "s": 40, "label": e["kind"]}))
        lab = st.pop("label")
        ax.scatter([e["x"]], [e["y"]], zorder=5, edgecolors="k", linewidths=0.6,
                   label=None if lab in seen else lab, **st)
        seen.add(lab)
    ax.set_title(title or f"{world.biome} world seed {world.seed}")
    handles, _labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def save_strip(rows: Sequence[Sequence[np.ndarray]], out_png: str | Path, row_labels: Sequence[str] = (),
               gap: int = 4) -> Path:
    """Tile images (rows of HxW or HxWx3 uint8, equal sizes within a row) into one PNG strip."""
    import cv2

    tiles = []
    width = 0
    for row in rows:
        ims = [np.repeat(im[..., None], 3, axis=2) if im.ndim == 2 else im for im in row]
        h = max(i.shape[0] for i in ims)
        line = np.full((h, sum(i.shape[1] for i in ims) + gap * (len(ims) - 1), 3), 255, np.uint8)
        x = 0
        for im in ims:
            line[: im.shape[0], x:x + im.shape[1]] = im
            x += im.shape[1] + gap
        tiles.append(line)
        width = max(width, line.shape[1])
    lab_w = 90 if row_labels else 0
    out_img = np.full((sum(t.shape[0] for t in tiles) + gap * (len(tiles) - 1), width + lab_w, 3), 255, np.uint8)
    y = 0
    for i, t in enumerate(tiles):
        out_img[y:y + t.shape[0], lab_w:lab_w + t.shape[1]] = t
        if row_labels:
            cv2.putText(out_img, row_labels[i], (4, y + t.shape[0] // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                        cv2.LINE_AA)
        y += t.shape[0] + gap
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), out_img[..., ::-1])
    return out


def thermal_colormap(mono8: np.ndarray) -> np.ndarray:
    """Ironbow-like false colour (inferno) for an 8-bit thermal image."""
    import cv2

    return cv2.applyColorMap(mono8, cv2.COLORMAP_INFERNO)[..., ::-1].copy()


def plot_run(sim: Any, out_png: str | Path, title: str | None = None, goal: np.ndarray | None = None,
             route: np.ndarray | None = None) -> Path:
    """Map of the current run of a :class:`~mammoth.sim.sim.Simulator` (or an env's ``unwrapped.sim``):
    the driven path (resets break it) with every metric event marked, and the metric summary in the title."""
    path = np.array([(x, y) for _, x, y in sim.tracker.path]) if sim.tracker.path else np.zeros((0, 2))
    s = sim.tracker.summary()
    t = title or (f"{sim.world.biome} seed {sim.world.seed}: {s['autonomous_minutes']:.1f} min, CR {s['CR']:.2f}/min, "
                  f"UB {s['UB']}")
    return plot_map(sim.world, out_png, [path], sim.tracker.events_as_dicts(), title=t, goal=goal, route=route)
