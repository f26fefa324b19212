"""torch.compile of the heavy encoder parts (LiDAR BEV backbone, both EfficientNets' features) vs eager: MAMMOTH
training steps at batch 8, 48k points, fp32, alternated, same weights and mask draws; prints the first step (compile
time) and each later step, whose new mask draws may recompile (issue 13; results in benchmarks/results/SUMMARY.md).

    python benchmarks/compile_probe.py [REPEATS]
"""
import json
import statistics
import sys
import time

import torch
from bench_policy import training_step_fn  # run as a script, this folder is on the path

BATCH, POINTS, REPEATS = 8, 48_000, int(sys.argv[1]) if len(sys.argv) > 1 else 6
if REPEATS < 1:
    sys.exit(f"REPEATS must be >= 1 (got {REPEATS}): the medians need at least one timed step each")


def compile_encoders(module) -> None:
    enc = module.policy.encoders
    enc["lidar"].backbone = torch.compile(enc["lidar"].backbone, dynamic=True)
    for m in ("rgb", "thermal"):
        enc[m].features = torch.compile(enc[m].features, dynamic=True)


def timed(step, seed: int) -> tuple[float, float]:
    torch.manual_seed(seed)  # the same seed gives both runs the same mask draws
    t = time.perf_counter()
    loss = float(step())
    return time.perf_counter() - t, loss


if __name__ == "__main__":
    steps = {name: training_step_fn("mammoth", BATCH, POINTS, "32-true", seed=0,
                                    module_hook=compile_encoders if name == "compiled" else None)[0]
             for name in ("eager", "compiled")}
    out = {"first_step": {}}
    for name, step in steps.items():  # first step: compile time for the compiled one; same init, same masks
        dt, loss = timed(step, 123)
        out["first_step"][name] = {"s": round(dt, 1), "loss": loss}
        print(name, "first step", out["first_step"][name], flush=True)
    times = {k: [] for k in steps}
    for r in range(REPEATS):
        for name, step in steps.items():
            dt, _ = timed(step, 1000 + r)
            times[name].append(dt)
            print(name, r, round(dt, 2), flush=True)
    out["median_s"] = {k: round(statistics.median(v), 3) for k, v in times.items()}
    out["samples_per_s"] = {k: round(BATCH / v, 2) for k, v in out["median_s"].items()}
    out["times"] = times
    print(json.dumps(out, indent=1))
