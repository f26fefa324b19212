"""Does the goal image steer a trained policy? ``mammoth-goal-probe RUN_DIR``.

Runs the module's own validation step over a run's held-out samples and reports what it measures about the
goal (:func:`mammoth.training.metrics.make_metrics`): the lateral correlation of the goal-conditioned pass
beside the goal-masked pass's, how far the goal moves the prediction (``goal_shift_m``) and whether it moves it
where the masked pass falls short of the label (``goal_shift_r``, ~0 for a policy that ignores its goal).
These are the ``val/goal_*`` figures a run logs from now on; the probe gives them for runs trained before, and
``--data-from OTHER_RUN`` scores a checkpoint on another run's held-out samples, so that two runs trained on
different data are compared on the same samples. Writes ``RUN_DIR/goal_probe[_on_<other>].json``.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any, Iterable, Mapping

import torch
from tqdm import tqdm

from mammoth.training.callbacks import atomic_write_text
from mammoth.training.run_dir import load_run, run_datamodule

#: the validation figures the probe reports (``val/`` names without the prefix)
REPORTED = ("goal_shift_r", "goal_shift_m", "goal_mean_lateral_r", "explore_mean_lateral_r", "ade", "explore_ade",
            "dist_r")


@torch.no_grad()
def goal_effect(module: Any, batches: Iterable[Mapping[str, torch.Tensor]], max_batches: int | None = None,
                desc: str = "goal probe") -> dict[str, float]:
    """The module's validation figures of :data:`REPORTED` over ``batches`` (fresh metrics, nothing logged)."""
    if not module.validate_explore:
        raise ValueError("the goal probe needs the goal-masked validation pass (validation.explore=true)")
    module.eval()
    module.val_metrics.reset()
    seen = 0
    for i, batch in enumerate(tqdm(batches, desc=desc, leave=False)):
        if max_batches is not None and i >= max_batches:
            break
        module.validation_step(batch, i)
        seen += 1
    if not seen:
        raise ValueError(f"{desc}: no batch to score")
    out = {}
    for name in REPORTED:
        metric = module.val_metrics[name]
        if metric.update_count:
            out[name] = float(metric.compute())
    out["batches"] = seen
    return out


def probe_goal(run_dir: str | Path, checkpoint: str | Path | None = None, data_from: str | Path | None = None,
               max_batches: int | None = None, weights: str = "ema") -> dict[str, Any]:
    """:func:`goal_effect` of a run's checkpoint (default ``checkpoints/last.ckpt``) on its own held-out samples
    or on those of ``data_from`` (another run directory)."""
    module, _, datamodule, ckpt = load_run(Path(run_dir), checkpoint, weights)
    if data_from is not None:
        datamodule = run_datamodule(data_from)
    figures = goal_effect(module, datamodule.val_dataloader(), max_batches)
    return {"run": str(run_dir), "checkpoint": str(ckpt), "weights": weights,
            "held_out_samples_of": str(data_from or run_dir), **figures}


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``mammoth-goal-probe``."""
    parser = argparse.ArgumentParser(prog="mammoth-goal-probe", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", help="a train.py run directory (holds config.yaml and checkpoints/)")
    parser.add_argument("--checkpoint", default=None, help="default: RUN_DIR/checkpoints/last.ckpt")
    parser.add_argument("--data-from", default=None, help="score on this run directory's held-out samples")
    parser.add_argument("--batches", type=int, default=None, help="at most this many held-out batches (default: all)")
    parser.add_argument("--weights", choices=("ema", "live"), default="ema")
    parser.add_argument("--out", default=None, help="default: RUN_DIR/goal_probe[_on_<data-from>].json")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    result = probe_goal(args.run_dir, args.checkpoint, args.data_from, args.batches, args.weights)
    suffix = f"_on_{Path(args.data_from).name}" if args.data_from else ""
    out = Path(args.out) if args.out else Path(args.run_dir) / f"goal_probe{suffix}.json"
    atomic_write_text(out, json.dumps(result, indent=2))
    shown = ", ".join(f"{k} {result[k]:.3f}" for k in REPORTED if k in result)
    print(f"{shown} ({result['batches']} held-out batches)\nwritten to {out}")


if __name__ == "__main__":
    main()
