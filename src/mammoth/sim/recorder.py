"""Drive the expert through worlds and record ROS bags (ROS1 ``.bag`` or ROS2 MCAP) with real message
types, on the topics of a platform's topic map (``conf/data/source/<name>.yaml``)."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from mammoth.sim.config import load_config
from mammoth.sim.expert import Expert
from mammoth.sim.sim import Simulator, reset_reason
from mammoth.sim.world import generate_world, split_seed

#: bag stamps start here (ns) so that they look like wall-clock ROS time, not 0
EPOCH_NS = 1_700_000_000 * 10**9
EXT = {"ros1": ".bag", "mcap": ".mcap", "db3": ".db3"}


@dataclass
class RecordResult:
    """One recorded bag and what happened while recording it."""

    path: Path
    seed: int
    biome: str
    night: bool
    seconds: float
    counts: dict[str, int]
    metrics: dict[str, Any]


def _yaw_quat_xyzw(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def _quat_mul_xyzw(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def imu_to_axis(v: np.ndarray, axis: str) -> np.ndarray:
    """Express a vector of our z-up IMU frame in a sensor frame whose ``axis`` (x, y, z, -x, -y, -z)
    points up, as the platform's topic map declares (a right-handed rotation of the axes)."""
    x, y, z = v
    return {"z": np.array([x, y, z]), "-z": np.array([x, -y, -z]), "y": np.array([x, z, -y]),
            "-y": np.array([x, -z, y]), "x": np.array([z, y, -x]), "-x": np.array([-z, y, x])}[axis]


class SensorBag:
    """Writes a simulator's sensor samples (the ``callback`` of :meth:`Simulator.advance`) and the expert's
    intended path into an open :class:`~mammoth.data.bags.writer.BagWriter`, on a topic map's topics and with
    its conventions (yaw offset, IMU axis, thermal counts). ``counts`` tallies the messages per modality."""

    def __init__(self, bag: Any, src: Any, sim: Simulator, rc: Any) -> None:
        self.bag, self.src, self.sim, self.rc = bag, src, sim, rc
        self.topics = {m: src.topic(m) for m in ("rgb", "thermal", "lidar", "imu", "odom", "depth")}
        self.wanted = [m for m, t in self.topics.items() if t]
        self.counts = {m: 0 for m in self.wanted}
        self._yaw_fix = _yaw_quat_xyzw(-src.yaw_offset)  # the pipeline adds yaw_offset back
        self._cpk = float(src.thermal.counts_per_kelvin)
        self._axis = src.imu_vertical_axis

    def write(self, m: str, stamp: float, data: Any) -> None:
        """One sensor sample ``data`` of modality ``m`` at simulated time ``stamp`` (s)."""
        bag, rc, t = self.bag, self.rc, self.topics.get(m)
        if not t:
            return
        ns = EPOCH_NS + round(stamp * 1e9)
        self.counts[m] += 1
        if m == "rgb":
            if rc.jpeg:
                bag.write_compressed_image(t, ns, data, fmt="jpeg", frame_id="camera")
            else:
                bag.write_image(t, ns, data, "rgb8", frame_id="camera")
        elif m == "thermal":
            k = self.sim.cameras.last_kelvin if self.sim.cameras.last_kelvin is not None else data / 100.0
            bag.write_image(t, ns, np.clip(np.rint(k * self._cpk), 0, 65535).astype(np.uint16), "mono16",
                            frame_id="thermal")
        elif m == "depth":
            bag.write_image(t, ns, data.astype(np.float32), "32FC1", frame_id="camera")
        elif m == "lidar":
            bag.write_pointcloud(t, ns, data, frame_id="lidar", layout=str(rc.lidar_layout))
        elif m == "imu":
            acc, gyr, q = data
            bag.write_imu(t, ns, imu_to_axis(acc, self._axis), imu_to_axis(gyr, self._axis), orientation_xyzw=q,
                          frame_id="imu")
        elif m == "odom":
            q = _quat_mul_xyzw(self._yaw_fix, data["orientation_xyzw"])
            bag.write_odometry(t, ns, data["position"], q, data["linear_velocity"], data["angular_velocity"],
                               frame_id="odom", child_frame_id="base_link")

    def write_plan(self, expert: Expert, plan_cfg: Any) -> None:
        """The expert's intended path now (:meth:`Expert.intended_path`) on the ``plan`` topic."""
        topic = self.src.topic("plan")
        plan = expert.intended_path(float(plan_cfg["horizon_s"]), float(plan_cfg["dt"]))
        plan[:, 0] = EPOCH_NS + np.round((self.sim.t + plan[:, 0]) * 1e9)
        plan[:, 3] -= self.src.yaw_offset  # as the odometry: the pipeline adds yaw_offset back
        self.bag.write_path(topic, EPOCH_NS + round(self.sim.t * 1e9), plan, frame_id="odom")


