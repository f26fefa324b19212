"""MuJoCo off-road simulator: procedural worlds, a skid-steer vehicle, sensors, expert and recorder.

Gymnasium ids (registered on import of this package, the env module is loaded lazily):

* ``mammoth/OffRoad-v0``: exploration in training worlds (biomes cycle).
* ``mammoth/OffRoadTest-v0``: exploration in held-out test worlds.
* ``mammoth/OffRoadNight-v0``: as OffRoadTest at night.
* ``mammoth/OffRoadNav-v0``: goal navigation in held-out test worlds.

``MUJOCO_GL`` defaults to ``egl`` for headless rendering.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")


def _register() -> None:
    try:
        import gymnasium as gym
    except ImportError:  # gymnasium is a dependency, but keep the package importable without it
        return
    entry = "mammoth.sim.env:OffRoadEnv"
    specs = {
        "mammoth/OffRoad-v0": {"split": "train"},
        "mammoth/OffRoadTest-v0": {"split": "test"},
        "mammoth/OffRoadNight-v0": {"split": "test", "night": True},
        "mammoth/OffRoadNav-v0": {"split": "test", "task": "nav"},
    }
    for env_id, kwargs in specs.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=entry, kwargs=kwargs, disable_env_checker=True)


_register()
