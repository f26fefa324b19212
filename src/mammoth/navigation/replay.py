"""``mammoth-replay``: run a checkpoint over a bag and write what a person wants to look at.

    mammoth-replay CHECKPOINT BAG [-o out.mp4|out.png] [--source sim] [--modalities rgb,lidar]
                   [--realtime] [--rate 4] [--fps F] [--max-steps N] [--goal-image img.png] [--rerun out.rrd]
                   [--no-progress] [--set key=value ...]   # any conf/navigation/default.yaml key

Messages are decoded with the data pipeline's decoders (:mod:`mammoth.data.bags.decoders`) and fed to a
:class:`~mammoth.navigation.navigator.Navigator` by header stamp; the policy steps every ``1 / rate`` s of
bag time (as fast as possible, or paced to the wall clock with ``--realtime``). Modalities left out of
``--modalities`` are never fed, so the runtime masks them (exactly how a failed sensor is handled).
Every step draws the camera image with the candidate trajectories in one colour and the chosen one in
another (paper Fig. 2), the predicted cost per waypoint and the predicted distance; the frames go to an
H.264 MP4 (:class:`mammoth.navigation.video.Mp4Writer`: plays in browsers and W&B; at ``--fps``, default the
step rate, i.e. real time) or one PNG image strip. ``--rerun`` also writes a Rerun recording when
``rerun-sdk`` is importable (camera, point cloud, trajectories). A progress bar of bag seconds is shown on
a terminal (``--no-progress`` or ``MAMMOTH_PROGRESS=0``: none).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mammoth.data.bags import decoders as dec
from mammoth.data.bags.reader import iter_raw, open_bag
from mammoth.data.sources import load_source
from mammoth.navigation.config import as_plain, load_navigation_config
from mammoth.navigation.navigator import RUNTIME_MODALITIES, Navigator
from mammoth.navigation.video import Mp4Writer, progress_bar
from mammoth.navigation.viz import PinholeCamera, image_strip, render_step
from mammoth.training.module import load_eval_policy

log = logging.getLogger("mammoth.replay")


def decode_sensor(modality: str, msgtype: str, msg: Any) -> Any:
    """A deserialised message -> the Navigator's input for ``modality`` (same decoders as the bag reader)."""
    if modality in ("rgb", "thermal", "goal"):
        img = dec.decode_compressed_image(msg) if msgtype.endswith("CompressedImage") else dec.decode_image(msg)
        if modality in ("rgb", "goal") and img.ndim == 2:
            img = cv2.cvtColor(img if img.dtype == np.uint8 else (img >> 8).astype(np.uint8), cv2.COLOR_GRAY2RGB)
        if modality == "thermal" and img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        return img
    if modality == "depth":  # 32FC1 metres or 16UC1 millimetres; the Navigator converts as the pipeline does
        return dec.decode_image(msg)
    if modality == "lidar":
        if msgtype.endswith("PointCloud2"):
            return dec.decode_pointcloud2(msg)
        return dec.decode_livox_custom(msg)
    if modality == "odom":  # ego speed: norm of the twist, as the dataset's velocity
        o = dec.decode_odometry(msg)
        return float(np.linalg.norm(o[7:10]))
    raise KeyError(modality)


def iter_sensor_messages(bag: Path, topics: dict[str, str],
                         on_open: Callable[[Any], None] | None = None) -> Iterator[tuple[str, float, Any]]:
    """``(modality, header stamp s, decoded data)`` in log order; undecodable messages are skipped (logged).
    ``on_open(reader)`` is called once the bag is open (e.g. to read its duration)."""
    by_topic = {t: m for m, t in topics.items()}
    with open_bag(bag) as reader:
        if on_open is not None:
            on_open(reader)
        for topic, msgtype, log_t, raw in iter_raw(reader, bag, list(by_topic)):
            m = by_topic[topic]
            try:
                msg = reader.deserialize(raw, msgtype)
                stamp = (dec.stamp_ns(msg) or log_t) * 1e-9
                yield ("velocity" if m == "odom" else m), stamp, decode_sensor(m, msgtype, msg)
            except dec.DecodeError as err:
                log.warning("%s: skipping a %s message: %s", bag, topic, err)


@dataclass
class ReplayResult:
    """What a replay produced."""

    steps: int = 0
    output: Path | None = None
    rerun: Path | None = None
    safe_stops: int = 0
    wall_s: float = 0.0
    step_ms: list[float] = field(default_factory=list)
    summary: list[dict] = field(default_factory=list)


