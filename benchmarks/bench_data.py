"""Data pipeline benchmark: preprocessing speed (multiple of real time) and DataLoader samples/s.

Builds a ROS1 bag like a TartanDrive drive: RGB 1024x544 rgb8 and a 48,000-point Livox PointXYZRTL
LiDAR at 10 Hz, IMU at 200 Hz and odometry at 50 Hz for ``--seconds`` (30 s), preprocesses it and
times a DataLoader over the result. Writes ``benchmarks/results/data.json``.

    python benchmarks/bench_data.py [--seconds 30] [--workers 2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from mammoth.data.bags.writer import BagWriter
from mammoth.data.batch import validate_batch
from mammoth.data.datamodule import MammothDataModule
from mammoth.data.preprocess import preprocess_bags
from mammoth.data.sources import parse_source

TOPICS = {"rgb": "/camera/rgb/image_raw", "thermal": None, "lidar": "/livox/lidar", "imu": "/imu/data",
          "odom": "/odom", "depth": None}


def build_bag(path: Path, seconds: float, n_points: int = 48_000, cam_hw: tuple[int, int] = (544, 1024)) -> Path:
    """A realistic bag: 10 Hz RGB + LiDAR, 200 Hz IMU, 50 Hz odometry, robot driving a gentle curve."""
    rng = np.random.default_rng(0)
    base_img = rng.integers(0, 255, (*cam_hw, 3), dtype=np.uint8)
    scans = []
    for _ in range(4):  # a few distinct scans, cycled (generation is not what is benchmarked)
        ang = rng.uniform(-0.6, 0.6, n_points)
        rad = rng.uniform(0.5, 40.0, n_points)
        pts = np.column_stack([rad * np.cos(ang), rad * np.sin(ang), rng.uniform(-2, 3, n_points),
                               rng.uniform(0, 255, n_points)]).astype(np.float32)
        pts[rng.random(n_points) < 0.05, :3] = 0.0  # Livox lost returns
        scans.append(pts)
    t0 = 1_700_000_000.0
    events = [(t0 + i / 50.0, "odom") for i in range(int(seconds * 50) + 1)]
    events += [(t0 + i / 200.0, "imu") for i in range(int(seconds * 200) + 1)]
    events += [(t0 + i / 10.0 + 0.003, "rgb") for i in range(int(seconds * 10))]
    events += [(t0 + i / 10.0 + 0.006, "lidar") for i in range(int(seconds * 10))]
    events.sort()
    with BagWriter(path, "ros1") as bw:
        for i, (ts, kind) in enumerate(events):
            ns = int(ts * 1e9)
            rel = ts - t0
            if kind == "odom":
                yaw = 0.05 * rel
                x, y = 20 * math.sin(yaw), 20 * (1 - math.cos(yaw))
                bw.write_odometry("/odom", ns, (x, y, 0.0), (0, 0, math.sin(yaw / 2), math.cos(yaw / 2)),
                                  (1.0, 0.0, 0.0), (0.0, 0.0, 0.05))
            elif kind == "imu":
                bw.write_imu("/imu/data", ns, (0.0, 0.0, 9.81 + 0.5 * math.sin(2 * math.pi * 12 * rel)), (0, 0, 0.05))
            elif kind == "rgb":
                bw.write_image("/camera/rgb/image_raw", ns, np.roll(base_img, i, axis=1), "rgb8")
            else:
                bw.write_pointcloud("/livox/lidar", ns, scans[i % len(scans)], layout="livox_xyzrtl")
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3, help="preprocessing runs; the best is reported")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--loader-samples", type=int, default=1024)
    ap.add_argument("--keep", type=Path, default=None, help="keep the bag and dataset here")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "data.json")
    args = ap.parse_args()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="mammoth-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        bag = work / "bench.bag"
        if not bag.exists():
            t = time.perf_counter()
            build_bag(bag, args.seconds)
            print(f"built {bag} ({bag.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - t:.1f} s")
        source = parse_source({"name": "bench", "topics": TOPICS}, where="<bench>")
        ds_dir = work / "dataset"
        shutil.rmtree(ds_dir, ignore_errors=True)
        # warm the page cache so the timing measures decoding, not the first disk read
        with open(bag, "rb") as fh:
            while fh.read(1 << 24):
                pass
        load_before = os.getloadavg()[0]
        walls, cpus = [], []
        for _ in range(args.repeat):  # best of N, as timeit does: other processes only ever slow a run down
            shutil.rmtree(ds_dir, ignore_errors=True)
            t, c = time.perf_counter(), time.process_time()
            preprocess_bags([bag], source, ds_dir, workers=args.workers, progress=False)
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
        pre_s, cpu_s = min(walls), min(cpus)
        rt = args.seconds / pre_s
        print(f"preprocess: best {pre_s:.2f} s / median {sorted(walls)[len(walls) // 2]:.2f} s wall "
              f"({cpu_s:.2f} s CPU, all threads) for {args.seconds:.0f} s of data = {rt:.1f}x real time "
              f"(1-min load average before: {load_before:.1f} on {os.cpu_count()} cores)")

        results_loader = {}
        for nw, max_points in ((0, 16384), (args.workers, 16384), (args.workers, 4096)):
            dm = MammothDataModule(datasets=[{"path": str(ds_dir), "weight": 1.0}], batch_size=args.batch_size,
                                   num_workers=nw, samples_per_epoch=args.loader_samples, max_points=max_points,
                                   val_fraction=0.2)
            dm.setup()
            loader = dm.train_dataloader()
            n = 0
            it = iter(loader)
            first = next(it)  # worker start-up is not throughput
            validate_batch(first, 4, 8)
            t = time.perf_counter()
            for batch in it:
                n += batch["waypoints"].shape[0]
            dt = time.perf_counter() - t
            results_loader[f"workers_{nw}_max_points_{max_points}"] = n / dt
            print(f"loader ({nw} workers, batch {args.batch_size}, <= {max_points} points/scan): "
                  f"{n / dt:.0f} samples/s")
        result = {
            "bag_seconds": args.seconds,
            "bag_mb": round(bag.stat().st_size / 1e6, 1),
            "streams": "RGB 1024x544 rgb8 10 Hz, LiDAR 48000 pts Livox XYZRTL 10 Hz, IMU 200 Hz, odom 50 Hz",
            "preprocess_seconds": round(pre_s, 3),
            "preprocess_seconds_all_runs": [round(w, 3) for w in walls],
            "preprocess_x_realtime": round(rt, 2),
            "preprocess_cpu_seconds": round(cpu_s, 3),
            "preprocess_x_realtime_per_cpu_second": round(args.seconds / cpu_s, 2),
            "load_average_before": round(load_before, 2),
            "preprocess_workers": args.workers,
            "loader_samples_per_s": {k: round(v, 1) for k, v in results_loader.items()},
            "loader_batch_size": args.batch_size,
            "cpu_count": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "platform": platform.platform(),
        }
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
        print(f"wrote {args.out}")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
