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


def test_interrupted_generation_resumes_keeping_finished_bags(tmp_path):
    out = ensure_embedded_dataset(tmp_path, minutes=8.0 / 60, worlds=2, seed=0, **TINY)
    root = Path(out[0]).parent
    bags = sorted((root / "bags").glob("*.bag"))
    assert len(bags) == 2
    kept, redo = bags
    kept_stamp = kept.stat().st_mtime_ns
    # as if killed after the first bag: not published, second bag's sidecar never written
    (root / "DONE").unlink()
    Path(str(redo) + ".json").unlink()
    assert ensure_embedded_dataset(tmp_path, minutes=8.0 / 60, worlds=2, seed=0, **TINY) == out
    assert kept.stat().st_mtime_ns == kept_stamp  # not recorded again
    assert Path(str(redo) + ".json").is_file() and (root / "DONE").is_file()
    meta = __import__("json").loads((root / "meta.json").read_text())
    assert meta["anchors"] > 0 and meta["dataset_bytes"] > 0 and meta["driving_seconds"] > 7


def test_recovery_option_is_part_of_the_cache_key():
    assert embedded_key(1.0, 2, 0, recovery="dart") != embedded_key(1.0, 2, 0)
    assert embedded_key(1.0, 2, 0, recovery="none") == embedded_key(1.0, 2, 0)
    with pytest.raises(ValueError, match="recovery"):
        embedded_key(1.0, 2, 0, recovery="dagger?")


def test_expert_goals_option_is_part_of_the_cache_key():
    assert embedded_key(1.0, 2, 0, expert_goals="ahead") != embedded_key(1.0, 2, 0)
    assert embedded_key(1.0, 2, 0, expert_goals="random") == embedded_key(1.0, 2, 0)
    with pytest.raises(ValueError, match="expert_goals"):
        embedded_key(1.0, 2, 0, expert_goals="anywhere")


def test_a_child_of_the_lock_holder_is_refused_instead_of_waiting_forever(tmp_path, monkeypatch):
    """A spawned worker that re-imports a guard-less script calls the generator again while its parent holds the
    lock: it gets an error that says so (it used to wait forever). Any other waiter still waits its turn."""
    import os
    import threading

    from mammoth.sim import embedded

    final = tmp_path / "sim-x"
    with embedded.generation_lock(final) as finished:
        assert not finished
        assert (final / ".lock").read_text() == str(os.getpid())  # the holder's pid is on file
        monkeypatch.setattr(embedded.os, "getppid", lambda: os.getpid())  # "my parent holds it"
        with pytest.raises(RuntimeError, match="__main__"):
            with embedded.generation_lock(final):
                pass
        monkeypatch.setattr(embedded.os, "getppid", lambda: 1)  # an unrelated process: it waits
        got = []
        waiter = threading.Thread(target=lambda: got.append(embedded.generation_lock(final).__enter__()))
        waiter.start()
        waiter.join(0.3)
        assert waiter.is_alive() and not got  # still waiting while the lock is held
        (final / "DONE").write_text("{}")
    waiter.join(5)
    assert got == [True]  # it got the lock once released, and saw the finished dataset
