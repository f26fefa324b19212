"""torch.compile of the heavy encoder parts (LiDAR BEV backbone, both EfficientNets' features) vs eager: MAMMOTH
training steps at batch 8, 48k points, fp32, alternated, same weights and mask draws; prints the first step (compile
time) and each later step, whose new mask draws may recompile (issue 13; results in benchmarks/results/SUMMARY.md).

    python benchmarks/compile_probe.py [REPEATS]
"""
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from framework.helpers import compose_config
from mammoth.data.dataset import collate
from mammoth.data.synthetic import SyntheticNavigationDataset
from mammoth.training.module import MammothModule, build_adamw

BATCH, POINTS, REPEATS = 8, 48_000, int(sys.argv[1]) if len(sys.argv) > 1 else 6
if REPEATS < 1:
    sys.exit(f"REPEATS must be >= 1 (got {REPEATS}): the medians need at least one timed step each")


def make(compiled: bool):
    torch.manual_seed(0)
    cfg = compose_config([])
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema).train()
    if compiled:
        enc = module.policy.encoders
        enc["lidar"].backbone = torch.compile(enc["lidar"].backbone, dynamic=True)
        for m in ("rgb", "thermal"):
            enc[m].features = torch.compile(enc[m].features, dynamic=True)
    opt = build_adamw(module.policy.parameters(), cfg.optim)
    return module, opt


ds = SyntheticNavigationDataset(BATCH, 4, 8, seed=0, points_per_scan=POINTS)
data = collate([ds[i] for i in range(BATCH)])
runs = {k: make(k == "compiled") for k in ("eager", "compiled")}


def step(name, seed):
    module, opt = runs[name]
    torch.manual_seed(seed)
    t = time.perf_counter()
    loss = module.losses(data)["loss"]
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return time.perf_counter() - t, float(loss.detach())


out = {"first_step": {}}
for name in runs:  # first step: compile time for the compiled one; same seed -> same masks, same init
    dt, loss = step(name, 123)
    out["first_step"][name] = {"s": round(dt, 1), "loss": loss}
    print(name, "first step", out["first_step"][name], flush=True)
times = {k: [] for k in runs}
for r in range(REPEATS):
    for name in runs:
        dt, _ = step(name, 1000 + r)
        times[name].append(dt)
        print(name, r, round(dt, 2), flush=True)
out["median_s"] = {k: round(statistics.median(v), 3) for k, v in times.items()}
out["samples_per_s"] = {k: round(BATCH / v, 2) for k, v in out["median_s"].items()}
out["times"] = times
print(json.dumps(out, indent=1))
