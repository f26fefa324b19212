"""H.264 MP4s (browsers and W&B play them; OpenCV's mp4v does not) and progress bars that can be turned off."""

from __future__ import annotations

import io

import numpy as np
import pytest

from mammoth.data.bags.writer import BagWriter
from mammoth.data.sources import load_source
from mammoth.navigation import replay as replay_mod
from mammoth.navigation.video import Mp4Writer, mp4_info, progress_bar, progress_enabled


def _frames(n: int, h: int = 61, w: int = 81) -> list[np.ndarray]:
    yy, xx = np.mgrid[0:h, 0:w]
    return [np.stack([(xx + 5 * i) % 256, yy * 3 % 256, np.full_like(xx, 90)], -1).astype(np.uint8) for i in range(n)]


def avc1_in_header(path) -> bool:
    """The sample description of an H.264 MP4 is an ``avc1`` box (``mp4v`` for OpenCV's MPEG-4 Part 2);
    with ``+faststart`` the ``moov`` box, which holds it, comes first."""
    head = path.read_bytes()[:4096]
    return head[4:8] == b"ftyp" and b"moov" in head and b"avc1" in head and b"mp4v" not in head


def test_mp4_writer_writes_h264_with_every_frame(tmp_path):
    out = tmp_path / "clip.mp4"
    with Mp4Writer(out, fps=5, width=160) as w:
        for f in _frames(9):  # odd sizes: resized to 160 wide, padded to even for yuv420p
            w.write(f)
    info = mp4_info(out)
    assert info["codec"] == "h264" and info["frames"] == 9 and info["fps"] == 5.0
    assert info["size"][0] == 160 and info["size"][1] % 2 == 0
    assert avc1_in_header(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]  # no temporary file left


def test_mp4_writer_leaves_no_half_written_file(tmp_path):
    out = tmp_path / "clip.mp4"
    with Mp4Writer(out, fps=5) as w:
        for f in _frames(3):
            w.write(f)
    before = out.read_bytes()
    with pytest.raises(KeyError), Mp4Writer(out, fps=5) as w:
        w.write(_frames(1)[0])
        raise KeyError("the run failed mid-way")
    assert out.read_bytes() == before  # the earlier, finished video is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]
    with Mp4Writer(tmp_path / "empty.mp4", fps=5):
        pass
    assert not (tmp_path / "empty.mp4").exists()  # no frames, no file
    with pytest.raises(ValueError, match="differs"), Mp4Writer(tmp_path / "sizes.mp4", fps=5) as w:
        w.write(_frames(1)[0])
        w.write(_frames(1, 40, 40)[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]


def test_an_ffmpeg_failure_reaches_the_caller_and_leaves_nothing(tmp_path, monkeypatch):
    import imageio_ffmpeg

    def broken(path, size, **kw):  # ffmpeg that dies at the third frame, as on a full disk
        open(path, "wb").close()
        yield
        for _ in range(2):
            yield
        raise OSError("ffmpeg: No space left on device")

    monkeypatch.setattr(imageio_ffmpeg, "write_frames", broken)
    w = Mp4Writer(tmp_path / "clip.mp4", fps=5, buffer=1)
    with pytest.raises(RuntimeError, match="No space left"):
        for f in _frames(20):  # the writer thread fails; a later write (or close) says so, nothing blocks
            w.write(f)
        w.close()
    w.abort()
    assert list(tmp_path.iterdir()) == []


def test_progress_bar_is_off_when_asked_or_not_a_terminal(monkeypatch):
    monkeypatch.delenv("MAMMOTH_PROGRESS", raising=False)
    buf = io.StringIO()  # not a terminal
    with progress_bar(10, file=buf) as bar:
        bar.update(10)
    assert bar.disable and buf.getvalue() == ""
    with progress_bar(10, enabled=True, file=buf, desc="on") as bar:
        bar.update(10)
    assert "on: 100%" in buf.getvalue()
    assert progress_bar(10, enabled=False).disable
    monkeypatch.setenv("MAMMOTH_PROGRESS", "0")
    assert progress_enabled(None) is False and progress_bar(10).disable
    assert progress_enabled(True) is True  # an explicit request wins


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """2 s of RGB at 10 Hz and odometry at 20 Hz."""
    topics = load_source("sim").topics
    path = tmp_path_factory.mktemp("bag") / "drive.bag"
    t0 = 1_700_000_000 * 10**9
    with BagWriter(path, "ros1") as w:
        for i in range(40):
            t = t0 + i * 50_000_000
            if i % 2 == 0:
                w.write_image(topics["rgb"], t, _frames(1, 120, 160)[0], "rgb8")
            w.write_odometry(topics["odom"], t, (0.04 * i, 0, 0), (0, 0, 0, 1), (0.8, 0, 0), (0, 0, 0))
    return path


def test_replay_mp4_is_h264_with_one_frame_per_step(checkpoint, bag, tmp_path, capsys):
    out = tmp_path / "replay.mp4"
    assert replay_mod.main([str(checkpoint), str(bag), "-o", str(out), "--max-steps", "5", "--fps", "2",
                            "--modalities", "rgb,velocity", "--no-progress"]) == 0
    info = mp4_info(out)
    assert info["codec"] == "h264" and info["frames"] == 5 and info["fps"] == 2.0
    assert avc1_in_header(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay.mp4"]
    assert "bag s" not in capsys.readouterr().err  # --no-progress: no bar


def test_replay_progress_bar_counts_bag_seconds(checkpoint, bag, tmp_path, capsys, monkeypatch):
    from mammoth.training.module import load_eval_policy

    monkeypatch.delenv("MAMMOTH_PROGRESS", raising=False)
    policy = load_eval_policy(checkpoint)
    res = replay_mod.replay(policy, bag, tmp_path / "r.png", modalities=["rgb"], max_steps=4, progress=True)
    err = capsys.readouterr().err
    assert res.steps == 4 and "replay drive.bag" in err and "100%" in err and "1/1 bag s" in err
    replay_mod.replay(policy, bag, tmp_path / "q.png", modalities=["rgb"], max_steps=2)  # auto: not a terminal
    assert "bag s" not in capsys.readouterr().err
