"""`make bench`: run the data, simulator and policy benchmarks one after another (each measures its own
figures side by side) and write benchmarks/results/SUMMARY.md with every figure, its goal and whether it is met.
Budget: under 10 minutes on 2 CPU cores."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"

RUNS = {
    "data": ["bench_data.py", "--seconds", "30", "--repeat", "2"],
    "sim": ["bench_sim.py", "--test-worlds", "3", "--minutes", "1", "--throughput-seconds", "10", "--skip-embedded",
            "--skip-pictures"],
    "policy": ["bench_policy.py", "--repeats", "14"],
}


def _row(figure: str, value: float, goal: str, met: bool | None) -> dict:
    return {"figure": figure, "value": value, "goal": goal, "met": met}


def collect() -> list[dict]:
    """The combined goals table from the three results files."""
    rows: list[dict] = []
    pol = json.loads((RESULTS / "policy.json").read_text()) if (RESULTS / "policy.json").is_file() else {}
    rows += pol.get("goals", [])
    train_rows = [r for r in pol.get("goals", []) if r["figure"].startswith("training samples/s, MAMMOTH")]
    train_sps = train_rows[0]["value"] if train_rows else None  # the 48k-point figure at its best precision
    if (RESULTS / "data.json").is_file():
        d = json.loads((RESULTS / "data.json").read_text())
        rows.append(_row("preprocessing, x real time (RGB+LiDAR 10 Hz, 48k points, IMU 200 Hz)",
                         round(d["preprocess_x_realtime"], 1), ">= 20x", d["preprocess_x_realtime"] >= 20))
        loader = max(d["loader_samples_per_s"].values()) if isinstance(d["loader_samples_per_s"], dict) else d["loader_samples_per_s"]
        met = None if train_sps is None else loader >= 3 * train_sps
        rows.append(_row("DataLoader samples/s (best setting)", round(loader, 1),
                         f">= 3x training step ({train_sps} samples/s)" if train_sps else ">= 3x training", met))
    if (RESULTS / "sim.json").is_file():
        s = json.loads((RESULTS / "sim.json").read_text())
        thr = s["throughput"][0] if isinstance(s["throughput"], list) else s["throughput"]
        rows.append(_row("simulator, sim s per wall s (all sensors)", round(thr["sim_s_per_wall_s"], 2), "(report)", None))
        worlds = s["expert_test_worlds"]["worlds"]
        minutes = sum(w["autonomous_minutes"] for w in worlds)
        cr = sum(w["collisions"] for w in worlds) / minutes if minutes else float("nan")
        ub = sum(w["UB"] for w in worlds) / minutes if minutes else float("nan")
        rows.append(_row("expert CR on held-out worlds (per min)", round(cr, 3), "near 0", cr < 0.2))
        rows.append(_row("expert UB on held-out worlds (per min)", round(ub, 3), "near 0", ub < 0.2))
    return rows


def write_summary(rows: list[dict], seconds: float) -> Path:
    lines = ["# Benchmark summary", "", f"Machine: this run's host; total wall time {seconds:.0f} s.", "",
             "| figure | value | goal | met |", "|---|---|---|---|"]
    for r in rows:
        met = "-" if r["met"] is None else ("yes" if r["met"] else "**no**")
        lines.append(f"| {r['figure']} | {r['value']} | {r['goal']} | {met} |")
    out = RESULTS / "SUMMARY.md"
    out.write_text("\n".join(lines) + "\n")
    return out


def main() -> int:
    RESULTS.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    failed = []
    for name, args in RUNS.items():
        print(f"== {name}: {' '.join(args)}", flush=True)
        stale = RESULTS / f"{name}.json"
        stale.unlink(missing_ok=True)  # a failed suite must not leave the last run's figures in the summary
        if subprocess.run([sys.executable, str(HERE / args[0]), *args[1:]]).returncode:
            failed.append(name)
    rows = collect() + [_row(f"{name} benchmark suite", "FAILED (see its output above)", "runs", False) for name in failed]
    out = write_summary(rows, time.perf_counter() - t0)
    print(out.read_text())
    print(f"written: {out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