class _Rerun:
    """Optional Rerun logging (``rerun-sdk``); a no-op when the package is missing."""

    def __init__(self, path: Path | None) -> None:
        self.rr = None
        if path is None:
            return
        try:
            import rerun as rr  # type: ignore[import-not-found]
        except ImportError:
            log.warning("rerun-sdk is not installed (pip install 'mammoth[rerun]'); no .rrd written")
            return
        rr.init("mammoth-replay")
        rr.save(str(path))
        self.rr, self.path = rr, path

    def log(self, t: float, image: np.ndarray | None, points: np.ndarray | None, out: Any) -> None:
        rr = self.rr
        if rr is None:
            return
        if hasattr(rr, "set_time"):
            rr.set_time("bag_time", duration=t)
        else:  # rerun < 0.23
            rr.set_time_seconds("bag_time", t)
        if image is not None:
            rr.log("camera/image", rr.Image(image))
        if points is not None and len(points):
            rr.log("lidar/points", rr.Points3D(points[:, :3]))
        z = np.zeros((out.trajectories.shape[1] + 1, 1), np.float32)
        strips = [np.concatenate([np.concatenate([np.zeros((1, 2)), tr]), z], 1) for tr in out.trajectories]
        rr.log("trajectories/candidates", rr.LineStrips3D(strips, colors=[(0, 200, 255)]))
        rr.log("trajectories/chosen", rr.LineStrips3D([strips[out.chosen_index]], colors=[(255, 40, 200)]))
        if out.distance is not None:
            rr.log("policy/distance", rr.Scalars(out.distance) if hasattr(rr, "Scalars") else rr.Scalar(out.distance))


