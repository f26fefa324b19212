"""Which loss term moves which part of the policy? Per-term gradient norms of a run's loss.

The loss (``mammoth.training.module``) adds weighted terms: ``alpha`` on the distance, ``(1 - alpha) * beta``
on the denoising loss, ``1 - beta`` on the MoE balance, and in the cpu recipe ``lambda_plan`` (plan regression)
and ``lambda_geometry``. A shared part (an encoder, the fusion) follows the terms whose weighted gradient
dominates it; a term far below the others there shapes nothing but its own head (AdamW normalises a head's
own gradient, so a small weight does not slow the head itself). ``mammoth-loss-balance RUN_DIR`` draws training
batches with the run's masks, backpropagates each term alone (the same forward pass) and reports, per term and
per part (each sensor encoder, the goal encoder, the fusion, the diffusion head, the distance head), the
gradient norm as it enters the loss (``weighted``) and per unit weight (``unweighted``), the mean over
batches. Use it to size a weight before a training run, not after. Writes ``RUN_DIR/loss_balance.json``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path
from typing import Any, Iterable, Mapping

import torch
from torch import nn

from mammoth.training.callbacks import atomic_write_text
from mammoth.training.module import loss_term_weights
from mammoth.training.run_dir import load_run

log = logging.getLogger(__name__)


def term_weights(loss_cfg: Mapping[str, Any], terms: Iterable[str]) -> dict[str, float]:
    """The weight each of ``terms`` (keys of ``MammothModule.losses``) carries in the total loss."""
    weights = loss_term_weights(loss_cfg)
    return {t: weights[t] for t in terms if t in weights}


def policy_parts(module: Any) -> dict[str, nn.Module]:
    """The parts of the policy whose gradients are reported: every sensor encoder, the goal encoder, the
    fusion, the diffusion head and the distance head."""
    p = module.policy
    parts: dict[str, nn.Module] = {f"encoder.{m}": enc for m, enc in p.encoders.items()}
    if p.goal_encoder is not None:
        parts["goal_encoder"] = p.goal_encoder
    parts |= {"fusion": p.fusion, "diffusion_head": p.head, "distance_head": p.distance_head}
    return parts


def _norm(part: nn.Module) -> float:
    grads = [q.grad.detach().double() for q in part.parameters() if q.grad is not None]
    return math.sqrt(float(sum((g ** 2).sum() for g in grads))) if grads else 0.0


def term_gradient_norms(module: Any, batch: Mapping[str, torch.Tensor]) -> dict[str, dict[str, float]]:
    """``{term: {part: norm}}``, unweighted: the gradient norm of each loss term alone on each policy part,
    for one batch and one draw of the modality and goal masks (one forward pass, one backward per term)."""
    terms = module.losses(batch)
    parts = policy_parts(module)
    out: dict[str, dict[str, float]] = {}
    names = [t for t in term_weights(module.hparams.loss, terms) if terms[t].requires_grad]
    for i, name in enumerate(names):
        module.zero_grad(set_to_none=True)
        terms[name].backward(retain_graph=i < len(names) - 1)
        out[name] = {part: _norm(m) for part, m in parts.items()}
    module.zero_grad(set_to_none=True)
    return out


def loss_balance(module: Any, batches: Iterable[Mapping[str, torch.Tensor]], seed: int = 0) -> dict[str, Any]:
    """Mean per-term gradient norms over ``batches`` (training mode, masks seeded by ``seed``), unweighted and
    multiplied by each term's weight in the loss."""
    module.train()
    torch.manual_seed(seed)
    per_batch = [term_gradient_norms(module, b) for b in batches]
    if not per_batch:
        raise ValueError("loss balance: no batch to measure")
    weights = term_weights(module.hparams.loss, per_batch[0])
    unweighted = {t: {part: sum(b[t][part] for b in per_batch) / len(per_batch) for part in per_batch[0][t]}
                  for t in per_batch[0]}
    return {"batches": len(per_batch), "weights": weights, "unweighted": unweighted,
            "weighted": {t: {part: v * weights[t] for part, v in parts.items()} for t, parts in unweighted.items()}}


def balance_table(result: Mapping[str, Any]) -> str:
    """The weighted norms as a text table, a row per term and a column per part."""
    weighted = result["weighted"]
    parts = list(next(iter(weighted.values())))
    width = {p: max(12, len(p) + 2) for p in parts}
    lines = ["term (weight)".ljust(22) + "".join(p.rjust(width[p]) for p in parts)]
    for term, norms in weighted.items():
        lines.append(f"{term} ({result['weights'][term]:.3g})".ljust(22)
                     + "".join(f"{norms[p]:.3g}".rjust(width[p]) for p in parts))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``mammoth-loss-balance``."""
    parser = argparse.ArgumentParser(prog="mammoth-loss-balance", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", help="a train.py run directory (holds config.yaml and checkpoints/)")
    parser.add_argument("--checkpoint", default=None, help="default: RUN_DIR/checkpoints/last.ckpt")
    parser.add_argument("--untrained", action="store_true", help="the same architecture at its initialisation")
    parser.add_argument("--batches", type=int, default=4, help="training batches averaged over")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="default: RUN_DIR/loss_balance[_untrained].json")
    args = parser.parse_args(argv)
    if args.batches < 1:
        parser.error(f"--batches {args.batches} must be >= 1")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    module, _, datamodule, ckpt = load_run(args.run_dir, args.checkpoint, "live", args.untrained)
    loader = datamodule.train_dataloader()
    batches = [b for _, b in zip(range(args.batches), loader)]
    result = {"run": str(args.run_dir), "checkpoint": None if args.untrained else str(ckpt),
              **loss_balance(module, batches, args.seed)}
    name = "loss_balance" + ("_untrained" if args.untrained else "")
    out = Path(args.out) if args.out else Path(args.run_dir) / f"{name}.json"
    atomic_write_text(out, json.dumps(result, indent=2))
    print(f"weighted gradient norm per loss term and policy part (mean of {result['batches']} training batches)\n"
          f"{balance_table(result)}\nwritten to {out}")


if __name__ == "__main__":
    main()
