"""Export a policy as frozen TorchScript components for a robot computer (and a faster CPU backend here).

The policy is cut where the runtime caches: one module per frame encoder (``[1, C, 96, 96]`` uint8 image,
``[P, 4]`` scan or ``[1, 1]`` speed -> token), the goal encoder (current + goal image -> token), ``fuse``
(frame tokens ``[B, M, K, D]`` + masks + goal token -> context ``[B, D]``), ``sample`` (context ``[1, D]`` +
explicit noise -> trajectories, costs, chosen index; the head in its exact dense-map form,
:class:`~mammoth.models.heads.dense_sampler.DenseSampler`) and ``distance``. Each is traced (and all but
``sample`` frozen) and saved to a folder with a ``manifest.json``; :class:`TracedBackend` loads them and
plugs into the :class:`~mammoth.navigation.navigator.Navigator`, so a robot needs torch and this package
only. ``mixed_bf16`` (opt-in, not exact) traces the LiDAR BEV backbone and the MoE experts in bf16.

Tracing bakes Python integers into the graph. The only data-dependent sizes on the policy's path are the
MoE's per-expert groups, which ``SparseMoE._experts_sparse`` gathers with ``nonzero`` under a trace, so that
the trace sizes them at run time and computes only the chosen (token, expert) pairs (tested: a trace
evaluated on tokens routed differently from its example input equals the eager fusion). ``fuse`` is traced from :class:`StaticFusion`, the fusion without the
training-only routing statistics; everything else is traced from the policy's own modules.
The round trip is tested: same context and noise -> same trajectories (1e-4 m) as ``policy.predict``.

The same components as ``torch.export`` programs and ONNX models (ONNX Runtime backend): see
:mod:`mammoth.navigation.onnx_backend`; :class:`ComponentBackend` is what all three backends share, and
``mammoth-export`` (:func:`main`) writes any of the three formats from a checkpoint.
"""

from __future__ import annotations

import copy
import json
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mammoth.models.fusion.moe import SparseMoE
from mammoth.models.fusion.transformer import FusionTransformer, pool_tokens
from mammoth.models.heads.dense_sampler import DenseSampler
from mammoth.models.policy import IMAGE_MODALITIES, MammothPolicy

COMPONENTS = ("fuse", "sample", "distance")


# ------------------------------------------------------------------------------------------ traceable pieces
class StaticMoE(nn.Module):
    """``SparseMoE`` inference without the routing statistics (training-only outputs).

    With ``bf16`` the expert weights are stored and multiplied in bfloat16 (AMX on this CPU) while routing,
    gating and the sum over a token's experts stay fp32: at one robot step the layer is bound by reading
    16 experts' weights from memory, which bf16 halves (accuracy against fp32 in the benchmark).
    """

    def __init__(self, moe: SparseMoE, bf16: bool = False) -> None:
        super().__init__()
        self.moe, self.bf16 = moe, bf16
        if bf16:
            for name in ("w1", "b1", "w2", "b2"):
                self.register_buffer(f"{name}_bf16", getattr(moe, name).detach().to(torch.bfloat16))

    def forward(self, x: torch.Tensor, router_ids: torch.Tensor) -> torch.Tensor:
        moe = self.moe
        if moe.num_routers == 1:
            router_ids = torch.zeros_like(router_ids)
        topk_idx, gates, _, _ = moe.route(x, router_ids)
        if not self.bf16:
            if torch.compiler.is_compiling():  # torch.export: the pair count is a run-time size there too
                return moe._experts_gathered(x, topk_idx, gates)
            return moe._experts_sparse(x, topk_idx, gates)
        weights = (self.w1_bf16, self.b1_bf16, self.w2_bf16, self.b2_bf16)
        return moe._experts_gathered(x, topk_idx, gates, weights=weights)