def write_sidecar(out_path: Path, meta: Mapping[str, Any]) -> None:
    """Write a recording's ``.json`` sidecar atomically; written last, its presence marks a finished bag."""
    sidecar = Path(str(out_path) + ".json")
    tmp = sidecar.with_name(f".{sidecar.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(meta, indent=2, default=float))
    os.replace(tmp, sidecar)


class CommandPerturbation:
    """DART-style bursts of noise on the executed command (``recorder.perturbation`` in the sim config).

    Between bursts of ``duration_s`` the expert drives clean for ``gap_s`` (both uniform); during a burst a
    constant offset (normal, ``speed_std`` m/s and ``yaw_rate_std`` rad/s) is added to its twist, which pushes
    the robot off its path, towards obstacles and rough ground, so the clean driving that follows shows the
    expert recovering from states its own driving never visits (Laskey et al., DART, 2017).
    """

    def __init__(self, cfg: Mapping[str, Any], seed: int) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(seed + 707)
        self.offset = (0.0, 0.0)
        self._until = self._gap()  # first burst after a clean stretch

    def _gap(self) -> float:
        return float(self.rng.uniform(*self.cfg["gap_s"]))

    def __call__(self, t: float) -> tuple[float, float]:
        """The (speed, yaw-rate) offset to add at simulated time ``t`` (measured from the recording start)."""
        if t >= self._until:
            if self.offset == (0.0, 0.0):  # start a burst
                self.offset = (float(self.rng.normal(0.0, self.cfg["speed_std"])),
                               float(self.rng.normal(0.0, self.cfg["yaw_rate_std"])))
                self._until = t + float(self.rng.uniform(*self.cfg["duration_s"]))
            else:  # back to clean driving
                self.offset = (0.0, 0.0)
                self._until = t + self._gap()
        return self.offset


def record_world(out_path: Path, seed: int, biome: str, minutes: float, fmt: str = "ros1", source: str = "sim",
                 night: bool = False, overrides: Mapping[str, Any] | None = None, sensor_seed: int = 0,
                 progress: Callable[[float], None] | None = None) -> RecordResult:
    """Drive the expert for ``minutes`` in world ``seed``/``biome`` and write one bag to ``out_path``.

    Collisions and interventions (rare for the expert) reset the vehicle to a safe pose, as in the
    evaluation; the odometry then jumps, which the data pipeline splits into separate runs. With
    ``recorder.perturbation.enabled`` the executed command gets DART bursts (:class:`CommandPerturbation`),
    written to the topic map's ``perturbation`` topic so that the pipeline labels only clean driving. With
    ``recorder.plan.enabled`` every decision also writes the expert's intended path
    (:meth:`~mammoth.sim.expert.Expert.intended_path`) to the ``plan`` topic, as ``nav_msgs/Path``.
    ``progress(sim_seconds)`` is called about once per simulated second."""
    from mammoth.data.bags.writer import BagWriter
    from mammoth.data.sources import load_source

    src = load_source(source)
    cfg = load_config(biome, overrides)
    world = generate_world(seed, cfg=cfg)
    wanted = [m for m in ("rgb", "thermal", "lidar", "imu", "odom", "depth") if src.topic(m)]
    pcfg = cfg.recorder.get("perturbation") or {}
    perturb = bool(pcfg.get("enabled", False))
    if perturb and not src.topic("perturbation"):
        raise ValueError(f"recorder.perturbation.enabled needs a 'perturbation' topic in the {source!r} topic map "
                         "(conf/data/source/): without it the pipeline would label the perturbed driving")
    plan_cfg = cfg.recorder.get("plan") or {}
    plan_on = bool(plan_cfg.get("enabled", False))
    if plan_on and not src.topic("plan"):
        raise ValueError(f"recorder.plan.enabled needs a 'plan' topic in the {source!r} topic map (conf/data/source/)")
    sensors = [m for m in wanted if m in ("rgb", "thermal", "lidar", "depth")] + ["imu", "odom"]
    rc = cfg.recorder
    with Simulator(world, night=night, sensors=sensors, seed=sensor_seed) as sim, \
            BagWriter(Path(out_path), fmt, compression=rc.get("compression")) as bag:  # type: ignore[arg-type]
        expert = Expert(sim, seed=sensor_seed + seed)
        noise = CommandPerturbation(OmegaConf.to_container(pcfg), sensor_seed + seed) if perturb else None
        perturbed_s = 0.0
        sink = SensorBag(bag, src, sim, rc)
        write = sink.write

        total = float(minutes) * 60.0
        tick = 1.0 / float(rc.control_rate)
        t0 = sim.t
        last_p = t0
        for _ in range(round(total / tick)):
            v, w = expert.act()
            if plan_on:  # the plan behind this command (before any DART noise): labels.source=plan
                sink.write_plan(expert, plan_cfg)
            if noise is not None:
                was_perturbed = noise.offset != (0.0, 0.0)
                dv, dw = noise(sim.t - t0)
                if was_perturbed and (dv, dw) == (0.0, 0.0):
                    expert.perturbed()  # the burst ended: the next act() plans from the pose it left
                perturbed_s += tick if (dv, dw) != (0.0, 0.0) else 0.0
                ns = EPOCH_NS + round(sim.t * 1e9)
                ty = bag.typestore.types
                twist = ty["geometry_msgs/msg/Twist"](linear=ty["geometry_msgs/msg/Vector3"](x=dv, y=0.0, z=0.0),
                                                      angular=ty["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=dw))
                topic = str(src.topic("perturbation"))
                bag.write_message(topic, "geometry_msgs/msg/TwistStamped", ty["geometry_msgs/msg/TwistStamped"](
                    header=bag.header(topic, ns, "base_link"), twist=twist), ns)
                v, w = v + dv, w + dw
            sim.set_command(v, w)
            events = sim.advance(tick, callback=write, sample=wanted)
            if (reason := reset_reason(events)) is not None:
                sim.reset_to_safe_pose(reason)
                expert.replan()
            if progress is not None and sim.t - last_p >= 1.0:
                progress(sim.t - last_p)
                last_p = sim.t
        metrics = sim.tracker.summary()
        metrics["perturbed_seconds"] = perturbed_s
        seconds = sim.t - t0
    res = RecordResult(Path(out_path), int(seed), str(world.biome), bool(night), float(seconds), sink.counts, metrics)
    write_sidecar(out_path, {"seed": res.seed, "biome": res.biome, "night": res.night, "seconds": res.seconds,
                             "counts": sink.counts, "source": source, "format": fmt, "expert_metrics": metrics,
                             "world": world.summary()})
    return res


def finished_recording(out_path: Path) -> RecordResult | None:
    """The result of an earlier, complete :func:`record_world` of ``out_path`` (bag and sidecar), else None.
    A bag without its sidecar (killed between the two) is removed so that it is recorded again."""
    sidecar = Path(str(out_path) + ".json")
    if not sidecar.is_file() or not Path(out_path).exists():
        if Path(out_path).is_file():
            Path(out_path).unlink()
        elif Path(out_path).is_dir():
            import shutil

            shutil.rmtree(out_path)
        return None
    meta = json.loads(sidecar.read_text())
    return RecordResult(Path(out_path), int(meta["seed"]), str(meta["biome"]), bool(meta["night"]),
                        float(meta["seconds"]), dict(meta["counts"]), dict(meta["expert_metrics"]))


def _record_job(args: dict[str, Any], queue: Any = None, progress: Callable[[float], None] | None = None) -> RecordResult:
    """One job of :func:`_record_jobs`: the expert's recording, or (``record: learner``) a DAgger one."""
    args = dict(args)
    fn = record_world
    if args.pop("record", "expert") == "learner":
        from mammoth.sim.dagger import record_learner_world

        fn = record_learner_world
    return fn(**args, progress=queue.put if queue is not None else progress)


def plan_dataset(minutes: float, worlds: int, seed: int = 0, split: str = "train",
                 night_share: float = 0.0, biomes: list[str] | None = None) -> list[dict[str, Any]]:
    """World list for a dataset: seeds from the split's range (offset by ``seed``), biomes cycled (shifted
    by one per cycle, so that night worlds cover every biome), every ``1/night_share``-th world at night."""
    cfg = load_config()
    jobs = []
    for i in range(int(worlds)):
        wseed, biome = split_seed(split, int(seed) * 1000 + i, cfg)
        if biomes:
            # cycled, shifted by one after each full cycle: with a plain cycle and a night every
            # len(biomes)-th world (night_share 1/3, three biomes) every night world was the same biome
            biome = biomes[(i + i // len(biomes)) % len(biomes)]
        night = night_share > 0 and (i + 1) * night_share >= math.floor(i * night_share) + 1
        jobs.append({"seed": wseed, "biome": biome, "minutes": float(minutes) / int(worlds), "night": bool(night)})
    return jobs


def record_dataset(out_dir: Path, minutes: float, worlds: int, fmt: str = "ros1", source: str = "sim",
                   seed: int = 0, split: str = "train", night_share: float = 0.0,
                   overrides: Mapping[str, Any] | None = None, workers: int = 1, progress: bool = True,
                   biomes: list[str] | None = None, learner: str | None = None) -> list[RecordResult]:
    """Record ``minutes`` of expert driving spread over ``worlds`` worlds, one bag per world, into
    ``out_dir``. With ``workers > 1`` worlds record in parallel processes. Shows a tqdm bar of
    simulated seconds when ``progress``. Bags finished by an earlier, interrupted call are kept, not
    recorded again (:func:`finished_recording`), so a killed generation resumes where it stopped.
    With ``learner`` that learner drives instead and the expert only labels
    (:func:`mammoth.sim.dagger.record_learner_world`), each world in a fresh process."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ov = OmegaConf.to_container(OmegaConf.create(dict(overrides or {})))
    jobs = []
    for j in plan_dataset(minutes, worlds, seed, split, night_share, biomes):
        name = f"{source}_{split}_{j['biome']}_s{j['seed']}_{'night' if j['night'] else 'day'}{EXT[fmt]}"
        jobs.append({**j, "out_path": out_dir / name, "fmt": fmt, "source": source, "overrides": ov,
                     "sensor_seed": int(seed), **({"learner": str(learner), "record": "learner"} if learner else {})})
    done = {str(j["out_path"]): r for j in jobs if (r := finished_recording(j["out_path"])) is not None}
    todo = [j for j in jobs if str(j["out_path"]) not in done]
    bar = tqdm(total=int(minutes * 60), unit="sim s", desc="mammoth-sim " + ("dagger" if learner else "record"),
               disable=not progress, initial=int(sum(j["minutes"] * 60 for j in jobs if str(j["out_path"]) in done)))
    # a learner in a fresh process per world: it imports torch's compiler stack (triton, with its own LLVM),
    # which crashed a process that already held an EGL context (Mesa's llvmpipe), e.g. after another recording
    results = _record_jobs(todo, workers, bar, isolate=learner is not None)
    bar.update(max(bar.total - bar.n, 0))
    bar.close()
    new = {str(r.path): r for r in results}
    return [done.get(str(j["out_path"])) or new[str(j["out_path"])] for j in jobs]


def _record_jobs(jobs: list[dict[str, Any]], workers: int, bar: Any, isolate: bool = False) -> list[RecordResult]:
    """Record ``jobs`` (in parallel processes when ``workers > 1``), advancing the progress ``bar``. With
    ``isolate`` every job runs in a fresh process, even one at a time."""
    results: list[RecordResult] = []
    if not jobs:
        return results
    if not isolate and (workers <= 1 or len(jobs) == 1):
        for j in jobs:
            results.append(_record_job(j, progress=lambda s: bar.update(round(s))))
    else:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, wait

        ctx = mp.get_context("spawn")  # fresh processes: no forked GL contexts
        with ctx.Manager() as manager, ProcessPoolExecutor(max_workers=max(1, workers), mp_context=ctx) as ex:
            queue = manager.Queue()
            futures = [ex.submit(_record_job, j, queue) for j in jobs]
            pending = set(futures)
            start, done_s = bar.n, 0.0
            while pending:
                _, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                while not queue.empty():
                    done_s += float(queue.get())
                    bar.update(start + int(done_s) - bar.n)
            results = [f.result() for f in futures]  # in job order; re-raises worker errors
    return results


def cpu_count() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
