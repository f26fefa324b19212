import time
from pathlib import Path

import pytest

from mammoth.sim.embedded import embedded_key, ensure_embedded_dataset

TINY = {"lidar_points": 1000, "rgb_width": 64, "rgb_height": 48, "thermal_width": 64, "thermal_height": 48,
        "overrides": {"world.half_extent": 10.0}, "biomes": ["clear_trail"], "workers": 1, "progress": False}


def test_embedded_dataset_is_generated_once_and_cached(tmp_path):
    pytest.importorskip("mammoth.data.preprocess")
    out = ensure_embedded_dataset(tmp_path, minutes=8.0 / 60, worlds=1, seed=0, **TINY)
    assert len(out) == 1 and Path(out[0]).is_dir() and (Path(out[0]) / "manifest.json").exists()
    assert Path(out[0]).parent.name == f"sim-{embedded_key(8.0 / 60, 1, 0, **TINY)}"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp dirs left
    done = Path(out[0]).parent / "DONE"
    stamp = done.stat().st_mtime_ns
    t = time.perf_counter()
    assert ensure_embedded_dataset(tmp_path, minutes=8.0 / 60, worlds=1, seed=0, **TINY) == out
    assert time.perf_counter() - t < 5.0 and done.stat().st_mtime_ns == stamp  # served from the cache
    assert embedded_key(8.0 / 60, 1, 1, **TINY) != embedded_key(8.0 / 60, 1, 0, **TINY)
