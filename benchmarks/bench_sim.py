"""Simulator benchmark: simulated seconds per wall second with all sensors on, and the expert's own
CR / UB on held-out test worlds (the reference a learned policy is compared with).

    python benchmarks/bench_sim.py [--test-worlds 6] [--minutes 2] [--skip-embedded]

Writes benchmarks/results/sim.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from mammoth.sim.config import load_config
from mammoth.sim.expert import Expert
from mammoth.sim.sim import MODALITIES, Simulator, reset_reason
from mammoth.sim.world import generate_world, split_seed


def drive(sim: Simulator, seconds: float, sample: list[str], seed: int = 0) -> dict:
    """Expert driving for ``seconds`` reading ``sample`` sensors at their rates; returns timing + metrics."""
    ex = Expert(sim, seed=seed)
    counts: dict[str, int] = {}

    def cb(m, t, d):
        counts[m] = counts.get(m, 0) + 1

    tick = 1.0 / float(sim.cfg.recorder.control_rate)
    t0 = time.perf_counter()
    c0 = time.process_time()
    for _ in range(round(seconds / tick)):
        v, w = ex.act()
        sim.set_command(v, w)
        evs = sim.advance(tick, callback=cb, sample=sample)
        if (reason := reset_reason(evs)) is not None:
            sim.reset_to_safe_pose(reason)
            ex.replan()
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    # CPU time (all threads, incl. llvmpipe's) is reported too: wall time depends on what else runs.
    return {"sim_seconds": seconds, "wall_seconds": wall, "sim_s_per_wall_s": seconds / wall, "cpu_seconds": cpu,
            "sim_s_per_cpu_s": seconds / cpu, "load_avg_1min": os.getloadavg()[0], "counts": counts,
            "metrics": sim.tracker.summary(), "events": sim.tracker.events_as_dicts()}


def throughput(seconds: float, overrides: dict, label: str) -> dict:
    seed, _biome = split_seed("test", 0)
    cfg = load_config("cluttered_forest", overrides)
    with Simulator(generate_world(seed, cfg=cfg), sensors=list(MODALITIES)) as sim:
        r = drive(sim, seconds, list(MODALITIES))
    s = cfg.sensors
    r.pop("events")
    r.update({"label": label, "world": f"test seed {seed} cluttered_forest",
              "sensors": {"rgb": [s.rgb.width, s.rgb.height, s.rgb.rate], "thermal": [s.thermal.width, s.thermal.height,
                          s.thermal.rate], "depth": s.depth.rate, "lidar_points_per_scan": s.lidar.points_per_scan,
                          "lidar_rate": s.lidar.rate, "imu_rate": s.imu.rate, "odom_rate": s.odom.rate}})
    print(f"[{label}] {r['sim_s_per_wall_s']:.2f} sim s / wall s, {r['sim_s_per_cpu_s']:.2f} sim s / CPU s "
          f"(load {r['load_avg_1min']:.1f})")
    return r


def pictures(out_dir: Path) -> dict:
    """Expert preview (map + day/night RGB/thermal strip) of a held-out world, and the map of a naive
    wandering policy in the env (collisions, trail departures, rough entries marked)."""
    from mammoth.sim.env import OffRoadEnv
    from mammoth.sim.maps import plot_run
    from mammoth.sim.preview import render_preview

    out: dict = {}
    for biome, i in (("clear_trail", 2), ("cluttered_forest", 0)):
        seed, _ = split_seed("test", i)
        p = render_preview(seed, biome, out_dir / f"sim_preview_{biome}", seconds=40.0, frames=5)
        out[biome] = {k: str(v) for k, v in p.items()}
    env = OffRoadEnv(biome="clear_trail", world_seed=split_seed("test", 2)[0], action="velocity")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    w = 0.0
    for _ in range(240):  # 2 minutes of a policy that wanders at 0.9 m/s
        w = float(np.clip(0.8 * w + rng.normal(0, 0.5), -1, 1))
        env.step(np.array([0.9, w], np.float32))
    out["naive_policy_map"] = str(plot_run(env.unwrapped.sim, out_dir / "sim_naive_policy_map.png"))
    out["naive_policy_metrics"] = env.unwrapped.sim.tracker.summary()
    env.close()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--test-worlds", type=int, default=6)
    ap.add_argument("--minutes", type=float, default=2.0, help="expert minutes per test world")
    ap.add_argument("--throughput-seconds", type=float, default=20.0)
    ap.add_argument("--skip-embedded", action="store_true")
    ap.add_argument("--skip-pictures", action="store_true")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "sim.json")
    a = ap.parse_args(argv)
    res: dict = {"host": {"python": sys.version.split()[0], "machine": platform.machine(),
                          "cpus": len(os.sched_getaffinity(0)), "gl": os.environ.get("MUJOCO_GL")}}
    res["throughput"] = [
        throughput(a.throughput_seconds, {}, "defaults: 160x120 RGB+thermal+depth, 24k-point lidar"),
        throughput(a.throughput_seconds, {"sensors.lidar.points_per_scan": 4000, "sensors.rgb.width": 128,
                                          "sensors.rgb.height": 96, "sensors.thermal.width": 128,
                                          "sensors.thermal.height": 96}, "embedded settings: 128x96, 4k-point lidar"),
    ]
    cfg0 = load_config()
    with Simulator(generate_world(split_seed("test", 0)[0], cfg=load_config("cluttered_forest")), sensors=["imu", "odom"]) as sim:
        r = drive(sim, a.throughput_seconds, ["imu", "odom"])
    res["throughput_physics_only"] = r["sim_s_per_wall_s"]
    print(f"[physics + imu/odom only] {r['sim_s_per_wall_s']:.1f} sim s / wall s")

    worlds = []
    for i in range(a.test_worlds):
        seed, biome = split_seed("test", i, cfg0)
        with Simulator(generate_world(seed, biome=biome), sensors=["imu", "odom"]) as sim:
            r = drive(sim, a.minutes * 60.0, [], seed=i)
        m = r["metrics"]
        worlds.append({"seed": seed, "biome": biome, **m, "events": r["events"]})
        print(f"[expert] test seed {seed} {biome}: CR={m['CR']:.2f}/min UB={m['UB']} ({m['UB_breakdown']}) "
              f"{m['distance_m']:.0f} m")
    mins = sum(w["autonomous_minutes"] for w in worlds)
    coll = sum(w["collisions"] for w in worlds)
    ub = sum(w["UB"] for w in worlds)
    res["expert_test_worlds"] = {
        "worlds": worlds, "autonomous_minutes": mins, "collisions": coll, "CR": coll / mins if mins else 0.0,
        "UB_total": ub, "UB_per_run": ub / max(len(worlds), 1), "UB_per_minute": ub / mins if mins else 0.0,
        "mean_speed_m_s": sum(w["distance_m"] for w in worlds) / (mins * 60) if mins else 0.0}
    print(f"[expert] overall CR={res['expert_test_worlds']['CR']:.3f}/min UB/run={res['expert_test_worlds']['UB_per_run']:.2f}")

    if not a.skip_embedded:
        from mammoth.sim.embedded import ensure_embedded_dataset

        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            ensure_embedded_dataset(d, progress=False)
            res["embedded_default_seconds"] = time.perf_counter() - t0
        ec = cfg0.embedded
        res["embedded_default_settings"] = {"minutes": ec.minutes, "worlds": ec.worlds}
        print(f"[embedded] default dataset generated + preprocessed in {res['embedded_default_seconds']:.0f} s")
    if not a.skip_pictures:
        res["pictures"] = pictures(a.out.parent)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=2, default=float))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
