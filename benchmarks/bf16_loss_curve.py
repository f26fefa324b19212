"""bf16-mixed vs fp32 training: the loss curve of the same model, data, masks and noise over N steps.

    python benchmarks/bf16_loss_curve.py [--steps 300] [--batch 8] [--full] [--out benchmarks/results/bf16_loss_curve.json]

Two copies of one initialised MAMMOTH module train side by side, step by step, on the same synthetic batches
(a fixed pool cycled) with the same random seed before each step, so modality masks, diffusion noise and
stochastic depth are identical; one runs its forward under bf16 autocast (Lightning's ``bf16-mixed``), the
other in fp32. By default the model is shrunk (tests' small overrides, 32 x 32 images, 256 points) so a few
hundred steps take minutes on 2 cores; ``--full`` uses the paper-size model. Reports the loss curves (per
step and as 25-step means) and their gap; the figure that matters is whether the bf16 curve tracks fp32.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from framework.helpers import compose_config, small_model_overrides  # noqa: E402
from mammoth.data.dataset import collate  # noqa: E402
from mammoth.data.synthetic import SyntheticNavigationDataset  # noqa: E402
from mammoth.training.module import MammothModule, build_adamw  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--pool", type=int, default=16, help="distinct batches cycled")
    ap.add_argument("--full", action="store_true", help="paper-size model, 96 x 96 images, 6,000 points")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--lr", type=float, default=3e-4, help="constant learning rate (no schedule: short run)")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "bf16_loss_curve.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    size = 96 if args.full else 32
    ov = [] if args.full else [*small_model_overrides(), *(f"model.encoders.{m}.image_size={size}" for m in ("rgb", "thermal")),
                               f"model.goal.image_size={size}"]
    cfg = compose_config(ov)
    torch.manual_seed(0)
    ref = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema).train()
    mods = {"fp32": ref, "bf16-mixed": MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema).train()}
    mods["bf16-mixed"].load_state_dict(ref.state_dict())
    optim = {**cfg.optim, "lr": args.lr}
    opts = {k: build_adamw(m.policy.parameters(), optim) for k, m in mods.items()}
    ds = SyntheticNavigationDataset(args.pool * args.batch, 4, 8, image_size=size,
                                    points_per_scan=6000 if args.full else 256, seed=0)
    batches = [collate([ds[i * args.batch + j] for j in range(args.batch)]) for i in range(args.pool)]
    curves: dict[str, list[float]] = {k: [] for k in mods}
    secs: dict[str, float] = {k: 0.0 for k in mods}
    for step in range(args.steps):
        batch = batches[step % len(batches)]
        for name, m in mods.items():
            t = time.perf_counter()
            torch.manual_seed(1000 + step)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=name == "bf16-mixed"):
                loss = m.losses(batch)["loss"]
            opts[name].zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(m.policy.parameters(), 1.0)  # trainer.gradient_clip_val
            opts[name].step()
            m.ema.update(m.policy)
            secs[name] += time.perf_counter() - t
            curves[name].append(float(loss))
        if step % 25 == 24:
            print(f"step {step + 1}: " + "  ".join(f"{k} {statistics.mean(v[-25:]):.4f}" for k, v in curves.items()),
                  flush=True)
    w = 25
    means = {k: [round(statistics.mean(v[i:i + w]), 5) for i in range(0, len(v) - w + 1, w)] for k, v in curves.items()}
    gaps = [abs(a - b) / b for a, b in zip(means["bf16-mixed"], means["fp32"])]
    result = {"steps": args.steps, "batch": args.batch, "full_model": args.full, "lr": args.lr,
              "window_means": means, "max_relative_gap_of_window_means": round(max(gaps), 4),
              "last_window_relative_gap": round(gaps[-1], 4),
              "first_to_last_window": {k: [v[0], v[-1]] for k, v in means.items()},
              "seconds": {k: round(v, 1) for k, v in secs.items()}, "per_step_loss": curves}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(out)
    print(json.dumps({k: v for k, v in result.items() if k != "per_step_loss"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
