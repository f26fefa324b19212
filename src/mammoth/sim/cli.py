"""``mammoth-sim``: record expert datasets and render world previews.

Examples::

    mammoth-sim record --minutes 10 --worlds 5 --out data/sim --format ros1 --source sim --seed 0
    mammoth-sim record --minutes 2 --worlds 2 --out data/td2 --format mcap --source tartandrive2
    mammoth-sim render --seed 3 --biome clear_trail --out previews/
    mammoth-sim dagger --learner runs/x/checkpoints/last.ckpt --minutes 20 --worlds 12 --out data/dagger1 \
        --set expert.driver=reactive --set expert.reactive.border=false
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
    d = sub.add_parser("dagger", help="let a learner drive, record it with the expert's plans as labels, preprocess")
    d.add_argument("--learner", required=True, help="a mammoth checkpoint (.ckpt), a scan readout (.pt: mammoth-scan-ceiling --save-model), or straight / expert / reactive")
    d.add_argument("--minutes", type=float, required=True, help="total simulated minutes")
    d.add_argument("--worlds", type=int, default=1)
    d.add_argument("--out", type=Path, required=True, help="bags go to OUT/bags, the dataset to OUT/dataset")
    d.add_argument("--seed", type=int, default=1, help="dataset seed (other worlds than the expert data's seed 0)")
    d.add_argument("--night-share", type=float, default=0.0)
    d.add_argument("--biome", action="append", help="restrict to these biomes (repeatable)")
    d.add_argument("--workers", type=int, default=1)
    d.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="sim config override (the riding expert's too), e.g. expert.driver=reactive")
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
    if a.cmd == "dagger":
        from mammoth.sim.dagger import record_dagger_dataset

        t0 = time.time()
        dataset, res = record_dagger_dataset(a.out, a.learner, a.minutes, a.worlds, seed=a.seed,
                                             night_share=a.night_share, biomes=a.biome,
                                             overrides=_parse_override(a.set), workers=a.workers)
        for x in res:
            m = x.metrics
            print(f"{x.path}  {x.biome} seed={x.seed} {'night' if x.night else 'day'} {x.seconds:.0f}s "
                  f"learner: {m['collisions']} collisions, {m['interventions']} interventions, CR={m['CR']:.2f}")
        minutes = sum(x.seconds for x in res) / 60
        print(f"recorded {minutes:.1f} min of {a.learner} in {time.time() - t0:.0f} s wall; dataset {dataset} "
              f"(mix it in with data.datasets=[{{path: {dataset}, weight: W}}])")
        return 0
    from mammoth.sim.preview import render_preview

    out = render_preview(a.seed, a.biome, a.out, seconds=a.seconds, frames=a.frames, overrides=_parse_override(a.set))
    for k, pth in out.items():
        print(f"{k}: {pth}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
