#!/usr/bin/env bash
# Policy benchmarks on a GPU machine: the same suite as the CPU run (benchmarks/bench_policy.py), on CUDA,
# plus the CPU figures pinned to 2 cores of the same machine for a side-by-side comparison.
# Usage (repository root, venv installed): bash benchmarks/gpu_policy.sh [OUT_DIR]   (a few minutes)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${1:-benchmarks/results}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || true
# GPU: policy step (eager, caches on/off, NoMaD), MoE sparse vs dense, heuristic on/off, training at batch 100.
timeout 900 "$PY" benchmarks/bench_policy.py --device cuda --repeats 20 --train-batch 100 --train-repeats 5 \
  --out "$OUT/policy_gpu.json"
# CPU on 2 pinned cores of the same machine (quiet cores: the figure the 60 ms goal refers to).
if command -v taskset >/dev/null; then
  timeout 900 taskset -c 0,1 "$PY" benchmarks/bench_policy.py --threads 2 --repeats 10 --train-batch 16 \
    --only step,moe,heuristic,floor --out "$OUT/policy_cpu2_on_gpu_host.json"
fi
