"""Policy benchmarks (issue 5 / issue 7 items 1-4 and the FLOP floor). Writes ``benchmarks/results/policy.json``.

    python benchmarks/bench_policy.py [--repeats 10] [--threads 2] [--train-batch 16] [--device cpu|cuda]
                                      [--out benchmarks/results/policy.json] [--quick]

1. One full MAMMOTH step through the :class:`~mammoth.navigation.navigator.Navigator` in goal mode: all
   modalities (RGB 640x480 -> 96x96, thermal 640x512 mono16, a 48,000-point scan, speed), 8 trajectories x
   10 DDPM steps, ranking by predicted cost; with the rolling caches (eager, eager before the speed levers,
   traced/frozen with and without encoder threads, traced with the opt-in mixed bf16 and its accuracy
   against fp32) and without them (``policy.predict`` on
   the whole context); the NoMaD configuration (RGB, dense transformer) the same way. Every figure includes
   the per-step observation preprocessing (resize, thermal normalisation). Peak memory = peak RSS of the
   process during that phase (``VmHWM`` after resetting it via ``/proc/self/clear_refs``).
2. MoE layer at the training shape (batch 100 x (4 modalities x context 4 + 2) = 1800 tokens, D 256, 16
   experts of hidden 1024, top-4): ``SparseMoE._experts_sparse`` vs ``experts_dense_reference`` (same
   routing), forward and forward+backward, measured alternately.
3. Heuristic on vs off: the cached step of two policies that differ only in ``heuristic``, alternately.
4. Training step (forward, backward, AdamW, EMA; issue 13) samples/s at ``--train-batch`` for
   ``experiment=mammoth`` at ``--train-points`` (48,000) and ``--train-small-points`` (the CPU recipe's 6,000)
   and ``experiment=nomad``, each in fp32 (``32-true``) and ``bf16-mixed``, MAMMOTH fp32 with the convolutions
   in the contiguous layout (``model.channels_last=false``, ``*_contiguous``: the default is NHWC), plus the plain path the issue
   started from (decorated pillar net, per-parameter AdamW), all interleaved in one run; wall and process-CPU
   time per step, FLOPs per sample against this machine's matmul rate of that precision, and projections:
   the paper's schedule (20 epochs of 9 h of data at 4 Hz) and the CPU recipe (``--recipe-batch`` x
   ``--recipe-steps``, conf/scale/cpu.yaml). Batch 100 on 2 CPU cores takes about a minute per step, so the
   CPU default is batch 8; the GPU script runs batch 100.
1b. Backends (issue 16): the cached MAMMOTH step on eager, traced (TorchScript), ONNX Runtime and
   ``torch.export`` programs, exact fp32, interleaved in one run, with each one's build/export time and its
   trajectory gap to eager for the same noise.
Plus the floor: FLOPs (``torch.utils.flop_counter.FlopCounterMode``) of one cached policy step and one
training step next to the measured time and this machine's measured fp32/bf16 matmul rate.

Profile (where the time of a cached step goes; figures in the JSON under ``profile``). Before issue 7's levers
(2026-12-13, eager cached step ~200 ms): DDPM head 116 ms (10 U-Net calls of ~11 ms, ~35 tiny
Conv1d/GroupNorm/Mish ops each whose oneDNN dispatch cost more than their arithmetic), new-frame encoders
52 ms (LiDAR 20, RGB 12, thermal 12.5), fusion 22 ms, goal encoder 16 ms (every step: it stacks the current
RGB frame). Levers applied since, each tested equal to the plain path: the head's dense-map sampler
(``DenseSampler``: 108 -> ~20 ms traced), the folded PointPillars net with cell-indexed scatters
(pillarisation 11 -> ~5 ms), encoding the step's new frames and goal on two threads, MoE sort-and-pad
with a run-time capacity in the trace (the per-expert loop cost 4.5 ms/layer at 18 tokens, now 1.5), and
the runtime's images decimated like the pipeline's. 2026-12-14, traced cached step ~65-80 ms: encoders
~25 ms (critical path: the LiDAR encoder, ~14 ms on one thread, ~0.8 GFLOP of BEV CNN), fusion ~18 ms
(bound by reading 134 MB of fp32 expert weights per step), head ~20-27 ms (10 passes over 27 MB of dense
maps). bf16 autocast of the eager model was slower (weights re-cast per call) and moved trajectories by
0.16 m, so it is gone; the traced mixed-bf16 option (LiDAR backbone + experts only) is faster but not exact.
FLOP floor: the ``gflop`` figures next to the measured matmul rate.

Timings are medians over ``--repeats`` with min and max; ratios are measured side by side (interleaved) in
this one run. Shared machines: the 1-minute load average at start and end is recorded next to the figures.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from framework.helpers import compose_config  # noqa: E402  (tests/ goes on the path first)
from mammoth.models.builder import build_policy  # noqa: E402
from mammoth.navigation.config import load_navigation_config  # noqa: E402
from mammoth.navigation.navigator import Navigator  # noqa: E402

POINTS = 48_000
DEVICE = torch.device("cpu")


def sync() -> None:
    if DEVICE.type == "cuda":
        torch.cuda.synchronize()


# ------------------------------------------------------------------------------------------ utilities
T0 = time.perf_counter()


def progress(msg: str) -> None:
    print(f"[{time.perf_counter() - T0:6.1f} s] {msg}", flush=True)


def stats(ts: list[float]) -> dict[str, float]:
    ms = [t * 1e3 for t in ts]
    return {"median_ms": round(statistics.median(ms), 2), "min_ms": round(min(ms), 2), "max_ms": round(max(ms), 2),
            "n": len(ms)}


def reset_peak_rss() -> None:
    if DEVICE.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def peak_gpu_mb() -> float | None:
    return round(torch.cuda.max_memory_allocated() / 2**20, 1) if DEVICE.type == "cuda" else None


def peak_rss_mb() -> float | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    return None


def load1() -> float | None:
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def sensors(rng: np.random.Generator) -> dict[str, Any]:
    """One robot-sized observation per modality (worst case: every LiDAR point inside the PointPillars range)."""
    pts = np.stack([rng.uniform(0, 25.5, POINTS), rng.uniform(-17.9, 17.9, POINTS), rng.uniform(-1.9, 1.9, POINTS),
                    rng.uniform(0, 1, POINTS)], 1).astype(np.float32)
    return {"rgb": rng.integers(0, 256, (480, 640, 3), dtype=np.uint8),
            "thermal": rng.integers(27000, 31000, (512, 640), dtype=np.uint16), "lidar": pts,
            "velocity": float(rng.uniform(0.2, 1.2))}


def make_policy(overrides: list[str], seed: int = 0):
    torch.manual_seed(seed)
    cfg = compose_config(overrides)
    return build_policy(cfg.model).eval().to(DEVICE), cfg


class StepRunner:
    """A Navigator in goal mode fed fresh sensor data before every step."""

    def __init__(self, policy, nav_overrides: list[str], seed: int = 0, pool: int = 6, backend: Any = None) -> None:
        cfg = load_navigation_config("default", nav_overrides)
        self.nav = Navigator(backend if backend is not None else policy, cfg, seed=seed)
        rng = np.random.default_rng(seed)
        self.pool = [sensors(rng) for _ in range(pool)]  # generation is not what is measured
        self.nav.set_goal(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8))
        self.t = 0.0
        self.i = 0

    def __call__(self, noise: torch.Tensor | None = None):
        self.t += 0.25
        data = self.pool[self.i % len(self.pool)]
        self.i += 1
        for m, d in data.items():
            if m == "lidar":  # a new scan each step (the frozen-stream check must not fire on the cycled pool)
                d = d.copy()
                d[0, 3] = self.i * 1e-3
            self.nav.observe(m, self.t, d)
        return self.nav.step(self.t, noise=noise)


def timed(fn: Callable[[], Any]) -> float:
    sync()
    t = time.perf_counter()
    fn()
    sync()
    return time.perf_counter() - t


def interleave(fns: dict[str, Callable[[], Any]], repeats: int, warmup: int = 3) -> dict[str, list[float]]:
    """Side-by-side timing in blocks, A B ... then ... B A (each block half the repeats, preceded by
    ``warmup`` untimed calls), so slow drifts of the background load cancel in the ratios. Blocks, not
    call-by-call alternation: alternating between models evicts caches (and oneDNN's primitive cache) and
    measured the switching, not the step (medians 10x the block figures on this machine)."""
    out: dict[str, list[float]] = {k: [] for k in fns}
    order = list(fns)
    halves = [(repeats + 1) // 2, repeats // 2]
    for names, n in ((order, halves[0]), (order[::-1], halves[1])):
        for k in names:
            for _ in range(warmup):
                fns[k]()
            out[k].extend(timed(fns[k]) for _ in range(n))
    return out


def matmul_rate(dtype: torch.dtype, n: int = 2048, repeats: int = 5) -> float:
    """Measured GFLOP/s of an n x n matmul (the machine's practical ceiling for dense work)."""
    a, b = torch.randn(n, n, device=DEVICE).to(dtype), torch.randn(n, n, device=DEVICE).to(dtype)
    for _ in range(2):
        a @ b
    ts = [timed(lambda: a @ b) for _ in range(repeats)]
    return 2 * n**3 / statistics.median(ts) / 1e9


def _conv_backward_flops(grad_out_shape, x_shape, w_shape, _bias, _stride, _padding, _dilation, transposed,
                         _output_padding, _groups, output_mask, out_shape=None, **_kw) -> int:
    """FLOPs of a convolution's backward: the input gradient and the weight gradient each cost what the forward
    convolution does, groups included. torch.utils.flop_counter's own formula ignores ``groups``, so it counts
    the weight gradient of a depthwise convolution (EfficientNet's) as a dense one: channels times too many,
    which made an EfficientNet's fwd + bwd read 41x its forward instead of about 3x."""
    forward = 2 * math.prod(x_shape if transposed else grad_out_shape) * math.prod(w_shape[1:])
    return forward * (int(bool(output_mask[0])) + int(bool(output_mask[1])))


def count_flops(fn: Callable[[], Any]) -> int:
    """FLOPs ``fn`` runs (torch's counter, with a groups-aware convolution backward)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False, custom_mapping={torch.ops.aten.convolution_backward: _conv_backward_flops}) as fc:
        fn()
    return int(fc.get_total_flops())


# ------------------------------------------------------------------------------------------ 1. policy step
def bench_policy_step(repeats: int, results: dict) -> None:
    mammoth, _ = make_policy([])
    nomad, _ = make_policy(["experiment=nomad"])
    cpu = DEVICE.type == "cpu"  # the traced (TorchScript) backend is the CPU/robot-computer path
    # the levers one by one: dense-map head (inference.dense_head), encoder threads (inference.encoder_threads),
    # traced + frozen components (inference.backend=traced); "eager_baseline" is the runtime before all three
    runners = {"mammoth_cached": StepRunner(mammoth, []),
               "mammoth_cached_eager_baseline": StepRunner(mammoth, ["inference.dense_head=false",
                                                                     "inference.encoder_threads=0"])}
    if cpu:
        runners["mammoth_cached_traced"] = StepRunner(mammoth, ["inference.backend=traced"])
        runners["mammoth_cached_traced_no_threads"] = StepRunner(mammoth, ["inference.backend=traced",
                                                                           "inference.encoder_threads=0"])
        runners["mammoth_cached_traced_mixed_bf16"] = StepRunner(mammoth, ["inference.backend=traced",
                                                                           "inference.mixed_bf16=true"])
    runners["mammoth_uncached"] = StepRunner(mammoth, ["cache=false"])
    runners["nomad_cached"] = StepRunner(nomad, [])
    if cpu:
        runners["nomad_cached_traced"] = StepRunner(nomad, ["inference.backend=traced"])
    runners["nomad_uncached"] = StepRunner(nomad, ["cache=false"])
    progress("policy step: runners built")
    out = {}
    for name, run in runners.items():  # memory (and warm-up) phase by phase
        gc.collect()
        reset_peak_rss()
        with torch.inference_mode():
            for _ in range(2):
                run()
        out[name] = {"peak_rss_mb": peak_rss_mb(), "peak_gpu_mb": peak_gpu_mb()}
        progress(f"policy step: {name} warm")
    times = interleave(runners, repeats, warmup=2)
    progress("policy step: timed")
    for name, ts in times.items():
        out[name].update(stats(ts))
    # where the time goes in the eager cached step (Navigator timings) and per encoder
    prof = {k: [] for k in ("encode", "fusion", "head")}  # encode includes the goal token
    run = runners["mammoth_cached"]
    for _ in range(max(3, repeats // 2)):
        o = run()
        for k in prof:
            prof[k].append(o.timings_ms[k] / 1e3)
    per_part = {k: stats(v) for k, v in prof.items()}
    b = run.nav.backend
    frames = {m: run.nav._frames[run.nav._rings[m][-1]] for m in run.nav.modalities}
    with torch.inference_mode():
        enc = {m: stats([timed(lambda m=m: b.encode_frame(m, frames[m])) for _ in range(5)]) for m in frames}
        lid = mammoth.encoders["lidar"]
        pts = frames["lidar"].to(DEVICE)
        fr = torch.zeros(pts.shape[0], dtype=torch.long, device=DEVICE)
        bev = lid.bev(pts, fr, 1)
        enc["lidar.bev_folded_inference"] = stats([timed(lambda: lid.bev(pts, fr, 1)) for _ in range(5)])
        lid.training = True  # the decorated pillar net (training's), BatchNorm kept on running statistics
        enc["lidar.bev_decorated"] = stats([timed(lambda: lid.bev(pts, fr, 1)) for _ in range(5)])
        enc["lidar.bev_folded_max_abs_diff"] = float(f"{(lid.bev(pts, fr, 1) - bev).abs().max():.2e}")
        lid.training = False
        enc["lidar.backbone"] = stats([timed(lambda: lid.backbone(bev)) for _ in range(5)])
        ctx = torch.randn(1, mammoth.embed_dim, device=DEVICE)
        noise = torch.randn(mammoth.head.noise_shape_steps, 8, mammoth.horizon, mammoth.codec.dim, device=DEVICE)
        x, t = noise[0], torch.full((1,), 5, dtype=torch.long, device=DEVICE)
        cond = ctx.repeat_interleave(8, 0)
        enc["head.unet_call"] = stats([timed(lambda: mammoth.head.net(x, t, cond)) for _ in range(10)])
    out["profile"] = {"mammoth_cached_parts": per_part, "components": enc,
                      "top_ops": top_ops(run)}
    out["head_dense_sampler"] = bench_dense_sampler(mammoth, max(3, repeats // 2))
    progress("policy step: profile done")
    # FLOPs of one cached and one uncached step
    with torch.inference_mode():
        out["mammoth_cached"]["gflop"] = round(count_flops(runners["mammoth_cached"]) / 1e9, 3)
        out["mammoth_uncached"]["gflop"] = round(count_flops(runners["mammoth_uncached"]) / 1e9, 3)
        out["nomad_cached"]["gflop"] = round(count_flops(runners["nomad_cached"]) / 1e9, 3)
    progress("flops counted")
    if not cpu:
        results["policy_step"] = out
        return
    # accuracy, same sensor data and noise: the traced backend vs the eager training-time U-Net, and the
    # opt-in mixed bf16 vs the exact trace
    reference = StepRunner(mammoth, ["inference.dense_head=false"], seed=7)
    out["mammoth_cached_traced"]["vs_eager_training_unet"] = agreement(
        reference, StepRunner(mammoth, [], seed=7, backend=runners["mammoth_cached_traced"].nav.backend), 3)
    out["mammoth_cached_traced_mixed_bf16"]["vs_fp32_traced"] = agreement(
        StepRunner(mammoth, [], seed=9, backend=runners["mammoth_cached_traced"].nav.backend),
        StepRunner(mammoth, [], seed=9, backend=runners["mammoth_cached_traced_mixed_bf16"].nav.backend), 6)
    progress("policy step done")
    results["policy_step"] = out


def agreement(a: StepRunner, b: StepRunner, steps: int) -> dict:
    """Two runners fed the same data (same seed) and noise: worst trajectory / distance gap, chosen-index agreement."""
    traj, dist, same = [], [], 0
    for s in range(steps):
        n = torch.randn(a.nav.noise_shape(), generator=torch.Generator().manual_seed(s))
        x, y = a(n), b(n)
        traj.append(float(np.abs(x.trajectories - y.trajectories).max()))
        dist.append(abs(x.distance - y.distance))
        same += int(x.chosen_index == y.chosen_index)
    return {"max_abs_traj_diff_m": float(f"{max(traj):.3g}"), "max_abs_distance_diff": float(f"{max(dist):.3g}"),
            "chosen_index_agreement": f"{same}/{steps}"}


def top_ops(run: StepRunner, rows: int = 10) -> list[dict]:
    from torch.profiler import ProfilerActivity, profile

    with torch.inference_mode(), profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(3):
            run()
    ev = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:rows]
    total = sum(e.self_cpu_time_total for e in prof.key_averages()) or 1
    return [{"op": e.key, "self_ms_per_step": round(e.self_cpu_time_total / 3e3, 2), "calls_per_step": e.count // 3,
             "share": round(e.self_cpu_time_total / total, 3)} for e in ev]


def bench_dense_sampler(policy, repeats: int) -> dict:
    """The head alone: ``head.sample`` (training-time U-Net) vs its exact dense-map form, eager and traced."""
    from mammoth.models.heads.dense_sampler import DenseSampler

    head = policy.head
    fast = DenseSampler(head, policy.horizon)
    ctx = torch.randn(1, policy.embed_dim, device=DEVICE)
    noise = torch.randn(head.noise_shape_steps, 8, policy.horizon, policy.codec.dim, device=DEVICE)
    with torch.inference_mode():
        diff = float((fast(ctx, noise) - head.sample(ctx, 8, noise=noise)).abs().max())
    with torch.no_grad():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            traced = torch.jit.trace(fast, (ctx, noise), check_trace=False)
        t = interleave({"head_sample": lambda: head.sample(ctx, 8, noise=noise),
                        "dense_sampler": lambda: fast(ctx, noise),
                        "dense_sampler_traced": lambda: traced(ctx, noise)}, repeats, warmup=2)
    r = {k: stats(v) for k, v in t.items()}
    r["max_abs_diff"] = float(f"{diff:.2e}")
    r["speedup_traced"] = round(r["head_sample"]["median_ms"] / r["dense_sampler_traced"]["median_ms"], 2)
    return r


# ------------------------------------------------------------------------------------------ 2. MoE
def bench_moe(repeats: int, results: dict, batch: int = 100) -> None:
    from mammoth.models.fusion.moe import SparseMoE
    from mammoth.navigation.export import StaticMoE

    torch.manual_seed(0)
    tokens = batch * (4 * 4 + 2)
    moe = SparseMoE(256, 16, 4, 1024, num_routers=5).eval().to(DEVICE)
    x = torch.randn(tokens, 256, device=DEVICE)
    rid = torch.randint(0, 5, (tokens,), device=DEVICE)
    with torch.no_grad():
        idx, gates, _, _ = moe.route(x, rid)
        ys, yd = moe._experts_sparse(x, idx, gates), moe.experts_dense_reference(x, idx, gates)
    loop = StaticMoE(moe)

    def fwd(fn):
        def run():
            with torch.no_grad():
                fn(x, idx, gates)
        return run

    def fwd_bwd(fn):
        def run():
            xg = x.detach().requires_grad_(True)
            y = fn(xg, idx, gates.detach().requires_grad_(True))
            y.pow(2).mean().backward()
            moe.zero_grad(set_to_none=True)
        return run

    with torch.no_grad():
        counts = torch.bincount(idx.reshape(-1), minlength=16)
    t = interleave({"sparse_fwd": fwd(moe._experts_sparse), "dense_fwd": fwd(moe.experts_dense_reference),
                    "padded_fwd": fwd(moe._experts_padded)}, repeats, warmup=2)
    tb = interleave({"sparse_fwd_bwd": fwd_bwd(moe._experts_sparse), "dense_fwd_bwd": fwd_bwd(moe.experts_dense_reference),
                     "padded_fwd_bwd": fwd_bwd(moe._experts_padded)}, max(3, repeats // 2), warmup=1)
    t.update(tb)
    r = {k: stats(v) for k, v in t.items()}
    r["dispatch_at_this_shape"] = "segments" if idx.numel() >= moe.segment_min_pairs else "padded"
    r["routing_load"] = {"max_over_mean": round(float(counts.max()) / float(counts.float().mean()), 2),
                         "counts": counts.tolist()}
    # the same layer with perfectly balanced routing (what the balance loss drives a trained router to)
    bal_idx = torch.stack([torch.randperm(16, device=DEVICE)[:4] for _ in range(tokens)])
    tbal = interleave({"sparse_fwd": fwd(lambda a, _i, g: moe._experts_sparse(a, bal_idx, g)),
                       "dense_fwd": fwd(lambda a, _i, g: moe.experts_dense_reference(a, bal_idx, g))},
                      max(3, repeats // 2), warmup=1)
    rb = {k: stats(v) for k, v in tbal.items()}
    rb["speedup_fwd"] = round(rb["dense_fwd"]["median_ms"] / rb["sparse_fwd"]["median_ms"], 2)
    r["balanced_routing"] = rb
    r["tokens"] = tokens
    r["sparse_equals_dense_max_abs"] = float(f"{(ys - yd).abs().max():.2e}")
    r["speedup_fwd"] = round(r["dense_fwd"]["median_ms"] / r["sparse_fwd"]["median_ms"], 2)
    r["speedup_fwd_bwd"] = round(r["dense_fwd_bwd"]["median_ms"] / r["sparse_fwd_bwd"]["median_ms"], 2)
    # batch-1 inference shape (one robot step: 18 tokens)
    x1, r1 = torch.randn(18, 256, device=DEVICE), torch.randint(0, 5, (18,), device=DEVICE)
    with torch.no_grad():
        i1, g1, _, _ = moe.route(x1, r1)
        t1 = interleave({"sparse": lambda: moe._experts_sparse(x1, i1, g1),
                         "dense": lambda: moe.experts_dense_reference(x1, i1, g1),
                         "segments": lambda: moe._experts_segments(x1, i1, g1),
                         "export_static_moe": lambda: loop(x1, r1)}, repeats, warmup=2)
    r["inference_18_tokens"] = {k: stats(v) for k, v in t1.items()}
    with torch.no_grad():
        r["gflop_sparse_fwd"] = round(count_flops(lambda: moe._experts_sparse(x, idx, gates)) / 1e9, 2)
        r["gflop_dense_fwd"] = round(count_flops(lambda: moe.experts_dense_reference(x, idx, gates)) / 1e9, 2)
    results["moe"] = r
    progress("moe done")


def bench_experts(repeats: int, results: dict) -> None:
    """Issue 14: the cost of one robot step as the expert pool grows (Table IV's 8 / 16 / 32 experts).

    The MoE layer at one step's 18 tokens (72 (token, expert) pairs): the dispatch the runtime uses (gathered
    per expert, traced as in the export) against the padded batch it replaced, with the rows each computes;
    then the whole cached MAMMOTH step (deployed backend) per expert count, interleaved."""
    from mammoth.models.fusion.moe import SparseMoE
    from mammoth.navigation.export import StaticMoE

    class _Layer(torch.nn.Module):  # routing + experts, what the export traces per fusion layer
        def __init__(self, moe, padded: bool) -> None:
            super().__init__()
            self.moe, self.padded = moe, padded

        def forward(self, x, rid):
            idx, gates, _, _ = self.moe.route(x, rid)
            return (self.moe._experts_padded if self.padded else self.moe._experts_sparse)(x, idx, gates)

    out: dict[str, Any] = {}
    x1, r1 = torch.randn(18, 256, device=DEVICE), torch.randint(0, 5, (18,), device=DEVICE)
    layer_fns, steps = {}, {}
    backend = ["inference.backend=traced"] if DEVICE.type == "cpu" else []
    for e in (8, 16, 32):
        torch.manual_seed(e)
        moe = SparseMoE(256, e, 4, 1024, num_routers=5).eval().to(DEVICE)
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            idx, _, _, _ = moe.route(x1, r1)
            largest = int(torch.bincount(idx.reshape(-1), minlength=e).max())
            out[f"experts_{e}"] = {"pairs": idx.numel(), "rows_gathered": idx.numel(), "rows_padded": e * largest}
            layer_fns[f"layer_{e}_gathered_traced"] = torch.jit.trace(_Layer(moe, False), (x1, r1))
            layer_fns[f"layer_{e}_padded_traced"] = torch.jit.trace(_Layer(moe, True), (x1, r1))
            layer_fns[f"layer_{e}_export_static_moe"] = StaticMoE(moe)
        policy, _ = make_policy([f"model.fusion.num_experts={e}"])
        steps[f"step_{e}"] = StepRunner(policy, backend)
    with torch.inference_mode():
        t = interleave({k: (lambda f=f: f(x1, r1)) for k, f in layer_fns.items()}, repeats, warmup=3)
        for run in steps.values():
            run()
        ts = interleave(steps, repeats, warmup=2)
    for e in (8, 16, 32):
        r = out[f"experts_{e}"]
        r["layer_gathered_traced"] = stats(t[f"layer_{e}_gathered_traced"])
        r["layer_padded_traced"] = stats(t[f"layer_{e}_padded_traced"])
        r["layer_eager_static_moe"] = stats(t[f"layer_{e}_export_static_moe"])
        r["mammoth_cached_step"] = stats(ts[f"step_{e}"])
    out["step_backend"] = backend[0] if backend else "eager"
    results["experts"] = out
    progress("experts done")


# ------------------------------------------------------------------------------------------ 1b. backends
def bench_backends(repeats: int, results: dict) -> None:
    """Issue 16: the cached MAMMOTH step on every exact-fp32 backend, interleaved in one run: eager (dense
    head, encoder threads: the config's defaults), traced (frozen TorchScript), ONNX Runtime (CPU execution
    provider, fp32) and the ``torch.export`` programs (``ExportedProgram.module()``); the ONNX and export
    backends come from one ``torch.export`` capture. Plus the time to build each backend from the policy and
    each backend's agreement with eager on the same sensor data and noise. CPU only (the exports' path)."""
    if DEVICE.type != "cpu":
        return
    from mammoth.navigation import onnx_backend as ob
    from mammoth.navigation.export import TracedBackend

    if not ob.available():
        results["backends"] = {"skipped": "onnx, onnxscript or onnxruntime is not installed (pip install -e '.[onnx]')"}
        progress("backends skipped: no onnx / onnxruntime")
        return

    mammoth, _ = make_policy([])
    cfg = load_navigation_config("default")
    inf = dict(cfg.inference)
    build: dict[str, float] = {}
    t = time.perf_counter()
    traced = TracedBackend.from_policy(mammoth, int(cfg.num_samples), int(cfg.image_size))
    build["traced_trace_s"] = time.perf_counter() - t
    t = time.perf_counter()
    captured = ob.export_programs(mammoth, int(cfg.num_samples), int(cfg.image_size))
    build["torch_export_s"] = time.perf_counter() - t
    t = time.perf_counter()
    models, manifest = ob.onnx_models(mammoth, int(cfg.num_samples), int(cfg.image_size), programs=captured)
    build["onnx_export_s"] = time.perf_counter() - t
    t = time.perf_counter()
    onnx = ob.OnnxBackend(models, manifest, *ob.session_threads(inf))
    build["onnx_sessions_s"] = time.perf_counter() - t
    exported = ob.ExportedProgramBackend(captured[0], captured[1])
    progress("backends: built (" + ", ".join(f"{k} {v:.1f}" for k, v in build.items()) + ")")
    backends = {"traced": traced, "onnx": onnx, "export": exported}
    runners = {"eager": StepRunner(mammoth, []), **{k: StepRunner(mammoth, [], backend=b) for k, b in backends.items()}}
    out: dict[str, Any] = {}
    for name, run in runners.items():
        gc.collect()
        reset_peak_rss()
        with torch.inference_mode():
            for _ in range(2):
                run()
        out[name] = {"peak_rss_mb": peak_rss_mb()}
    with torch.inference_mode():
        times = interleave(runners, repeats, warmup=2)
    for name, ts in times.items():
        out[name].update(stats(ts))
    progress("backends: timed")
    for name, b in backends.items():  # same data (seed 7) and noise as the eager reference
        out[name]["vs_eager"] = agreement(StepRunner(mammoth, [], seed=7),
                                          StepRunner(mammoth, [], seed=7, backend=b), 3)
    out["build"] = {k: round(v, 1) for k, v in build.items()}
    out["onnx_model_mb"] = round(sum(len(v) for v in models.values()) / 2**20, 1)
    exact = ("eager", "traced", "onnx", "export")
    out["fastest"] = min(exact, key=lambda k: out[k]["median_ms"])
    out["onnx_over_traced"] = round(out["onnx"]["median_ms"] / out["traced"]["median_ms"], 3)
    results["backends"] = out
    progress("backends done")


# ------------------------------------------------------------------------------------------ 3. heuristic
def bench_heuristic(repeats: int, results: dict) -> None:
    on, _ = make_policy(["heuristic=on"], seed=0)
    off, _ = make_policy(["heuristic=off"], seed=0)
    backend = ["inference.backend=traced"] if DEVICE.type == "cpu" else []  # the deployed configuration
    runs = {"on": StepRunner(on, backend), "off": StepRunner(off, backend)}
    t = interleave(runs, repeats, warmup=2)
    r = {k: stats(v) for k, v in t.items()}
    r["relative_difference"] = round(abs(r["on"]["median_ms"] - r["off"]["median_ms"]) / r["off"]["median_ms"], 4)
    # median of quantile-matched ratios: robust to the odd step slowed by the background load
    ratios = [a / b for a, b in zip(sorted(t["on"]), sorted(t["off"]))]  # quantile-matched pairs
    r["paired_median_ratio_on_over_off"] = round(statistics.median(ratios), 4)
    r["paired_relative_difference"] = round(abs(statistics.median(ratios) - 1), 4)
    results["heuristic"] = r
    progress("heuristic done")


# ------------------------------------------------------------------------------------------ 4. training
PAPER_SCHEDULE_SAMPLES = 20 * 9 * 3600 * 4  # 20 epochs x 9 h of data at 4 Hz (129,600 samples/epoch)
#: Training samples/s of the issue-13 baseline (2026-12-14, same 2-core machine kind, batch 8, fp32).
TRAINING_BEFORE = {"mammoth_48k": 2.09, "nomad": 12.15, "authors_nomad": 9.85}


def kpts(points: int) -> str:
    """``48000`` -> ``48k``, ``500`` -> ``0.5k`` (configuration names)."""
    return f"{points / 1000:g}k"


def overlapping_items(ds: Any, batch: int, group: int, context: int = 4) -> list[dict]:
    """``batch`` synthetic samples in groups of ``group`` whose context windows slide by one frame over a
    shared pool of ``group + context - 1`` frames (what ``data.frame_groups`` draws), with ``frame_key``."""
    if batch % group:
        raise ValueError(f"batch {batch} is not a multiple of the group size {group}")
    items = []
    for g in range(batch // group):
        items_per_pool = math.ceil((group + context - 1) / context)  # synthetic samples whose frames form the pool
        pool = [(ds[(g * items_per_pool + j) % len(ds)], f) for j in range(items_per_pool)
                for f in range(context)][: group + context - 1]
        for a in range(group):
            item = dict(ds[(g * group + a) % len(ds)])  # its own labels and goal
            frames = pool[a: a + context]
            item["rgb"] = torch.stack([it["rgb"][f] for it, f in frames])
            item["thermal"] = torch.stack([it["thermal"][f] for it, f in frames])
            item["velocity"] = torch.stack([it["velocity"][f] for it, f in frames])
            item["available"] = torch.stack([it["available"][:, f] for it, f in frames], dim=1)
            item["lidar"] = [it["lidar"][f] for it, f in frames]
            item["frame_key"] = np.arange(g * 1000 + a, g * 1000 + a + context, dtype=np.int64)
            items.append(item)
    return items


def training_step_fn(experiment: str, batch: int, points: int, precision: str, seed: int = 0,
                     overrides: list[str] | None = None, group: int = 1,
                     module_hook: Callable[[Any], None] | None = None
                     ) -> tuple[Callable[[], Any], Callable[[int], int]]:
    """One training step (forward, backward, AdamW as configured, EMA) of ``experiment`` on a fixed
    synthetic batch, and a FLOP counter of the same step at a given batch size (FLOPs are linear in it).
    The step returns its (detached) loss.

    ``precision`` is Lightning's name: ``32-true`` or ``bf16-mixed`` (autocast of the forward, as its
    MixedPrecision plugin does; the optimizer and weights stay fp32). ``group`` > 1: the batch is made of
    groups of neighbouring anchors sharing context frames (``data.frame_groups``), encoded once each.
    ``module_hook(module)`` runs on the freshly built :class:`MammothModule` before its optimizer is made
    (e.g. to wrap encoder parts in ``torch.compile``: benchmarks/compile_probe.py)."""
    from mammoth.data.dataset import collate
    from mammoth.data.synthetic import SyntheticNavigationDataset
    from mammoth.training.module import MammothModule, build_adamw

    if precision not in ("32-true", "bf16-mixed"):
        raise ValueError(f"precision {precision!r}: expected 32-true or bf16-mixed")
    torch.manual_seed(seed)
    cfg = compose_config(([] if experiment == "mammoth" else [f"experiment={experiment}"]) + list(overrides or []))
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema).train().to(DEVICE)
    if module_hook is not None:
        module_hook(module)
    opt = build_adamw(module.policy.parameters(), cfg.optim)
    ds = SyntheticNavigationDataset(batch, 4, 8, seed=seed, points_per_scan=points)

    def items(n: int) -> list[dict]:
        return overlapping_items(ds, n, group) if group > 1 else [ds[i] for i in range(n)]

    full = {k: v.to(DEVICE) for k, v in collate(items(batch)).items()}
    current = {"data": full}
    calls = [0]

    def step() -> torch.Tensor:
        # the i-th call of every configuration draws the same modality-dropout masks (and stochastic depth, and
        # diffusion noise): the masks decide how many frames are encoded, so unpaired draws swamp a 10% effect
        torch.manual_seed(seed + calls[0])
        calls[0] += 1
        with torch.autocast(DEVICE.type, dtype=torch.bfloat16, enabled=precision == "bf16-mixed"):
            loss = module.losses(current["data"])["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if module.ema is not None:
            module.ema.update(module.policy)
        return loss.detach()

    def flops(n: int) -> int:
        """FLOPs of a step with every modality and the goal kept (masked frames are not encoded, so a random
        mask draw would make the count vary from call to call): the per-sample upper bound."""
        current["data"] = {k: v.to(DEVICE) for k, v in collate(items(max(n, group))).items()}
        sample = module.dropout.sample

        def keep_all(b: int, device: Any = None) -> tuple[torch.Tensor, torch.Tensor]:
            drop, goal_drop = sample(b, device=device)
            return torch.zeros_like(drop), torch.zeros_like(goal_drop)

        module.dropout.sample = keep_all
        try:
            return count_flops(step)
        finally:
            current["data"] = full
            del module.dropout.sample  # back to the class's method

    return step, flops


def bench_training(batch: int, repeats: int, results: dict, points: int = POINTS, small_points: int = 6000,
                   precisions: tuple[str, ...] = ("32-true", "bf16-mixed"), before: bool = True,
                   recipe: tuple[int, int] = (16, 900), group: int = 4) -> None:
    """Training samples/s of MAMMOTH (at ``points`` and ``small_points`` per scan) and NoMaD, fp32 and
    bf16-mixed, side by side (interleaved blocks), with wall and process-CPU time per step, FLOPs per sample
    against the measured matmul rate of the precision, and projections onto the paper's schedule and the CPU
    recipe (``recipe`` = (batch, optimizer steps) of conf/scale/cpu.yaml, run at ``small_points``).
    ``group`` > 1 adds fp32 MAMMOTH on batches of neighbouring anchors (``data.frame_groups=group``)."""
    runs: dict[str, tuple[str, int, str, list[str]]] = {}
    groups: dict[str, int] = {}
    for prec in precisions:
        tag = "fp32" if prec == "32-true" else "bf16"
        runs[f"mammoth_{kpts(points)}_{tag}"] = ("mammoth", points, prec, [])
        runs[f"mammoth_{kpts(small_points)}_{tag}"] = ("mammoth", small_points, prec, [])
        runs[f"nomad_{tag}"] = ("nomad", points, prec, [])
    if group > 1 and batch % group == 0:
        for pts in (points, small_points):
            name = f"mammoth_{kpts(pts)}_fp32_groups{group}"
            runs[name], groups[name] = ("mammoth", pts, "32-true", []), group
    for pts in (points, small_points):  # model.channels_last (the default) against the contiguous layout
        runs[f"mammoth_{kpts(pts)}_fp32_contiguous"] = ("mammoth", pts, "32-true", ["model.channels_last=false"])
    if before:  # the plain path this issue started from: decorated pillar net, per-parameter AdamW loop
        runs[f"mammoth_{kpts(points)}_fp32_before"] = ("mammoth", points, "32-true",
                                                          ["model.encoders.lidar.train_pillars=decorated",
                                                           "optim.implementation=for_loop"])
    fns, counters = {}, {}
    for name, (exp, pts, prec, ov) in runs.items():
        fns[name], counters[name] = training_step_fn(exp, batch, pts, prec, overrides=ov, group=groups.get(name, 1))
    progress(f"training: {len(fns)} configurations built")
    gc.collect()
    reset_peak_rss()
    cpu_times: dict[str, list[float]] = {k: [] for k in fns}

    def with_cpu(name: str) -> Callable[[], None]:
        def run() -> None:
            c = time.process_time()
            fns[name]()
            cpu_times[name].append(time.process_time() - c)
        return run

    times = interleave({k: with_cpu(k) for k in fns}, repeats, warmup=1)
    progress("training: timed")
    rates = results.get("matmul_gflops", {})
    out: dict[str, Any] = {"batch": batch, "points_per_scan": points, "small_points_per_scan": small_points,
                           "peak_rss_mb_all_configs": peak_rss_mb(), "peak_gpu_mb_all_configs": peak_gpu_mb()}
    gflop_cache: dict[tuple[str, int], float] = {}
    for name, (exp, pts, prec, ov) in runs.items():
        s = stats(times[name])
        sps = batch / (s["median_ms"] / 1e3)
        key = (exp if exp == "nomad" else f"{exp}_{pts}", len(ov), groups.get(name, 1))
        if key not in gflop_cache:  # FLOPs do not depend on the precision; count a 2-sample step and scale
            m = max(2, groups.get(name, 1))
            gflop_cache[key] = counters[name](m) / m / 1e9
        gps = gflop_cache[key]
        cpu_ms = statistics.median(cpu_times[name][-len(times[name]):]) * 1e3
        rate = rates.get("bf16" if prec == "bf16-mixed" else "fp32")
        r = {"experiment": exp, "points_per_scan": pts, "precision": prec, "overrides": ov,
             "frame_groups": groups.get(name, 1), **s,
             "samples_per_s": round(sps, 2), "process_cpu_ms_median": round(cpu_ms, 1),
             "gflop_per_sample": round(gps, 2), "achieved_gflops": round(gps * sps, 1),
             "fraction_of_matmul_peak": round(gps * sps / rate, 3) if rate else None,
             "projection_paper_schedule_h": round(PAPER_SCHEDULE_SAMPLES / sps / 3600, 1)}
        if exp == "mammoth" and pts == small_points and not ov:
            r["projection_cpu_recipe_min"] = round(recipe[0] * recipe[1] / sps / 60, 1)
        out[name] = r
    out["projection_note"] = (f"paper: {PAPER_SCHEDULE_SAMPLES:,} samples (20 epochs x 9 h at 4 Hz, batch 100) at "
                              f"this batch-{batch} rate on this device; CPU recipe: {recipe[0]} x {recipe[1]} "
                              f"samples (conf/scale/cpu.yaml) at {small_points} points")
    b = f"mammoth_{kpts(points)}_fp32_before"
    out["channels_last_speedup"] = {  # samples/s in NHWC over contiguous, same run, interleaved
        kpts(pts): round(out[f"mammoth_{kpts(pts)}_fp32"]["samples_per_s"]
                         / out[f"mammoth_{kpts(pts)}_fp32_contiguous"]["samples_per_s"], 3)
        for pts in (points, small_points) if f"mammoth_{kpts(pts)}_fp32" in out}
    if b in out:
        out["speedup_vs_before"] = {k: round(v["samples_per_s"] / out[b]["samples_per_s"], 2)
                                    for k, v in out.items() if isinstance(v, dict) and "samples_per_s" in v
                                    and v["experiment"] == "mammoth" and v["points_per_scan"] == points}
    results["training"] = out
    progress("training done")


def bench_train_loop(batch: int, steps: int, precision: str, points: int, results: dict) -> None:
    """``steps`` consecutive training steps of MAMMOTH (the GPU check: batch 100, bf16-mixed): samples/s over
    the steps after the first 5% (compile/allocator warm-up), peak memory, loss at the start and the end."""
    step, _ = training_step_fn("mammoth", batch, points, precision)
    gc.collect()
    reset_peak_rss()
    ts = []
    for _ in range(steps):
        ts.append(timed(step))
    warm = max(1, steps // 20)
    steady = ts[warm:] or ts
    sps = batch * len(steady) / sum(steady)
    results["train_loop"] = {"batch": batch, "steps": steps, "precision": precision, "points_per_scan": points,
                             "samples_per_s": round(sps, 2), "first_step_s": round(ts[0], 2),
                             "median_step_ms": stats(steady)["median_ms"], "peak_gpu_mb": peak_gpu_mb(),
                             "peak_rss_mb": peak_rss_mb(),
                             "projection_paper_schedule_h": round(PAPER_SCHEDULE_SAMPLES / sps / 3600, 2)}
    progress(f"train loop: {steps} steps at batch {batch}, {sps:.1f} samples/s")


# ------------------------------------------------------------------------------------------ report
def goals(results: dict) -> list[dict]:
    rows = []

    def add(name, value, goal, met):
        rows.append({"figure": name, "value": value, "goal": goal, "met": bool(met)})

    p = results.get("policy_step", {})
    if p:
        best = min(p["mammoth_cached"]["median_ms"], p.get("mammoth_cached_traced", {}).get("median_ms", 1e9))
        add("MAMMOTH step, caches on, exact fp32 (best backend), median ms", best, "<= 60 ms", best <= 60)
        add("MAMMOTH step, caches on (eager), median ms", p["mammoth_cached"]["median_ms"], "<= 60 ms",
            p["mammoth_cached"]["median_ms"] <= 60)
        add("MAMMOTH step, caches on, eager before this issue's levers, median ms",
            p["mammoth_cached_eager_baseline"]["median_ms"], "(reference)", True)
        add("MAMMOTH step, caches off, median ms", p["mammoth_uncached"]["median_ms"], "(reference)", True)
        nomad = min(p["nomad_cached"]["median_ms"], p.get("nomad_cached_traced", {}).get("median_ms", 1e9))
        add("NoMaD step, caches on (best backend), median ms", nomad, "(reference)", True)
        mixed = p.get("mammoth_cached_traced_mixed_bf16")
        if mixed:
            add("MAMMOTH step, caches on, traced + mixed bf16 (LiDAR backbone, MoE experts), median ms",
                mixed["median_ms"], "<= 60 ms", mixed["median_ms"] <= 60)
            add("  its max trajectory difference vs fp32 (m), same noise",
                mixed["vs_fp32_traced"]["max_abs_traj_diff_m"], "(report)", True)
        peak = p.get("mammoth_cached_traced", p["mammoth_cached"]).get("peak_rss_mb")
        add("MAMMOTH step, caches on (best backend), peak RSS MB", peak, "(report)", True)
    bk = results.get("backends", {})
    if bk.get("skipped"):
        add("MAMMOTH step on ONNX Runtime beside traced", "skipped", bk["skipped"], False)
    elif bk:
        names = ("eager", "traced", "onnx", "export")
        add("MAMMOTH step, caches on, exact fp32 side by side: eager / traced / ONNX Runtime / torch.export, "
            "median ms", " / ".join(str(bk[k]["median_ms"]) for k in names), "(report)", True)
        add("MAMMOTH step, caches on, ONNX Runtime (exact fp32), median ms", bk["onnx"]["median_ms"], "<= 60 ms",
            bk["onnx"]["median_ms"] <= 60)
        add("  ONNX Runtime / traced step time (same run)", bk["onnx_over_traced"], "(report)", True)
        add("  ONNX Runtime vs eager, max trajectory difference (m), same noise",
            bk["onnx"]["vs_eager"]["max_abs_traj_diff_m"], "<= 1e-4", bk["onnx"]["vs_eager"]["max_abs_traj_diff_m"] <= 1e-4)
        add("  fastest exact fp32 backend in this run", bk["fastest"], "(report)", True)
        add("  ONNX export of the policy (torch.export capture + ONNX conversion), s",
            round(bk["build"]["torch_export_s"] + bk["build"]["onnx_export_s"], 1), "(report)", True)
    m = results.get("moe", {})
    if m:
        add("MoE sparse vs dense speed-up, forward", m["speedup_fwd"], ">= 3x", m["speedup_fwd"] >= 3)
        add("MoE sparse vs dense speed-up, forward+backward", m["speedup_fwd_bwd"], ">= 3x", m["speedup_fwd_bwd"] >= 3)
    ex = results.get("experts", {})
    for e in (8, 16, 32):
        r = ex.get(f"experts_{e}")
        if r:
            add(f"MAMMOTH step, caches on, {e} experts ({ex['step_backend']}), median ms",
                r["mammoth_cached_step"]["median_ms"], "(report)", True)
            add(f"  MoE layer at 18 tokens, {e} experts: gathered {r['rows_gathered']} rows vs padded "
                f"{r['rows_padded']}, median ms", f"{r['layer_gathered_traced']['median_ms']} vs "
                f"{r['layer_padded_traced']['median_ms']}", "(report)", True)
    h = results.get("heuristic", {})
    if h:
        add("heuristic on vs off, relative difference (paired median of ratios)", h["paired_relative_difference"],
            "< 5%", h["paired_relative_difference"] < 0.05)
    tr = results.get("training", {})
    loop = results.get("train_loop")
    if loop:
        add(f"training loop samples/s, MAMMOTH batch {loop['batch']} {loop['precision']}, {loop['steps']} steps",
            loop["samples_per_s"], "(report)", True)
        add("  its peak GPU memory MB", loop["peak_gpu_mb"], "(report)", True)
    if tr:
        k = kpts(tr["points_per_scan"])
        cfgs = {n: v for n, v in tr.items() if isinstance(v, dict) and "samples_per_s" in v}
        best48 = max((v["samples_per_s"] for n, v in cfgs.items() if n.startswith(f"mammoth_{k}_")
                      and not v["overrides"] and v.get("frame_groups", 1) == 1), default=None)
        grouped = max((v for n, v in cfgs.items() if n.startswith(f"mammoth_{k}_") and v.get("frame_groups", 1) > 1),
                      key=lambda v: v["samples_per_s"], default=None)
        for n, v in cfgs.items():
            add(f"training samples/s, {n} (batch {tr['batch']})", v["samples_per_s"], "(report)", True)
        if best48 is not None:
            add(f"training samples/s, MAMMOTH {k} points, best precision (batch {tr['batch']})", best48,
                f">= 10 (was {TRAINING_BEFORE['mammoth_48k']})", best48 >= 10)
        if grouped is not None:
            add(f"training samples/s, MAMMOTH {k} points, batches of {grouped['frame_groups']} neighbouring anchors "
                f"(data.frame_groups, shared frames encoded once; batch {tr['batch']})", grouped["samples_per_s"],
                ">= 10", grouped["samples_per_s"] >= 10)
        for size, ratio in tr.get("channels_last_speedup", {}).items():
            add(f"training samples/s, MAMMOTH {size} points fp32, channels-last / contiguous (model.channels_last)",
                ratio, "> 1", ratio > 1)
        nomad = cfgs.get("nomad_fp32")
        if nomad:
            add("training samples/s, NoMaD config fp32", nomad["samples_per_s"],
                f">= {TRAINING_BEFORE['nomad']} (before)", nomad["samples_per_s"] >= TRAINING_BEFORE["nomad"])
        for n, v in cfgs.items():
            if "projection_cpu_recipe_min" in v:
                add(f"CPU recipe projected training wall time, {n} (min)", v["projection_cpu_recipe_min"],
                    "(report)", True)
        best = max(cfgs.values(), key=lambda v: v["samples_per_s"] if v["experiment"] == "mammoth"
                   and v["points_per_scan"] == tr["points_per_scan"] else -1)
        add(f"paper schedule projected on this device, {best['precision']} (h)", best["projection_paper_schedule_h"],
            "(report)", True)
    return rows


def print_table(rows: list[dict]) -> None:
    print("\n| figure | value | goal | met |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['figure']} | {r['value']} | {r['goal']} | {'yes' if r['met'] else 'NO'} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--train-batch", type=int, default=8)
    ap.add_argument("--train-points", type=int, default=POINTS, help="LiDAR points per scan (paper: 48,000)")
    ap.add_argument("--train-small-points", type=int, default=6000,
                    help="the reduced point count measured beside it (conf/scale/cpu.yaml: 6,000)")
    ap.add_argument("--train-precisions", default="32-true,bf16-mixed")
    ap.add_argument("--no-train-before", action="store_true", help="skip the pre-issue-13 reference configuration")
    ap.add_argument("--train-steps", type=int, default=300, help="steps of --only trainloop (the GPU check)")
    ap.add_argument("--recipe-batch", type=int, default=16, help="CPU recipe batch (conf/scale/cpu.yaml)")
    ap.add_argument("--recipe-steps", type=int, default=900, help="CPU recipe optimizer steps (conf/scale/cpu.yaml)")
    ap.add_argument("--train-repeats", type=int, default=2)
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "policy.json"))
    ap.add_argument("--only", default="step,backends,moe,experts,heuristic,training,floor")
    ap.add_argument("--quick", action="store_true", help="fewer repeats (smoke run)")
    ap.add_argument("--device", default="cpu", help="cpu or cuda (the GPU script)")
    args = ap.parse_args(argv)
    global DEVICE
    DEVICE = torch.device(args.device)
    torch.set_num_threads(args.threads)
    reps = 3 if args.quick else args.repeats
    only = set(args.only.split(","))
    results: dict[str, Any] = {
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
                    "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
                    "amx": "amx_bf16" in Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else None,
                    "load1_start": load1()},
        "device": str(DEVICE) if DEVICE.type == "cpu" else torch.cuda.get_device_name(),
    }
    t0 = time.perf_counter()
    if "floor" in only:
        results["matmul_gflops"] = {"fp32": round(matmul_rate(torch.float32), 1), "bf16": round(matmul_rate(torch.bfloat16), 1)}
    if "step" in only:
        bench_policy_step(reps, results)
    if "backends" in only:
        bench_backends(reps, results)
    if "moe" in only:
        bench_moe(reps, results)
    if "experts" in only:
        bench_experts(reps, results)
    if "heuristic" in only:
        bench_heuristic(reps, results)
    if "training" in only:
        bench_training(args.train_batch, 2 if args.quick else args.train_repeats, results, points=args.train_points,
                       small_points=args.train_small_points, precisions=tuple(args.train_precisions.split(",")),
                       before=not args.no_train_before, recipe=(args.recipe_batch, args.recipe_steps))
    if "trainloop" in only:
        bench_train_loop(args.train_batch, args.train_steps, args.train_precisions.split(",")[-1], args.train_points,
                         results)
    if "floor" in only and "matmul_gflops" in results:
        rate = results["matmul_gflops"]["fp32"]
        floor = {}
        if "policy_step" in results:
            p = results["policy_step"]["mammoth_cached"]
            floor["policy_step"] = {"gflop": p["gflop"], "measured_ms": p["median_ms"],
                                    "floor_ms_at_fp32_matmul_rate": round(p["gflop"] / rate * 1e3, 2),
                                    "fraction_of_peak": round(p["gflop"] / rate * 1e3 / p["median_ms"], 3)}
        if "training" in results:
            for name, t in results["training"].items():
                if isinstance(t, dict) and "gflop_per_sample" in t:
                    floor[f"training_step_{name}"] = {"gflop_per_sample": t["gflop_per_sample"],
                                                      "achieved_gflops": t["achieved_gflops"],
                                                      "fraction_of_matmul_peak": t["fraction_of_matmul_peak"]}
        results["floor"] = floor
    results["machine"]["load1_end"] = load1()
    results["wall_s"] = round(time.perf_counter() - t0, 1)
    results["goals"] = goals(results)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    print_table(results["goals"])
    print(f"\nwrote {out} in {results['wall_s']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