class StaticFusion(nn.Module):
    """``policy.assemble`` + ``policy.fusion`` on ``[B, M, K, D]`` frame tokens, traceable."""

    def __init__(self, policy: MammothPolicy, bf16_experts: bool = False) -> None:
        super().__init__()
        self.policy = policy
        f = policy.fusion
        self.moes = nn.ModuleList(
            [StaticMoE(layer.ffn, bf16_experts) for layer in f.layers if isinstance(layer.ffn, SparseMoE)]
        ) if isinstance(f, FusionTransformer) else nn.ModuleList()

    def forward(self, frame_tokens: torch.Tensor, keep: torch.Tensor, goal_tok: torch.Tensor, goal_keep: torch.Tensor) -> torch.Tensor:
        p = self.policy
        tokens, valid = p.assemble([frame_tokens[:, i] for i in range(frame_tokens.shape[1])], goal_tok, keep, goal_keep)
        f = p.fusion
        if not isinstance(f, FusionTransformer):  # concat, NoMaD's fusion: traceable as they are
            return f(tokens, valid, p.router_ids).context
        x = tokens * valid.unsqueeze(-1)
        moe_i = 0
        for layer in f.layers:
            h = layer.norm1(x)
            attn, _ = layer.attn(h, h, h, key_padding_mask=~valid, need_weights=False)
            x = (x + attn) * valid.unsqueeze(-1)
            h = layer.norm2(x)
            idx = valid.nonzero(as_tuple=True)
            if isinstance(layer.ffn, SparseMoE):
                y_valid = self.moes[moe_i](h[idx], p.router_ids.expand_as(valid)[idx])
                moe_i += 1
            else:
                y_valid = layer.ffn(h[idx])
            y = torch.zeros_like(x)
            y[idx] = y_valid.to(y.dtype)
            x = x + y
        return pool_tokens(f.norm(x), valid, f.pooling)


class _Sampler(nn.Module):
    """``predict_from_context`` without the distance: context ``[1, D]`` + noise -> (traj, costs, index),
    sampling with the head's :class:`~mammoth.models.heads.dense_sampler.DenseSampler` form."""

    def __init__(self, policy: MammothPolicy, num_samples: int) -> None:
        super().__init__()
        self.policy, self.num_samples = policy, num_samples
        self.sampler = DenseSampler(policy.head, policy.horizon)

    def forward(self, context: torch.Tensor, noise: torch.Tensor):
        p = self.policy
        z = self.sampler(context, noise)
        waypoints, costs = p.codec.decode(z)
        idx = p.rank(waypoints, costs)
        if costs is None:
            costs = torch.zeros_like(waypoints[..., 0])
        return waypoints, costs, idx


class _Distance(nn.Module):
    def __init__(self, policy: MammothPolicy) -> None:
        super().__init__()
        self.head = policy.distance_head

    def forward(self, context: torch.Tensor) -> torch.Tensor:
        return self.head(context).squeeze(-1)


class _Image(nn.Module):
    """An image encoder fed channels-last (oneDNN's native layout: no reorder per convolution)."""

    def __init__(self, enc: nn.Module, channels_last: bool) -> None:
        super().__init__()
        self.enc, self.channels_last = enc, channels_last

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if self.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        return self.enc(images)


class _Lidar(nn.Module):
    """One scan -> token. With ``bf16`` the BEV backbone (the step's most arithmetic-heavy part, ~0.8 GFLOP)
    runs in bfloat16 on a bf16 copy of its weights; pillarisation, pooling and projection stay fp32."""

    def __init__(self, enc: nn.Module, bf16: bool = False) -> None:
        super().__init__()
        self.enc = enc  # its BEV canvas is a permuted NHWC buffer already: channels-last fits it
        self.backbone_bf16 = copy.deepcopy(enc.backbone).to(torch.bfloat16) if bf16 else None

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if self.backbone_bf16 is None:
            return self.enc(points, torch.zeros(points.shape[0], dtype=torch.long), 1)
        bev = self.enc.bev(points, torch.zeros(points.shape[0], dtype=torch.long), 1)
        return self.enc.pool(self.backbone_bf16(bev.to(torch.bfloat16)).float())