def replay(
    policy: Any,
    bag: str | Path,
    output: str | Path,
    cfg: Any = None,
    modalities: Sequence[str] | None = None,
    source: str | None = None,
    realtime: bool | None = None,
    rate_hz: float | None = None,
    max_steps: int | None = None,
    goal_image: np.ndarray | None = None,
    rerun_path: str | Path | None = None,
    fps: float | None = None,
    progress: bool | None = None,
) -> ReplayResult:
    """Run ``policy`` over ``bag`` and write an H.264 MP4 (``.mp4``, ``fps`` frames per second, default the
    step rate) or an image strip (``.png``) to ``output``. ``progress``: a bar of bag seconds (``None``: only
    on a terminal, and not with ``MAMMOTH_PROGRESS=0``)."""
    cfg = as_plain(cfg if cfg is not None else load_navigation_config())
    rc = cfg["replay"]
    src = load_source(source or rc["source"])
    rate = float(rate_hz or rc["rate_hz"])
    realtime = bool(rc["realtime"] if realtime is None else realtime)
    max_steps = max_steps if max_steps is not None else rc.get("max_steps")
    nav = Navigator(policy, cfg, seed=int(rc.get("seed", 0)))
    wanted = list(modalities or rc.get("modalities") or nav.modalities)
    unknown = [m for m in wanted if m not in RUNTIME_MODALITIES]
    if unknown:
        raise ValueError(f"--modalities: unknown {unknown}; choose from {', '.join(RUNTIME_MODALITIES)}")
    topics = {}
    for m in wanted:
        key = "odom" if m == "velocity" else m
        if src.topic(key):
            topics[key] = src.topic(key)
    if "rgb" not in topics and src.topic("rgb"):
        topics["rgb"] = src.topic("rgb")  # always read: it is what gets drawn (fed only if wanted)
    if goal_image is not None:
        nav.set_goal(goal_image)
    camera = PinholeCamera.from_config(cfg["camera"])
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    rr = _Rerun(Path(rerun_path) if rerun_path else None)

    frames: list[np.ndarray] = []
    fps = float(fps or rc.get("fps") or rate)
    writer = Mp4Writer(output, fps) if output.suffix.lower() == ".mp4" else None
    progress = rc.get("progress") if progress is None else progress
    bar = progress_bar(0.0, enabled=progress, desc=f"replay {Path(bag).name}", unit="bag s",
                       bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} bag s [{elapsed}<{remaining}]")
    res = ReplayResult(output=output)
    last_rgb: np.ndarray | None = None
    last_points: np.ndarray | None = None
    next_t: float | None = None
    wall0 = time.perf_counter()
    bag_t0: float | None = None

    def on_open(reader: Any) -> None:
        seconds = max(float(reader.duration) * 1e-9, 1.0 / rate)
        bar.reset(total=min(seconds, max_steps / rate) if max_steps else seconds)

    def do_step(t: float) -> None:
        if realtime and bag_t0 is not None:
            lag = (t - bag_t0) - (time.perf_counter() - wall0)
            if lag > 0:
                time.sleep(lag)
        out = nav.step(t)
        res.steps += 1
        res.safe_stops += int(out.safe_stop)
        res.step_ms.append(out.timings_ms.get("total", float("nan")))
        res.summary.append({"t": t, "chosen": out.chosen_index, "safe_stop": out.safe_stop, "distance": out.distance,
                            "cost": None if out.costs is None else float(out.costs[out.chosen_index].mean()),
                            "masked": out.health.masked})
        base = last_rgb if last_rgb is not None else np.zeros((camera.height, camera.width, 3), np.uint8)
        frame = render_step(base, out, camera, res.steps, t0=bag_t0 or 0.0)
        rr.log(t, last_rgb, last_points, out)
        if writer is not None:
            writer.write(frame)
        else:
            frames.append(frame)
        bar.update(max(0.0, min(t - (bag_t0 or t), bar.total or float("inf")) - bar.n))

    try:
        for m, stamp, data in iter_sensor_messages(Path(bag), topics, on_open):
            if bag_t0 is None:
                bag_t0 = stamp
                next_t = stamp + 1.0 / rate
            while next_t is not None and stamp >= next_t:
                do_step(next_t)
                next_t += 1.0 / rate
                if max_steps and res.steps >= max_steps:
                    break
            if max_steps and res.steps >= max_steps:
                break
            if m == "rgb":
                last_rgb = data
            if m == "lidar":
                last_points = data
            if m in wanted:
                nav.observe(m, stamp, data)
        if writer is not None:
            writer.close()  # written under a temporary name, renamed into place only now
    finally:
        if writer is not None:
            writer.abort()  # after an error: no half-written MP4 at ``output``
        bar.close()
    if writer is None and frames:
        cols = int(rc.get("strip_columns", 4))
        pick = np.linspace(0, len(frames) - 1, min(len(frames), 4 * cols)).round().astype(int)
        strip = image_strip([frames[i] for i in dict.fromkeys(pick)], cols)
        cv2.imwrite(str(output), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
    res.wall_s = time.perf_counter() - wall0
    res.rerun = getattr(rr, "path", None)
    return res


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mammoth-replay", description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", help="mammoth checkpoint (.ckpt) or an exported TorchScript folder")
    ap.add_argument("bag", help="ROS1 .bag, ROS2 folder, .mcap or .db3")
    ap.add_argument("-o", "--output", default=None, help="out.mp4 or out.png (default: replay.output)")
    ap.add_argument("--source", default=None, help="topic map name or YAML (default: replay.source)")
    ap.add_argument("--modalities", default=None, help="comma-separated subset, e.g. rgb,lidar")
    ap.add_argument("--realtime", action="store_true", help="pace steps to the wall clock")
    ap.add_argument("--rate", type=float, default=None, help="policy steps per second of bag time")
    ap.add_argument("--fps", type=float, default=None, help="MP4 frames per second (default: --rate, real time)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar (also MAMMOTH_PROGRESS=0)")
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--goal-image", default=None, help="goal image file (goal mode); exploration without")
    ap.add_argument("--rerun", default=None, help="also write a Rerun recording (.rrd) if rerun-sdk is installed")
    ap.add_argument("--config", default="default", help="navigation config name or YAML")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="navigation config overrides")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = load_navigation_config(args.config, args.set)
    ckpt = Path(args.checkpoint)
    if ckpt.is_dir():
        from mammoth.navigation.export import TracedBackend

        policy: Any = TracedBackend.load(ckpt)
    else:
        policy = load_eval_policy(ckpt)
    goal = None
    if args.goal_image:
        g = cv2.imread(args.goal_image, cv2.IMREAD_COLOR)
        if g is None:
            ap.error(f"cannot read --goal-image {args.goal_image}")
        goal = cv2.cvtColor(g, cv2.COLOR_BGR2RGB)
    mods = args.modalities.split(",") if args.modalities else None
    res = replay(policy, args.bag, args.output or cfg.replay.output, cfg, mods, args.source, args.realtime or None,
                 args.rate, args.max_steps, goal, args.rerun, fps=args.fps,
                 progress=False if args.no_progress else None)
    med = float(np.median(res.step_ms)) if res.step_ms else float("nan")
    print(json.dumps({"steps": res.steps, "output": str(res.output), "safe_stops": res.safe_stops,
                      "wall_s": round(res.wall_s, 2), "median_step_ms": round(med, 1),
                      "rerun": str(res.rerun) if res.rerun else None}))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
