"""The policy step as ``torch.export`` programs and ONNX models, and an ONNX Runtime backend for the Navigator.

The cut is the TorchScript export's (:mod:`mammoth.navigation.export`): one component per frame encoder
(``enc_<modality>``), the goal encoder (``goal``), ``fuse``, ``sample`` and ``distance``, each captured by
``torch.export.export`` from the same wrapper modules the trace uses, with dynamic sizes where the runtime
varies them (LiDAR points, number of goals, fusion/distance batch) and run-time sizes where the data decides
them (the fusion's valid tokens and the MoE's per-expert groups, ``nonzero`` in the graph). Two formats come
from one capture:

* ``torch.export`` (``format: mammoth-export-v1``): each ``ExportedProgram`` saved with ``torch.export.save``
  as ``<component>.pt2``; :class:`ExportedProgramBackend` runs their ``module()``. The portable artifact for
  AOTInductor / ExecuTorch pipelines; here it runs about as fast as eager.
* ONNX (``format: mammoth-onnx-v1``): ``torch.onnx.export(program, dynamo=True)`` (opset 18, onnxscript
  optimiser) as ``<component>.onnx``; :class:`OnnxBackend` runs one ``onnxruntime.InferenceSession`` per
  component on the CPU execution provider in fp32 (``inference.backend=onnx``).

Differences from the traced components, each exact in fp32 up to rounding:

* LiDAR: the encoder crops the scan by boolean indexing and branches on an empty crop, which a graph
  cannot carry. :class:`StaticLidar` keeps every point and sends the out-of-range ones to an extra dump cell
  that is dropped before the backbone (static shapes, no branch; a scan with no point in range gives the
  empty canvas by itself), with ``index_add`` for ``bincount`` (no ONNX op), the folded pillar net, and the
  pillar max as ``index_reduce`` (one ``ScatterND(reduction=max)`` over rows in ONNX).
* ``sample``: the diffusion loop (10 steps for the DDPM head) is unrolled into the graph, as in the trace
  (one runtime call per step, the head's own update rule; it is what makes the ONNX export take tens of
  seconds), over the DenseSampler's maps in :class:`FlatSampler`'s layout: FiLM and GroupNorm as same-shape
  element-wise ops on the flat signal and Mish without ``Softplus``, which ONNX Runtime runs 1.6x faster.
* Convolutional encoders are exported in the default (NCHW) layout: ONNX Runtime picks its own.

Tested: ONNX and ``torch.export`` round trips give ``policy.predict``'s trajectories for the same noise
(1e-4 m), the Navigator runs with ``inference.backend=onnx``; speed beside eager and traced in
``benchmarks/bench_policy.py``.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from mammoth.models.heads.dense_sampler import DenseSampler
from mammoth.models.policy import IMAGE_MODALITIES, MammothPolicy
from mammoth.navigation.config import as_plain
from mammoth.navigation.export import (
    ComponentBackend,
    StaticFusion,
    _Distance,
    _example_points,
    _Goal,
    _Image,
    _Sampler,
    policy_manifest,
)

ONNX_FORMAT = "mammoth-onnx-v1"
PROGRAM_FORMAT = "mammoth-export-v1"
OPSET = 18  # ScatterElements with reduction="max" (the pillar max) needs 18


class StaticLidar(nn.Module):
    """PointPillars at inference with static shapes: ``points [P, 4]`` -> token ``[1, D]``.

    The same function as ``PointPillarsEncoder(points, zeros, 1)`` in eval mode (its folded pillar net): out-of-
    range and non-finite points are routed to a dump cell ``ncell`` (weight 0 in the pillar means) instead of
    being cropped away, and that cell is dropped from the canvas. With no point in range every cell is empty:
    ``relu(-inf + finite) = 0``, the eager encoder's zero canvas.
    """

    def __init__(self, enc: nn.Module) -> None:
        super().__init__()
        self.enc = enc

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        e = self.enc
        points = points.float()
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        keep = (torch.isfinite(points).all(dim=1)
                & (x >= e.x_range[0]) & (x < e.x_range[1]) & (y >= e.y_range[0]) & (y < e.y_range[1])
                & (z >= e.z_range[0]) & (z < e.z_range[1]))
        pts = torch.where(keep.unsqueeze(1), points, torch.zeros_like(points))
        ncell = e.ny * e.nx
        ix = ((pts[:, 0] - e.x_range[0]) / e.vx).long().clamp(0, e.nx - 1)
        iy = ((pts[:, 1] - e.y_range[0]) / e.vy).long().clamp(0, e.ny - 1)
        cell = torch.where(keep, iy * e.nx + ix, torch.full_like(ix, ncell))
        counts = pts.new_zeros(ncell + 1).index_add(0, cell, keep.to(pts.dtype))
        sums = pts.new_zeros(ncell + 1, 3).index_add(0, cell, pts[:, :3])
        mean = (sums / counts.clamp_min(1.0).unsqueeze(1))[:ncell]
        # the folded pillar net (PointPillarsEncoder._pillars_folded): per point a 4-wide map, then the max
        w, bn = e.pfn.weight, e.pfn_norm
        s = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        t = bn.bias - bn.running_mean * s
        a = torch.stack([w[:, 0] + w[:, 4] + w[:, 7], w[:, 1] + w[:, 5] + w[:, 8], w[:, 2] + w[:, 6], w[:, 3]], 1)
        u = pts @ (a * s.unsqueeze(1)).t()
        # the max per pillar over rows: index_reduce, exported as one ScatterND(reduction=max) (_index_reduce_max);
        # scatter_reduce over the expanded [P, C] index became a ScatterElements 13x slower in ONNX Runtime
        top = u.new_full((ncell + 1, e.pillar_channels), float("-inf"))
        top = top.index_reduce(0, cell, u, "amax", include_self=True)[:ncell]
        cells = torch.arange(ncell, device=points.device)
        centre_x = ((cells % e.nx).to(pts.dtype) + 0.5) * e.vx + e.x_range[0]
        centre_y = ((cells // e.nx).to(pts.dtype) + 0.5) * e.vy + e.y_range[0]
        per_cell = torch.cat([mean, centre_x.unsqueeze(1), centre_y.unsqueeze(1), torch.ones_like(centre_x).unsqueeze(1)], 1)
        w_pillar = torch.cat([-(w[:, 4:9] * s.unsqueeze(1)).t(), t.unsqueeze(0)], 0)
        canvas = torch.relu(torch.addmm(top, per_cell, w_pillar))
        bev = canvas.view(1, e.ny, e.nx, -1).permute(0, 3, 1, 2)
        return e.pool(e.backbone(bev))


def mish(x: torch.Tensor) -> torch.Tensor:
    """``x * tanh(softplus(x))`` as ``x * w / (w + 2)`` with ``w = e^x (e^x + 2)`` (the same function: tanh of
    ``log(1 + n)`` is ``((1 + n)^2 - 1) / ((1 + n)^2 + 1)``), ``x`` clamped at 20 inside the exponential, where
    the ratio is 1 in fp32. Within 1e-6 of ``F.mish`` over [-100, 100]; in ONNX Runtime five vectorised
    element-wise kernels instead of ``Softplus`` (scalar, ~12 ns an element: ~10 ms of a sampling run)."""
    n = torch.exp(torch.clamp(x, max=20.0))
    w = n * (n + 2.0)
    return x * (w / (w + 2.0))


class _FlatNorm(nn.Module):
    """``DenseSampler``'s GroupNorm + Mish on the flat ``[N, C*T]`` signal with ONNX Runtime-friendly shapes:
    statistics over ``[N, G, C/G*T]`` views (the exported ``group_norm`` multiplied ``[N, C, T]`` by a ``[C, 1]``
    unit weight: broadcasts over a 2-long inner dimension, ~30 us each) and the affine on ``[C*T]`` rows."""

    def __init__(self, gnm: nn.Module) -> None:
        super().__init__()
        gn, t = gnm.gn, gnm.length
        self.groups, self.eps = gn.num_groups, gn.eps
        self.register_buffer("weight", gn.weight.detach().repeat_interleave(t).clone())
        self.register_buffer("bias", gn.bias.detach().repeat_interleave(t).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = x.view(x.shape[0], self.groups, -1)
        d = h - h.mean(-1, keepdim=True)
        h = (d * torch.rsqrt((d * d).mean(-1, keepdim=True) + self.eps)).flatten(1)
        return mish(torch.addcmul(self.bias, h, self.weight))


class FlatSampler(nn.Module):
    """:class:`~mammoth.models.heads.dense_sampler.DenseSampler`'s sampling loop laid out for ONNX Runtime: the
    same dense maps, step table and head update, with every FiLM scale and bias expanded to the flat
    ``[N, C*T]`` layout once per run (one gather of the context part; the step part is a constant table), so
    that FiLM and the GroupNorm affine are same-shape element-wise ops (:class:`_FlatNorm`), and :func:`mish`.
    Measured at the paper's head, one thread: 39 ms -> 24 ms a run in ONNX Runtime (traced DenseSampler: 24)."""

    def __init__(self, dense: DenseSampler) -> None:
        super().__init__()
        self.dense = dense
        self.blocks = [*dense.down, *dense.mid, *dense.up]
        self.norms = nn.ModuleList([nn.ModuleList([_FlatNorm(b.norm1), _FlatNorm(b.norm2)]) for b in self.blocks])
        self.final_norm = _FlatNorm(dense.final_norm)
        cols, start, off = [], 0, 0
        self.spans: list[tuple[int, int]] = []  # per block: offset of its [scale | bias] in the flat FiLM, C*T
        for b in self.blocks:
            c, t = b.c_out, b.length
            cols += [torch.arange(start, start + c).repeat_interleave(t),
                     torch.arange(start + c, start + 2 * c).repeat_interleave(t)]
            self.spans.append((off, c * t))
            start, off = start + 2 * c, off + 2 * c * t
        index = torch.cat(cols)
        self.register_buffer("film_index", index)
        self.register_buffer("film_step_flat", dense.film_step[:, index].contiguous())

    def _block(self, i: int, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        b, (norm1, norm2), (o, w) = self.blocks[i], self.norms[i], self.spans[i]
        h = norm1(b.conv1(x))
        h = torch.addcmul(film[:, o + w:o + 2 * w], h, film[:, o:o + w])
        h = norm2(b.conv2(h))
        return h + (x if b.skip is None else b.skip(x))

    def _net(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        d = self.dense
        i, skips, h = 0, [], x
        for down in d.downsample:
            for _ in range(2):
                h, i = self._block(i, h, film), i + 1
            skips.append(h)
            h = down(h)
        for _ in d.mid:
            h, i = self._block(i, h, film), i + 1
        for up in d.upsample:
            h = torch.cat([h, skips.pop()], dim=1)
            for _ in range(2):
                h, i = self._block(i, h, film), i + 1
            h = up(h)
        return d.final_conv2(self.final_norm(d.final_conv1(h)))

    def forward(self, context: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """As :meth:`DenseSampler.forward`: ``context [B, G]``, ``noise [steps, B*S, T, C]`` -> ``[B, S, T, C]``."""
        d = self.dense
        b, n = context.shape[0], noise.shape[1]
        samples = n // b
        ctx = (mish(context) @ d.film_context_weight).repeat_interleave(samples, dim=0).index_select(1, self.film_index)
        z = noise.transpose(-1, -2).reshape(noise.shape[0], n, -1)
        x = z[0]
        for i in range(d.steps):
            x = d.head.update(self._net(x, self.film_step_flat[i] + ctx), i, x, z)
        x = d.head.finish(x)
        return x.view(b, samples, d.action_dim, d.horizon).transpose(-1, -2)


def _onnx_sampler(policy: MammothPolicy, num_samples: int) -> _Sampler:
    """The ``sample`` component of the traced export with its DenseSampler in the :class:`FlatSampler` layout."""
    sampler = _Sampler(policy, num_samples)
    sampler.sampler = FlatSampler(sampler.sampler)
    return sampler


# ------------------------------------------------------------------------------------------ capture
def _components(policy: MammothPolicy, num_samples: int, image_size: int) -> dict[str, tuple]:
    """``name -> (module, example args, dynamic shapes, input names, output names)``."""
    s, d, k, n = image_size, policy.embed_dim, policy.context, len(policy.modalities)
    batch = torch.export.Dim("batch", min=1, max=4096)
    out: dict[str, tuple] = {}
    for m in policy.modalities:
        enc = policy.encoders[m]
        if m in IMAGE_MODALITIES:
            ch = 3 if m == "rgb" else 1
            out[f"enc_{m}"] = (_Image(enc, False), (torch.zeros(1, ch, s, s, dtype=torch.uint8),), None,
                               ["image"], ["token"])
        elif m == "lidar":
            pts = torch.export.Dim("points", min=1, max=10_000_000)
            out["enc_lidar"] = (StaticLidar(enc), (_example_points(),), ({0: pts},), ["points"], ["token"])
        else:
            out[f"enc_{m}"] = (enc, (torch.zeros(1, 1),), None, ["speed"], ["token"])
    if policy.goal_encoder is not None:
        img = torch.zeros(2, 3, s, s, dtype=torch.uint8)
        goals = torch.export.Dim("goals", min=1, max=4096)
        out["goal"] = (_Goal(policy.goal_encoder, False), (img, img, torch.ones(2, dtype=torch.bool)),
                       ({0: goals}, {0: goals}, {0: goals}), ["current", "goal", "current_keep"], ["token"])
    g = torch.Generator().manual_seed(0)
    ex = (torch.randn(2, n, k, d, generator=g), torch.ones(2, n, k, dtype=torch.bool), torch.randn(2, d, generator=g),
          torch.ones(2, dtype=torch.bool))
    out["fuse"] = (StaticFusion(policy), ex, ({0: batch}, {0: batch}, {0: batch}, {0: batch}),
                   ["frame_tokens", "keep", "goal_token", "goal_keep"], ["context"])
    noise = torch.randn(policy.head.noise_shape_steps, num_samples, policy.horizon, policy.codec.dim, generator=g)
    out["sample"] = (_onnx_sampler(policy, num_samples), (torch.randn(1, d, generator=g), noise), None,
                     ["context", "noise"], ["trajectories", "costs", "chosen_index"])
    out["distance"] = (_Distance(policy), (torch.randn(2, d, generator=g),), ({0: batch},), ["context"], ["distance"])
    return out


def export_programs(policy: MammothPolicy, num_samples: int = 8, image_size: int = 96
                    ) -> tuple[dict[str, torch.export.ExportedProgram], dict, dict[str, tuple]]:
    """``torch.export.export`` of every component; returns ``(programs, manifest, components)``."""
    policy = policy.eval()
    comps = _components(policy, num_samples, image_size)
    programs = {}
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # index_reduce "is in beta"; the round-trip tests are the check
        for name, (mod, args, dyn, _, _) in comps.items():
            programs[name] = torch.export.export(mod.eval(), args, dynamic_shapes=dyn)
    manifest = {"format": PROGRAM_FORMAT, **policy_manifest(policy, num_samples, image_size),
                "inputs": {name: c[3] for name, c in comps.items()}, "torch": torch.__version__}
    return programs, manifest, comps


def _index_reduce_max(self, dim: int, index, source, reduce: str, include_self: bool = True):
    """ONNX translation of ``aten.index_reduce`` (which torch.onnx lacks) in the form :class:`StaticLidar` uses:
    rows of ``source`` reduced into rows ``index`` of ``self`` by max, ``self`` included."""
    from onnxscript import opset18 as op

    if dim != 0 or reduce != "amax" or not include_self:
        raise NotImplementedError(f"index_reduce(dim={dim}, reduce={reduce!r}, include_self={include_self})")
    return op.ScatterND(self, op.Unsqueeze(index, op.Constant(value_ints=[1])), source, reduction="max")


def onnx_models(policy: MammothPolicy, num_samples: int = 8, image_size: int = 96,
                programs: tuple | None = None) -> tuple[dict[str, bytes], dict]:
    """Every component as a serialised ONNX model (``torch.onnx.export`` of its ``torch.export`` program);
    returns ``(models, manifest)``. ``programs``: the result of :func:`export_programs`, to reuse a capture."""
    import onnx  # noqa: F401  (a clear ImportError before any work: pip install onnx onnxscript onnxruntime)

    programs_, manifest, comps = programs if programs is not None else export_programs(policy, num_samples, image_size)
    models = {}
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, ep in programs_.items():
            _, args, _, inputs, outputs = comps[name]
            prog = _quiet(lambda ep=ep, args=args, inputs=inputs, outputs=outputs: torch.onnx.export(
                ep, args, dynamo=True, input_names=inputs, output_names=outputs, opset_version=OPSET, optimize=True,
                verbose=False, custom_translation_table={torch.ops.aten.index_reduce.default: _index_reduce_max}))
            models[name] = prog.model_proto.SerializeToString()
    manifest = {**manifest, "format": ONNX_FORMAT, "opset": OPSET}
    return models, manifest


def _quiet(fn):
    """Run ``fn`` with the exporter's progress lines (printed to stdout) discarded."""
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        return fn()


def export_program(policy: MammothPolicy, out_dir: str | Path, num_samples: int = 8, image_size: int = 96) -> Path:
    """Write ``<component>.pt2`` (``torch.export.save``) and ``manifest.json`` to ``out_dir``; returns it."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    programs, manifest, _ = export_programs(policy, num_samples, image_size)
    for name, ep in programs.items():
        torch.export.save(ep, str(out / f"{name}.pt2"))
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return out


def export_onnx(policy: MammothPolicy, out_dir: str | Path, num_samples: int = 8, image_size: int = 96) -> Path:
    """Write ``<component>.onnx`` and ``manifest.json`` to ``out_dir``; returns the folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    models, manifest = onnx_models(policy, num_samples, image_size)
    for name, blob in models.items():
        (out / f"{name}.onnx").write_bytes(blob)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return out


# ------------------------------------------------------------------------------------------ backends
class OrtComponent:
    """One ONNX model in an ``onnxruntime.InferenceSession`` (CPU execution provider, fp32), called like the
    module it was exported from: torch tensors in (positional, in the export's input order), torch out.

    ``threads``: ONNX Runtime intra-op threads (1 runs on the calling thread: what the Navigator's encoder
    threads want). ``Run`` releases the GIL, so components on the encoder threads run side by side.
    ``input_names``: the export's input order (the session lacks inputs the graph does not use).
    """

    def __init__(self, model: bytes | str | Path, threads: int = 1, input_names: list[str] | None = None) -> None:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = max(1, int(threads))
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.log_severity_level = 3  # errors only (not the per-session graph optimiser notes)
        src = str(model) if isinstance(model, (str, Path)) else model
        self.session = ort.InferenceSession(src, so, providers=["CPUExecutionProvider"])
        self.inputs = [i.name for i in self.session.get_inputs()]
        self.names = list(input_names or self.inputs)

    def __call__(self, *args: torch.Tensor):
        feed = {name: np.ascontiguousarray(a.detach().cpu().numpy()) for name, a in zip(self.names, args)
                if name in self.inputs}
        outs = [torch.from_numpy(o) for o in self.session.run(None, feed)]
        return outs[0] if len(outs) == 1 else tuple(outs)


def session_threads(inference: Any = None) -> tuple[int, int]:
    """(intra-op threads of the fuse/sample/distance sessions, of the encoder sessions) from the navigation
    ``inference`` config (``None``: the default config's): ``onnx_threads``, and one thread per encoder
    session under encoder threads (they already run side by side)."""
    if inference is None:
        from mammoth.navigation.config import load_navigation_config

        inference = load_navigation_config().inference
    inf = as_plain(inference)
    threads = int(inf.get("onnx_threads") or 1)
    enc = 1 if int(inf.get("encoder_threads") or 0) > 1 else threads
    return threads, enc


class OnnxBackend(ComponentBackend):
    """The ONNX components in ONNX Runtime (``inference.backend=onnx``); exact fp32."""

    def __init__(self, models: dict[str, bytes | str | Path], manifest: dict, threads: int = 1,
                 encoder_threads: int = 1, input_names: dict[str, list[str]] | None = None) -> None:
        names = input_names or manifest.get("inputs") or {}
        mods = {}
        for name, model in models.items():
            enc = name.startswith("enc_") or name == "goal"
            mods[name] = OrtComponent(model, encoder_threads if enc else threads, names.get(name))
        super().__init__(mods, manifest)

    @classmethod
    def from_policy(cls, policy: MammothPolicy, num_samples: int = 8, image_size: int = 96,
                    inference: Any = None) -> OnnxBackend:
        models, manifest = onnx_models(policy, num_samples, image_size)
        return cls(models, manifest, *session_threads(inference))

    @classmethod
    def load(cls, folder: str | Path, inference: Any = None) -> OnnxBackend:
        folder = Path(folder)
        manifest = json.loads((folder / "manifest.json").read_text())
        models = {p.stem: p for p in sorted(folder.glob("*.onnx"))}
        return cls(models, manifest, *session_threads(inference))


class ExportedProgramBackend(ComponentBackend):
    """The ``torch.export`` programs, run through ``ExportedProgram.module()`` (torch only, no ONNX)."""

    def __init__(self, programs: dict[str, torch.export.ExportedProgram], manifest: dict) -> None:
        super().__init__({name: ep.module() for name, ep in programs.items()}, manifest)

    @classmethod
    def from_policy(cls, policy: MammothPolicy, num_samples: int = 8, image_size: int = 96) -> ExportedProgramBackend:
        programs, manifest, _ = export_programs(policy, num_samples, image_size)
        return cls(programs, manifest)

    @classmethod
    def load(cls, folder: str | Path) -> ExportedProgramBackend:
        folder = Path(folder)
        manifest = json.loads((folder / "manifest.json").read_text())
        return cls({p.stem: torch.export.load(str(p)) for p in sorted(folder.glob("*.pt2"))}, manifest)


def load_backend(folder: str | Path, inference: Any = None) -> ComponentBackend:
    """The backend of an export folder, by its manifest's format (TorchScript, ``torch.export`` or ONNX)."""
    from mammoth.navigation.export import TracedBackend

    folder = Path(folder)
    fmt = json.loads((folder / "manifest.json").read_text()).get("format", "mammoth-torchscript-v1")
    if fmt == ONNX_FORMAT:
        return OnnxBackend.load(folder, inference)
    if fmt == PROGRAM_FORMAT:
        return ExportedProgramBackend.load(folder)
    if fmt == "mammoth-torchscript-v1":
        return TracedBackend.load(folder)
    raise ValueError(f"{folder}/manifest.json: unknown export format {fmt!r}")


def available() -> bool:
    """Whether ONNX export and ONNX Runtime are installed (onnx, onnxscript, onnxruntime)."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError:
        return False
    return True

