"""Closed-loop runs write an H.264 ``run.mp4`` beside run.json, and show progress only where wanted."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mammoth.evaluation import closed_loop
from mammoth.evaluation.closed_loop import Condition, drive, evaluate_condition, log_videos
from mammoth.evaluation.references import DriverStep, StraightDriver
from mammoth.navigation.config import load_navigation_config
from mammoth.navigation.video import mp4_info

SMALL_SIM = {"env.lidar_points": 800, "sensors.rgb.width": 64, "sensors.rgb.height": 48,
             "sensors.thermal.width": 64, "sensors.thermal.height": 48}
RUN = {"minutes": 0.05, "nav_max_seconds": 0.0, "strip_frames": 2, "sim_overrides": SMALL_SIM}  # 3 s: 7 steps


class SeeingStraight(StraightDriver):
    """Straight ahead, but it renders the sensors (as a policy does) and offers a fan of three candidates:
    a fast stand-in for a trained policy in these tests."""

    name = "seeing-straight"
    uses_sensors = True

    def act(self, obs, now, info):
        fan = np.stack([self.waypoints + np.outer(np.arange(1, len(self.waypoints) + 1), [0.0, a])
                        for a in (-0.15, 0.0, 0.15)]).astype(np.float32)
        return DriverStep(self.waypoints.copy(), fan, chosen_index=1)


@pytest.fixture(scope="module")
def nav():
    return dict(load_navigation_config())


def test_each_run_writes_an_h264_video_of_the_drawn_view(tmp_path, nav):
    rec = drive(SeeingStraight(8, 0.4), nav, Condition(), 0, tmp_path, **RUN)
    video = tmp_path / "run.mp4"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.png", "run.json", "run.mp4", "strip.png"]
    info = mp4_info(video)
    assert info["codec"] == "h264" and info["frames"] == rec["steps"] == 7 and info["fps"] == 4.0
    assert info["size"] == (320, 240)  # the 64x48 camera, scaled to the default video width
    assert video.read_bytes()[:4096].count(b"avc1") >= 1
    assert json.loads((tmp_path / "run.json").read_text())["video"] == {"file": "run.mp4", "frames": 7, "fps": 4.0,
                                                                        "every_steps": 1}
    # the chosen trajectory (magenta) is drawn on the frames
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(video))
    meta = next(gen)
    frame = np.frombuffer(list(gen)[-1], np.uint8).reshape(meta["size"][1], meta["size"][0], 3).astype(int)
    assert (np.abs(frame - (255, 40, 200)).sum(-1) < 90).sum() > 30


def test_video_options_and_drivers_without_sensors(tmp_path, nav):
    rec = drive(SeeingStraight(8, 0.4), nav, Condition(), 0, tmp_path / "every3", video_every=3, video_fps=2,
                video_width=160, **RUN)
    info = mp4_info(tmp_path / "every3" / "run.mp4")
    assert info["frames"] == 3 == rec["video"]["frames"] and info["fps"] == 2.0 and info["size"] == (160, 120)
    drive(SeeingStraight(8, 0.4), nav, Condition(), 0, tmp_path / "every3", video=False, **RUN)
    assert not (tmp_path / "every3" / "run.mp4").exists()  # no stale video beside the new run.json
    rec = drive(StraightDriver(8, 0.4), nav, Condition(), 0, tmp_path / "blind", **RUN)
    assert rec["video"] is None and not (tmp_path / "blind" / "run.mp4").exists()  # renders nothing


def test_a_failed_run_leaves_no_video(tmp_path, nav):
    class Failing(SeeingStraight):
        calls = 0

        def act(self, obs, now, info):
            self.calls += 1
            if self.calls == 4:
                raise RuntimeError("policy crashed")
            return super().act(obs, now, info)

    with pytest.raises(RuntimeError, match="crashed"):
        drive(Failing(8, 0.4), nav, Condition(), 0, tmp_path, **RUN)
    assert not [p for p in tmp_path.iterdir() if p.suffix == ".mp4"]


def test_progress_bar_over_worlds_and_simulated_seconds(tmp_path, nav, capsys, monkeypatch):
    monkeypatch.delenv("MAMMOTH_PROGRESS", raising=False)
    kw = {**RUN, "strip_frames": 0, "video": False}
    evaluate_condition(StraightDriver(8, 0.4), nav, Condition(), tmp_path / "on", worlds=[0, 1], progress=True,
                       meta={"experiment": "straight"}, **kw)
    err = capsys.readouterr().err
    assert "straight | explore-day-all" in err and "6/6 sim s" in err and "worlds 2/2" in err
    assert "world 0" not in err  # drive's own bar stays off under evaluate_condition's
    evaluate_condition(StraightDriver(8, 0.4), nav, Condition(), tmp_path / "off", worlds=[0], progress=False, **kw)
    drive(StraightDriver(8, 0.4), nav, Condition(), 0, tmp_path / "drive", progress=False, **kw)
    evaluate_condition(StraightDriver(8, 0.4), nav, Condition(), tmp_path / "auto", worlds=[0], **kw)  # no TTY
    assert "sim s" not in capsys.readouterr().err
    drive(StraightDriver(8, 0.4), nav, Condition(), 0, tmp_path / "drive_on", progress=True, **kw)
    assert "explore-day-all world 0" in capsys.readouterr().err


def test_log_videos_sends_each_run_video_to_wandb(tmp_path, nav):
    import wandb

    drive(SeeingStraight(8, 0.4), nav, Condition(), 0, tmp_path / "world000", **RUN)

    class Run:
        def __init__(self):
            self.logged = {}

        def log(self, data):
            self.logged.update(data)

    run = Run()
    assert log_videos(run, tmp_path) == ["world000/run"]
    assert isinstance(run.logged["world000/run"], wandb.Video)


@pytest.mark.slow  # spawns two worker interpreters (~15 s on an idle 2-core machine)
def test_worker_processes_feed_the_parent_bar(tmp_path, nav, capsys, monkeypatch):
    monkeypatch.delenv("MAMMOTH_PROGRESS", raising=False)
    kw = {**RUN, "strip_frames": 0}
    summary = evaluate_condition(SeeingStraight(8, 0.4), nav, Condition(), tmp_path, worlds=[0, 1], workers=2,
                                 progress=True, **kw)
    err = capsys.readouterr().err
    assert summary["runs"] == 2 and "6/6 sim s" in err and "worlds 2/2" in err
    for w in ("world000", "world001"):
        assert mp4_info(tmp_path / w / "run.mp4")["frames"] == 7
    assert closed_loop.VIDEO_NAME == "run.mp4"


def test_tables_progress_flag_and_reference_cells(tmp_path, nav, monkeypatch):
    from mammoth.evaluation import tables

    seen = {}
    monkeypatch.setattr(tables, "run_table", lambda name, root, scale, train, ev, spec=None: seen.update(ev) or tmp_path)
    tables.main(["table2", "--no-progress", "--root", str(tmp_path)])
    assert seen["progress"] is False
    tables.main(["table2", "--eval", "progress=true", "--root", str(tmp_path)])
    assert seen["progress"] is True
    assert tables._eval_kwargs({"minutes": 0.05, "nav_max_seconds": 0})["progress"] is None  # auto: a terminal

    class Bar:
        def __init__(self):
            self.n, self.postfix = 0, []

        def update(self, n):
            self.n += n

        def set_postfix_str(self, s, refresh=True):
            self.postfix.append(s)

    bar = Bar()
    ev = {**RUN, "worlds": 1, "strip_frames": 0, "progress": False}
    tables.run_references(tmp_path, "smoke", [Condition(), Condition(night=True)], ev, nav, names=("straight",),
                          bar=bar)
    assert bar.n == 2 and bar.postfix == ["straight | explore-day-all", "straight | explore-night-all"]