class _Goal(nn.Module):
    def __init__(self, enc: nn.Module, channels_last: bool) -> None:
        super().__init__()
        self.enc, self.channels_last = enc, channels_last

    def forward(self, current: torch.Tensor, goal: torch.Tensor, current_keep: torch.Tensor) -> torch.Tensor:
        current = current * current_keep.view(-1, 1, 1, 1).to(current.dtype)
        stacked = torch.cat([current, goal], dim=1)
        if self.channels_last:
            stacked = stacked.contiguous(memory_format=torch.channels_last)
        return self.enc(stacked)


def _trace(module: nn.Module, example: tuple, freeze: bool = True) -> torch.jit.ScriptModule:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer and deprecation chatter; the round-trip test is the check
        traced = torch.jit.trace(module.eval(), example, check_trace=False)
        return torch.jit.freeze(traced) if freeze else traced


def _example_points(n: int = 512) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(n, 4, generator=g)
    return pts * torch.tensor([20.0, 30.0, 3.0, 1.0]) - torch.tensor([0.0, 15.0, 1.5, 0.0])


def _conv_copy(module: nn.Module, channels_last: bool) -> nn.Module:
    """A channels-last copy of a convolutional encoder (the policy itself is left untouched)."""
    return copy.deepcopy(module).to(memory_format=torch.channels_last) if channels_last else module


def trace_policy(policy: MammothPolicy, num_samples: int = 8, image_size: int = 96,
                 channels_last: bool = True, mixed_bf16: bool = False) -> tuple[dict[str, Any], dict]:
    """Trace and freeze every component; returns ``(modules, manifest)``.

    ``mixed_bf16``: the LiDAR BEV backbone and the MoE expert weights in bfloat16 (see :class:`_Lidar`,
    :class:`StaticMoE`); everything else, the heads included, stays fp32. Not exact: its effect on the
    trajectories is measured in benchmarks/bench_policy.py and bounded in the tests.
    """
    policy = policy.eval()
    cl = channels_last
    s, d, k = image_size, policy.embed_dim, policy.context
    mods: dict[str, Any] = {}
    with torch.no_grad():
        for m in policy.modalities:
            enc = policy.encoders[m]
            if m in IMAGE_MODALITIES:
                ch = 3 if m == "rgb" else 1
                mods[f"enc_{m}"] = _trace(_Image(_conv_copy(enc, cl), cl), (torch.zeros(1, ch, s, s, dtype=torch.uint8),))
            elif m == "lidar":
                mods["enc_lidar"] = _trace(_Lidar(_conv_copy(enc, cl), mixed_bf16), (_example_points(),))
            else:
                mods[f"enc_{m}"] = _trace(enc, (torch.zeros(1, 1),))
        if policy.goal_encoder is not None:
            img = torch.zeros(1, 3, s, s, dtype=torch.uint8)
            mods["goal"] = _trace(_Goal(_conv_copy(policy.goal_encoder, cl), cl), (img, img, torch.ones(1, dtype=torch.bool)))
        n = len(policy.modalities)
        ex = (torch.randn(2, n, k, d), torch.ones(2, n, k, dtype=torch.bool), torch.randn(2, d), torch.ones(2, dtype=torch.bool))
        mods["fuse"] = _trace(StaticFusion(policy, bf16_experts=mixed_bf16), ex)
        noise = torch.randn(policy.head.noise_shape_steps, num_samples, policy.horizon, policy.codec.dim)
        # traced, not frozen: with torch 2.14 the frozen DenseSampler graph fails at run time with a wrong view
        # shape (a freeze pass rewrites its addmm chains); traced alone it runs ~3.5x faster than the frozen U-Net
        mods["sample"] = _trace(_Sampler(policy, num_samples), (torch.randn(1, d), noise), freeze=False)
        mods["distance"] = _trace(_Distance(policy), (torch.randn(2, d),))
    manifest = {"format": "mammoth-torchscript-v1", **policy_manifest(policy, num_samples, s),
                "channels_last": cl, "mixed_bf16": mixed_bf16}
    return mods, manifest


