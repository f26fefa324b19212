"""``mammoth-sim``: record expert datasets and render world previews.

Examples::

    mammoth-sim record --minutes 10 --worlds 5 --out data/sim --format ros1 --source sim --seed 0
    mammoth-sim record --minutes 2 --worlds 2 --out data/td2 --format mcap --source tartandrive2
    mammoth-sim render --seed 3 --biome clear_trail --out previews/
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _parse_override(items: list[str]) -> dict:
    out: dict = {}
    for it in items:
        k, _, v = it.partition("=")
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mammoth-sim", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="drive the expert and record ROS bags")
    r.add_argument("--minutes", type=float, required=True, help="total simulated minutes")
    r.add_argument("--worlds", type=int, default=1)
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--format", choices=["ros1", "mcap", "db3"], default="ros1")
    r.add_argument("--source", choices=["sim", "tartandrive2", "thermal_robot"], default="sim",
                   help="topic map (conf/data/source/<name>.yaml)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--split", choices=["train", "test"], default="train")
    r.add_argument("--night-share", type=float, default=0.0, help="share of worlds recorded at night")
    r.add_argument("--biome", action="append", help="restrict to these biomes (repeatable)")
    r.add_argument("--workers", type=int, default=1)
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="sim config override, e.g. sensors.lidar.points_per_scan=8000")
    v = sub.add_parser("render", help="save a map and a camera strip (day/night, RGB/thermal) of a world")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--biome", default="cluttered_forest")
    v.add_argument("--out", type=Path, required=True)
    v.add_argument("--seconds", type=float, default=40.0)
    v.add_argument("--frames", type=int, default=5)
    v.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    a = p.parse_args(argv)
    if a.cmd == "record":
        from mammoth.sim.recorder import record_dataset

        t0 = time.time()
        res = record_dataset(a.out, a.minutes, a.worlds, fmt=a.format, source=a.source, seed=a.seed, split=a.split,
                             night_share=a.night_share, overrides=_parse_override(a.set), workers=a.workers,
                             biomes=a.biome)
        for x in res:
            print(f"{x.path}  {x.biome} seed={x.seed} {'night' if x.night else 'day'} {x.seconds:.0f}s "
                  f"counts={x.counts} CR={x.metrics['CR']:.2f} UB={x.metrics['UB']}")
        print(f"recorded {sum(x.seconds for x in res) / 60:.1f} min in {time.time() - t0:.0f} s wall")
        return 0
    from mammoth.sim.preview import render_preview

    out = render_preview(a.seed, a.biome, a.out, seconds=a.seconds, frames=a.frames, overrides=_parse_override(a.set))
    for k, pth in out.items():
        print(f"{k}: {pth}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
