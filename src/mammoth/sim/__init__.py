"""MuJoCo off-road simulator: procedural worlds, a skid-steer vehicle, sensors, expert and recorder.

Importing :mod:`mammoth.sim.env` registers the Gymnasium ids ``mammoth/OffRoad-v0`` (and the per-biome
variants). ``MUJOCO_GL`` defaults to ``egl`` for headless rendering.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
