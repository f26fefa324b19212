"""DAgger data (Ross, Gordon and Bagnell, 2011): the learner drives, the expert labels.

A learner (a trained checkpoint, or a reference driver by name) drives training worlds in closed loop exactly as
in the evaluation (:class:`~mammoth.sim.env.OffRoadEnv`: 2 Hz waypoints, pure pursuit, the operator's resets
after a collision). Every sensor is recorded to a bag as :func:`~mammoth.sim.recorder.record_world` records
the expert, and at every control tick an expert riding along decides what it would do from the state the
learner reached and writes that plan to the topic map's ``plan`` topic. Preprocessed with ``labels.source:
plan``, these are the learner's own states with the expert's labels: mixed with the expert's data
(``data.datasets``), one DAgger iteration. Command line: ``mammoth-sim dagger``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from mammoth.sim.config import load_config
from mammoth.sim.recorder import RecordResult, SensorBag, record_dataset, write_sidecar

#: learners given by name instead of a checkpoint (reference drivers that need no model config)
NAMED_LEARNERS = ("straight", "expert", "reactive")


def learner_driver(learner: str, sim_cfg: Any) -> Any:
    """The driver of ``learner``: a mammoth checkpoint file (its EMA policy through the Navigator, with
    the bundled navigation config), a scan readout (``mammoth-scan-ceiling --save-model FILE.pt``: DAgger
    for the recipe's LiDAR warm start) or one of :data:`NAMED_LEARNERS`."""
    from mammoth.evaluation.references import as_driver, reference_driver
    from mammoth.navigation.config import load_navigation_config

    nav_cfg = OmegaConf.to_container(load_navigation_config(), resolve=True)
    if learner in NAMED_LEARNERS:
        return reference_driver(learner, None, nav_cfg, sim_cfg)
    if not Path(learner).is_file():
        raise FileNotFoundError(f"DAgger learner {learner!r}: neither a checkpoint (.ckpt), a scan readout (.pt) nor one of {list(NAMED_LEARNERS)}")
    from mammoth.evaluation.evaluate import load_driver

    return as_driver(load_driver(learner), nav_cfg)


class _Recording:
    """What :class:`OffRoadEnv` hands its samples and control ticks to (``env.recording``)."""

    def __init__(self, sink: SensorBag, expert: Any, plan_cfg: Any) -> None:
        self.sink, self.expert, self.plan_cfg = sink, expert, plan_cfg
        self.modalities = tuple(sink.wanted)
        self.decisions = 0

    def write(self, m: str, stamp: float, data: Any) -> None:
        self.sink.write(m, stamp, data)

    def tick(self) -> None:
        self.expert.act()  # the expert's decision at the state reached (its path, side and speed); not executed
        self.sink.write_plan(self.expert, self.plan_cfg)
        self.decisions += 1


def record_learner_world(out_path: Path, learner: str, seed: int, biome: str, minutes: float, fmt: str = "ros1",
                         source: str = "sim", night: bool = False, overrides: Mapping[str, Any] | None = None,
                         sensor_seed: int = 0, progress: Callable[[float], None] | None = None) -> RecordResult:
    """Let ``learner`` drive world ``seed``/``biome`` for ``minutes`` and write one bag to ``out_path``: every
    sensor, and the riding expert's plan at every control tick. The result's metrics are the learner's
    (collisions, interventions), as the closed-loop evaluation counts them. ``progress(sim_seconds)`` is
    called after each policy step."""
    from mammoth.data.bags.writer import BagWriter
    from mammoth.data.sources import load_source
    from mammoth.evaluation.closed_loop import waypoints_for_env
    from mammoth.sim.env import OffRoadEnv
    from mammoth.sim.expert import Expert

    src = load_source(source)
    if not src.topic("plan"):
        raise ValueError(f"DAgger needs a 'plan' topic in the {source!r} topic map (conf/data/source/): the expert's "
                         "labels are written there")
    ov = dict(overrides or {})
    # torch and torchvision (the driver, closed_loop) are imported before the simulator: importing them after
    # an EGL context exists crashed the process (record_dagger_dataset runs each world in a fresh one)
    driver = learner_driver(learner, load_config(biome, ov))
    env = OffRoadEnv(biome=biome, split="train", world_seed=int(seed), night=night, task="explore", action="waypoint",
                     overrides=ov, episode_seconds=float(minutes) * 60.0, depth=bool(src.topic("depth")))
    try:
        obs, info = env.reset(seed=int(sensor_seed) + int(seed))
        sim = env.sim
        assert sim is not None
        rc = env.cfg.recorder
        with BagWriter(Path(out_path), fmt, compression=rc.get("compression")) as bag:  # type: ignore[arg-type]
            expert = Expert(sim, seed=int(sensor_seed) + int(seed))
            rec = _Recording(SensorBag(bag, src, sim, rc), expert, rc.plan)
            env.recording = rec
            driver.begin(env, "explore", int(sensor_seed) + int(seed))
            t0 = last = float(sim.t)
            n_wp = int(env.action_space.shape[0])
            while True:
                result = driver.act(obs, float(sim.t), info)
                action = np.zeros((n_wp, 2), np.float32) if result.safe_stop else waypoints_for_env(result.waypoints, n_wp)
                obs, _, terminated, truncated, info = env.step(action)
                if info.get("reset_to_safe_pose"):
                    expert.replan()
                if progress is not None:
                    progress(float(sim.t) - last)
                last = float(sim.t)
                if terminated or truncated:
                    break
            metrics = sim.tracker.summary()
            metrics["expert_decisions"] = rec.decisions
            seconds = float(sim.t) - t0
            counts = dict(rec.sink.counts, plan=rec.decisions)
            world = sim.world
    finally:
        driver.end()
        env.close()
    res = RecordResult(Path(out_path), int(seed), str(world.biome), bool(night), seconds, counts, metrics)
    # the driver's metrics under the recorder's key, which finished_recording reads back on resume
    write_sidecar(out_path, {"seed": res.seed, "biome": res.biome, "night": res.night, "seconds": res.seconds,
                             "counts": counts, "source": source, "format": fmt, "learner": str(learner),
                             "expert_metrics": metrics, "world": world.summary()})
    return res


def record_dagger_dataset(out_dir: Path, learner: str, minutes: float, worlds: int, seed: int = 0,
                          night_share: float = 0.0, biomes: list[str] | None = None,
                          overrides: Mapping[str, Any] | None = None, fmt: str = "ros1", workers: int = 1,
                          progress: bool = True) -> tuple[Path, list[RecordResult]]:
    """Record ``minutes`` of ``learner`` driving over ``worlds`` training worlds into ``out_dir/bags``
    (:func:`~mammoth.sim.recorder.record_dataset` with a learner: one bag per world, in parallel processes,
    resumable) and preprocess them with the expert's plans as labels into ``out_dir/dataset``, which is
    returned with the recordings. Use a dataset seed other than the expert data's so that the worlds' sensor
    noise differs."""
    from mammoth.data.labels import LabelConfig
    from mammoth.data.preprocess import PreprocessConfig, preprocess_bags

    out_dir = Path(out_dir)
    t0 = time.time()
    results = record_dataset(out_dir / "bags", minutes, worlds, fmt=fmt, source="sim", seed=seed, split="train",
                             night_share=night_share, overrides=overrides, workers=workers, progress=progress,
                             biomes=biomes, learner=str(learner))
    dataset = preprocess_bags([r.path for r in results], "sim", out_dir / "dataset",
                              cfg=PreprocessConfig(labels=LabelConfig(source="plan")), progress=progress)
    write_sidecar(out_dir / "dagger", {"learner": str(learner), "minutes": float(minutes), "worlds": int(worlds),
                                       "seed": int(seed), "wall_s_this_call": time.time() - t0,
                                       "bags": [r.path.name for r in results],
                                       "learner_metrics": [r.metrics for r in results]})
    return dataset, results
