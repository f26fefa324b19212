"""Is the temporal distance to the goal learnt, and where is it lost? A probe of the distance head.

The topological memory localises the robot and picks its subgoal by the distance head's prediction
(:mod:`mammoth.navigation.topomap`), so a head that predicts the labels' mean skips the map. ``mammoth-distance-probe
RUN_DIR`` loads a run's checkpoint and data config, encodes goal-conditioned samples (every available sensor and
the goal image) of training and held-out worlds and reports, against the label (frames between the current
observation and the goal):

* ``head``: the distance head's correlation and squared error on held-out and training samples, beside the
  labels' variance (the error of predicting their mean) and the spread of its predictions;
* ``context`` / ``goal_token``: ridge and MLP readouts (:func:`~mammoth.evaluation.context_probe.readouts`)
  fitted on the training samples' fused context and goal token, scored on the held-out ones: whether the
  distance reaches the fusion's output, and the goal encoder's;
* ``pixels``: the reference no network learns: the mean absolute difference between the current RGB frame
  and the goal image (one number, its correlation as it is), and readouts of ``pool x pool`` average-pooled
  differences. A learnt path that scores below it has not learnt what the images plainly show.

Writes ``RUN_DIR/distance_probe.json`` (``_untrained`` for the architecture at its initialisation).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from tqdm import tqdm

from mammoth.evaluation.context_probe import MLPSettings, pearson, readouts
from mammoth.training.callbacks import atomic_write_text
from mammoth.training.run_dir import load_run

log = logging.getLogger(__name__)


def pixel_difference_features(current: torch.Tensor, goal: torch.Tensor, pool: int) -> torch.Tensor:
    """``[B, 2 * C * pool^2 + 1]`` features of a current frame and a goal image ``[B, C, H, W]``: their
    ``pool x pool`` average-pooled absolute difference, the difference of their pooled images, and (last
    column) the mean absolute difference over the whole frame."""
    if current.shape != goal.shape or current.dim() != 4:
        raise ValueError(f"current {tuple(current.shape)} and goal {tuple(goal.shape)} must be equal [B, C, H, W]")
    if pool < 1:
        raise ValueError(f"pool {pool} must be >= 1")
    cur, gl = current.float(), goal.float()
    absdiff = torch.nn.functional.adaptive_avg_pool2d((cur - gl).abs(), pool).flatten(1)
    pooled = (torch.nn.functional.adaptive_avg_pool2d(cur, pool) - torch.nn.functional.adaptive_avg_pool2d(gl, pool))
    return torch.cat([absdiff, pooled.flatten(1), (cur - gl).abs().flatten(1).mean(1, keepdim=True)], 1)


@torch.no_grad()
def collect_goal_samples(policy: Any, loader: Any, max_batches: int | None, pool: int = 8,
                         desc: str = "distance probe") -> dict[str, torch.Tensor]:
    """For the goal-conditioned samples of ``loader`` (the first ``max_batches`` batches; None: all): the label
    ``label [N]``, the head's ``head [N]``, the fused context ``ctx [N, D]``, the goal token ``goal [N, D]`` and the
    :func:`pixel_difference_features` ``pix``."""
    rows: dict[str, list[torch.Tensor]] = {k: [] for k in ("label", "head", "ctx", "goal", "pix")}
    total = len(loader) if max_batches is None else min(len(loader), max_batches)
    rgb = policy.modalities.index("rgb") if "rgb" in policy.modalities else None
    for i, batch in enumerate(tqdm(loader, total=total, desc=desc, leave=False)):
        if i >= total:
            break
        g = policy.effective_goal_keep(batch, torch.ones_like(batch["goal_available"]))
        if not bool(g.any()):
            continue
        keep = policy.availability(batch)
        fused = policy.condition(batch, keep, g)
        current_keep = keep[:, rgb, -1] if rgb is not None else torch.zeros_like(g)
        goal_tok = policy.encode_goal(batch["rgb"][:, -1], batch["goal_rgb"], current_keep, g)
        rows["label"].append(batch["distance"][g].float())
        rows["head"].append(policy.distance_head(fused.context).squeeze(-1)[g].float())
        rows["ctx"].append(fused.context[g].float())
        rows["goal"].append(goal_tok[g].float())
        rows["pix"].append(pixel_difference_features(batch["rgb"][:, -1][g], batch["goal_rgb"][g], pool))
    if not rows["label"]:
        raise ValueError(f"{desc}: no goal-conditioned sample in {total} batches (a policy without a goal encoder, "
                         "or data without goal images?)")
    return {k: torch.cat(v) for k, v in rows.items()}


def head_figures(rows: Mapping[str, torch.Tensor]) -> dict[str, float]:
    """The head's correlation and error on ``rows``, beside the labels' variance (the mean predictor's error)."""
    err = rows["head"] - rows["label"]
    return {"r": pearson(rows["head"], rows["label"]), "mse": float((err ** 2).mean()),
            "label_var": float(rows["label"].var(unbiased=False)), "pred_std": float(rows["head"].std()),
            "label_std": float(rows["label"].std())}


def probe_distance(run_dir: str | Path, checkpoint: str | Path | None = None, train_batches: int = 100,
                   val_batches: int | None = None, lambdas: Sequence[float] = (1.0, 10.0, 100.0),
                   weights: str = "ema", untrained: bool = False, pool: int = 8,
                   mlp: MLPSettings = MLPSettings()) -> dict[str, Any]:
    """Probe one training run's distance head (see the module docstring); ``val_batches`` None: every
    held-out batch."""
    run = Path(run_dir)
    _, policy, datamodule, ckpt = load_run(run, checkpoint, weights, untrained)
    if policy.goal_encoder is None:
        raise ValueError(f"{run}: this policy has no goal encoder, so it predicts no distance to a goal")
    train = collect_goal_samples(policy, datamodule.train_dataloader(), train_batches, pool, "distance probe train")
    val = collect_goal_samples(policy, datamodule.val_dataloader(), val_batches, pool, "distance probe val")
    return {
        "run": str(run), "checkpoint": None if untrained else str(ckpt), "weights": "untrained" if untrained else weights,
        "samples": {"train": int(train["label"].numel()), "val": int(val["label"].numel())},
        "head": {"val": head_figures(val), "train": head_figures(train)},
        "context": readouts(train["ctx"], train["label"], val["ctx"], val["label"], lambdas, mlp),
        "goal_token": readouts(train["goal"], train["label"], val["goal"], val["label"], lambdas, mlp),
        "pixels": {"pool": pool, "mean_absdiff_val_r": pearson(val["pix"][:, -1], val["label"]),
                   **readouts(train["pix"], train["label"], val["pix"], val["label"], lambdas, mlp)},
    }


def _readout_text(r: Mapping[str, Any]) -> str:
    ridge = " / ".join(f"{v['val_r']:.2f}" for v in r["ridge"].values())
    return f"ridge {ridge}, MLP {r['mlp']['val_r']:.2f}"


def summary_line(result: Mapping[str, Any]) -> str:
    """The held-out figures of a :func:`probe_distance` result."""
    h = result["head"]["val"]
    return (f"held-out distance r ({result['samples']['val']} goal samples): head {h['r']:.2f} (mse {h['mse']:.1f} "
            f"against the labels' variance {h['label_var']:.1f}; predictions' std {h['pred_std']:.2f}, labels' "
            f"{h['label_std']:.2f})\n"
            f"readouts (ridge penalty {' / '.join(result['context']['ridge'])}): context {_readout_text(result['context'])}; "
            f"goal token {_readout_text(result['goal_token'])}\n"
            f"pixel reference: mean |current - goal| r {result['pixels']['mean_absdiff_val_r']:.2f}; "
            f"{result['pixels']['pool']}x{result['pixels']['pool']} pooled differences {_readout_text(result['pixels'])}")


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``mammoth-distance-probe``."""
    parser = argparse.ArgumentParser(prog="mammoth-distance-probe", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", help="a train.py run directory (holds config.yaml and checkpoints/)")
    parser.add_argument("--checkpoint", default=None, help="default: RUN_DIR/checkpoints/last.ckpt")
    parser.add_argument("--train-batches", type=int, default=100, help="training batches the readouts are fitted on")
    parser.add_argument("--val-batches", type=int, default=None, help="held-out batches scored (default: all)")
    parser.add_argument("--weights", choices=("ema", "live"), default="ema")
    parser.add_argument("--untrained", action="store_true", help="the same architecture at its initialisation")
    parser.add_argument("--pool", type=int, default=8, help="side of the pooled pixel-difference grid")
    parser.add_argument("--mlp-epochs", type=int, default=MLPSettings.epochs, help="epochs of the MLP readouts")
    parser.add_argument("--out", default=None, help="default: RUN_DIR/distance_probe[_untrained].json")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    result = probe_distance(args.run_dir, args.checkpoint, args.train_batches, args.val_batches, weights=args.weights,
                            untrained=args.untrained, pool=args.pool, mlp=MLPSettings(epochs=args.mlp_epochs))
    name = "distance_probe" + ("_untrained" if args.untrained else "")
    out = Path(args.out) if args.out else Path(args.run_dir) / f"{name}.json"
    atomic_write_text(out, json.dumps(result, indent=2))
    print(summary_line(result) + f"\nwritten to {out}")


if __name__ == "__main__":
    main()