def policy_manifest(policy: MammothPolicy, num_samples: int, image_size: int) -> dict:
    """What a :class:`ComponentBackend` needs to know about the exported policy (every export format)."""
    return {
        "modalities": list(policy.modalities), "context": policy.context, "embed_dim": policy.embed_dim,
        "horizon": policy.horizon, "action_dim": policy.codec.dim, "noise_steps": policy.head.noise_shape_steps,
        "num_samples": num_samples, "image_size": image_size, "has_goal_encoder": policy.goal_encoder is not None,
        "heuristic": policy.codec.heuristic, "ranking": policy.ranking, "lidar_range": _lidar_range(policy),
        "empty_lidar_token": _empty_lidar_token(policy),
    }


def _empty_lidar_token(policy: MammothPolicy) -> list | None:
    """Token of a scan with no point in range (the traced encoder assumes at least one)."""
    if "lidar" not in policy.modalities:
        return None
    with torch.no_grad():
        tok = policy.encoders["lidar"](torch.zeros(0, 4), torch.zeros(0, dtype=torch.long), 1)[0]
    return [float(v) for v in tok]


def _lidar_range(policy: MammothPolicy) -> list | None:
    enc = policy.encoders["lidar"] if "lidar" in policy.modalities else None
    return [list(enc.x_range), list(enc.y_range), list(enc.z_range)] if enc is not None else None


