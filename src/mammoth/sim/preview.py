"""World previews: drive the expert a little and save a map and a day/night RGB + thermal strip."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mammoth.sim.config import load_config
from mammoth.sim.expert import Expert
from mammoth.sim.maps import plot_map, save_strip, thermal_colormap
from mammoth.sim.sensors import thermal_to_uint8
from mammoth.sim.sim import Simulator, reset_reason
from mammoth.sim.world import generate_world


def render_preview(seed: int, biome: str, out_dir: str | Path, seconds: float = 40.0, frames: int = 5,
                   overrides: dict[str, Any] | None = None, width: int = 224, height: int = 168) -> dict[str, Path]:
    """Drive the expert for ``seconds`` in one world; save ``map.png`` (path + events) and
    ``strip.png`` (rows: RGB day, RGB night, thermal day, thermal night, chase view) at ``frames``
    evenly spaced moments. Returns the written paths."""
    from mammoth.sim.env import render_view

    ov = {"sensors.rgb.width": width, "sensors.rgb.height": height, "sensors.thermal.width": width,
          "sensors.thermal.height": height, **(overrides or {})}
    cfg = load_config(biome, ov)
    world = generate_world(seed, cfg=cfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ("rgb_day", "rgb_night", "th_day", "th_night", "chase")}
    with Simulator(world, sensors=["rgb", "thermal", "imu", "odom"]) as sim:
        ex = Expert(sim, seed=seed)
        tick = 0.1
        n = int(seconds / tick)
        snap = set(np.linspace(n // (frames + 1), n - 1, frames).astype(int).tolist())
        for i in range(n):
            v, w = ex.act()
            sim.set_command(v, w)
            evs = sim.advance(tick)
            if (reason := reset_reason(evs)) is not None:
                sim.reset_to_safe_pose(reason)
                ex.replan()
            if i in snap:
                for night in (False, True):
                    sim.set_night(night)
                    key = "night" if night else "day"
                    rows[f"rgb_{key}"].append(sim.read("rgb"))
                    th = thermal_to_uint8(sim.read("thermal"), float(cfg.sensors.thermal.scale))
                    rows[f"th_{key}"].append(thermal_colormap(th))
                sim.set_night(False)
                rows["chase"].append(render_view(sim, "chase", width, height))
        path = np.array([(x, y) for _, x, y in sim.tracker.path])
        events = sim.tracker.events_as_dicts()
        summ = sim.tracker.summary()
    map_png = plot_map(world, out / "map.png", [path], events,
                       title=f"{biome} seed {seed}: expert {summ['distance_m']:.0f} m, "
                             f"{summ['collisions']} coll., UB {summ['UB']}")
    strip_png = save_strip([rows[k] for k in rows], out / "strip.png",
                           ["RGB day", "RGB night", "thermal day", "thermal night", "chase"])
    return {"map": map_png, "strip": strip_png}