def export_policy(policy: MammothPolicy, out_dir: str | Path, num_samples: int = 8, image_size: int = 96,
                  channels_last: bool = True, mixed_bf16: bool = False) -> Path:
    """Write the frozen TorchScript components and ``manifest.json`` to ``out_dir``; returns the folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mods, manifest = trace_policy(policy, num_samples, image_size, channels_last, mixed_bf16)
    for name, mod in mods.items():
        torch.jit.save(mod, str(out / f"{name}.pt"))
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return out


class ComponentBackend:
    """A :class:`~mammoth.navigation.navigator.PolicyBackend` over exported components: ``modules`` maps each
    component name (``enc_<modality>``, ``goal``, ``fuse``, ``sample``, ``distance``) to a callable on torch
    tensors with the signature of the module it was exported from. The TorchScript, ``torch.export`` and ONNX
    Runtime backends differ only in what those callables are."""

    def __init__(self, modules: dict[str, Any], manifest: dict) -> None:
        self.m, self.manifest = modules, manifest
        self.modalities = list(manifest["modalities"])
        for key in ("context", "embed_dim", "horizon", "action_dim", "noise_steps", "num_samples"):
            setattr(self, key, int(manifest[key]))
        self.has_goal_encoder, self.heuristic = bool(manifest["has_goal_encoder"]), bool(manifest["heuristic"])
        self.lidar_range = manifest.get("lidar_range")
        empty = manifest.get("empty_lidar_token")
        self.empty_lidar_token = torch.tensor(empty, dtype=torch.float32) if empty is not None else None

    def _points_in_range(self, points: torch.Tensor) -> int:
        (x0, x1), (y0, y1), (z0, z1) = self.lidar_range
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        return int(((x >= x0) & (x < x1) & (y >= y0) & (y < y1) & (z >= z0) & (z < z1)).sum())

    def encode_frame(self, modality: str, frame: torch.Tensor) -> torch.Tensor:
        if modality == "lidar":
            if self._points_in_range(frame) == 0:  # traced with points present: an empty canvas is a constant
                return self.empty_lidar_token.clone()
            return self.m["enc_lidar"](frame)[0]
        if modality == "velocity":
            return self.m["enc_velocity"](frame.reshape(1, 1))[0]
        return self.m[f"enc_{modality}"](frame[None])[0]

    def encode_goal(self, current: torch.Tensor, goal: torch.Tensor, current_keep: bool) -> torch.Tensor:
        return self.encode_goals(current, goal[None], current_keep)[0]

    def encode_goals(self, current: torch.Tensor, goals: torch.Tensor, current_keep: bool) -> torch.Tensor:
        n = goals.shape[0]
        keep = torch.full((n,), bool(current_keep))
        return self.m["goal"](current[None].expand(n, -1, -1, -1), goals, keep)

    def fuse(self, frame_tokens, keep, goal_tok, goal_keep) -> torch.Tensor:
        return self.m["fuse"](frame_tokens, keep, goal_tok, goal_keep)

    def sample(self, context, noise):
        traj, costs, idx = self.m["sample"](context, noise)
        return traj, costs if self.heuristic else None, idx

    def distance(self, context) -> torch.Tensor:
        return self.m["distance"](context)


class TracedBackend(ComponentBackend):
    """The frozen TorchScript components (``inference.backend=traced``)."""

    @classmethod
    def from_policy(cls, policy: MammothPolicy, num_samples: int = 8, image_size: int = 96,
                    channels_last: bool = True, mixed_bf16: bool = False) -> TracedBackend:
        mods, manifest = trace_policy(policy, num_samples, image_size, channels_last, mixed_bf16)
        return cls(mods, manifest)

    @classmethod
    def load(cls, folder: str | Path) -> ComponentBackend:
        """Load an export folder. A folder written by the ONNX or ``torch.export`` export
        (:mod:`mammoth.navigation.onnx_backend`) loads its own backend, so that every caller that takes an
        export folder (``mammoth-replay``, ``mammoth-ros2``) runs any of the three formats."""
        folder = Path(folder)
        manifest = json.loads((folder / "manifest.json").read_text())
        if manifest.get("format", "mammoth-torchscript-v1") != "mammoth-torchscript-v1":
            from mammoth.navigation.onnx_backend import load_backend

            return load_backend(folder)
        mods = {p.stem: torch.jit.load(str(p), map_location="cpu") for p in folder.glob("*.pt")}
        return cls(mods, manifest)


# ------------------------------------------------------------------------------------------ command line
FORMATS = ("torchscript", "onnx", "export")


def main(argv: list[str] | None = None) -> int:
    """``mammoth-export CKPT OUT [--format torchscript|onnx|export]``: write an export folder that
    ``TracedBackend.load`` / ``mammoth-replay`` / ``mammoth-ros2`` (and ``onnx_backend.load_backend``) run."""
    import argparse

    ap = argparse.ArgumentParser(prog="mammoth-export", description=(main.__doc__ or "").split("\n")[0])
    ap.add_argument("checkpoint", help="mammoth checkpoint (.ckpt); its EMA policy is exported")
    ap.add_argument("out", help="output folder (component files + manifest.json)")
    ap.add_argument("--format", choices=FORMATS, default="torchscript",
                    help="torchscript (frozen traced components), onnx (ONNX Runtime: inference.backend=onnx) or "
                         "export (torch.export programs, .pt2)")
    ap.add_argument("--num-samples", type=int, default=8, help="candidate trajectories per step (fixed in the export)")
    ap.add_argument("--image-size", type=int, default=96)
    ap.add_argument("--mixed-bf16", action="store_true", help="torchscript only: LiDAR backbone + MoE experts in bf16")
    ap.add_argument("--no-channels-last", action="store_true", help="torchscript only: keep NCHW encoders")
    args = ap.parse_args(argv)
    if args.mixed_bf16 and args.format != "torchscript":
        ap.error("--mixed-bf16 is a TorchScript option (the onnx and export formats are exact fp32)")
    from mammoth.training.module import load_eval_policy

    policy = load_eval_policy(args.checkpoint)
    if args.format == "torchscript":
        out = export_policy(policy, args.out, args.num_samples, args.image_size, not args.no_channels_last,
                            args.mixed_bf16)
    else:
        from mammoth.navigation.onnx_backend import export_onnx, export_program

        fn = export_onnx if args.format == "onnx" else export_program
        out = fn(policy, args.out, args.num_samples, args.image_size)
    print(json.dumps({"format": args.format, "out": str(out), "files": sorted(p.name for p in Path(out).iterdir())}))
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main())
