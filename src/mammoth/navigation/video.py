"""What a person watches: H.264 MP4s of drawn frames, and progress bars that stay out of the way.

:class:`Mp4Writer` streams RGB frames to the ffmpeg binary that ``imageio-ffmpeg`` ships, encoded as H.264
(``libx264``, ``yuv420p``, ``+faststart``): the format browsers and W&B play (OpenCV's ``mp4v`` is MPEG-4
Part 2, which they do not). Frames go to a temporary name beside the target that is renamed into place only
when the video is complete, so an interrupted run never leaves a half-written MP4 that looks finished.
Used by closed-loop evaluation (one ``run.mp4`` per world) and ``mammoth-replay``.

:func:`progress_bar` is tqdm with one rule for being quiet: off when asked (``enabled=False``), off when
``MAMMOTH_PROGRESS=0`` is set, and otherwise on only when stderr is a terminal (logs and worker processes
get no carriage-return noise).
"""

from __future__ import annotations

import logging
import os
import queue
import threading
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

#: environment variable that turns every progress bar off (``0``/``false``/``no``/``off``)
PROGRESS_ENV = "MAMMOTH_PROGRESS"


def progress_enabled(enabled: bool | None = None) -> bool | None:
    """``True``/``False`` as asked; ``None`` (automatic) becomes ``False`` when ``MAMMOTH_PROGRESS`` says off,
    else stays ``None``: tqdm then draws only on a terminal."""
    if enabled is not None:
        return bool(enabled)
    if os.environ.get(PROGRESS_ENV, "").strip().lower() in ("0", "false", "no", "off"):
        return False
    return None


def progress_bar(total: float | None = None, *, enabled: bool | None = None, **kw: Any) -> Any:
    """A ``tqdm`` bar (``kw`` as tqdm's) that is disabled per :func:`progress_enabled`."""
    from tqdm import tqdm

    on = progress_enabled(enabled)
    return tqdm(total=total, disable=None if on is None else not on, dynamic_ncols=True, **kw)


def _even(frame: np.ndarray) -> np.ndarray:
    """yuv420p needs even width and height: pad one edge row / column by repeating it."""
    h, w = frame.shape[:2]
    if h % 2 or w % 2:
        frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return frame


class Mp4Writer:
    """Write RGB ``uint8`` frames (H x W x 3, all the same size) to an H.264 MP4 at ``path``.

    A context manager: the file appears at ``path`` when the block ends normally (and at least one frame
    was written); on an exception, or with no frames, nothing is left behind. ``width`` resizes frames
    to that width (height in proportion) before encoding. ``quality`` is imageio-ffmpeg's 0-10 scale
    (5 = CRF 25).

    Frames are handed to ffmpeg by a background thread through a short queue (``buffer`` frames): a pipe
    write blocks until ffmpeg has read the frame, and on a busy machine that wait, not the encoding, was
    most of the cost (9.5 s of wall time for 122 frames at 0.4 CPU-s of ffmpeg, measured under load)."""

    def __init__(self, path: str | os.PathLike, fps: float, *, width: int | None = None, quality: float = 5.0,
                 preset: str = "veryfast", buffer: int = 16) -> None:
        if fps <= 0:
            raise ValueError(f"video fps must be > 0, got {fps}")
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise ValueError(f"{self.path}: Mp4Writer writes .mp4 files")
        self.fps, self.width, self.quality, self.preset = float(fps), width, quality, preset
        # ".partial.mp4" keeps the extension, which is how ffmpeg picks the container
        self.tmp = self.path.with_name(f".{self.path.stem}.{os.getpid()}.partial.mp4")
        self.frames = 0
        self._buffer = max(1, int(buffer))
        self._queue: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._discard = False
        self._size: tuple[int, int] | None = None

    def _start(self, size: tuple[int, int]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._size = size
        self._queue = queue.Queue(self._buffer)
        self._thread = threading.Thread(target=self._pump, args=(size, self._queue), name="mp4-writer", daemon=True)
        self._thread.start()

    def _pump(self, size: tuple[int, int], frames: queue.Queue) -> None:
        """The writer thread: start ffmpeg, feed it every queued frame until ``None``, finish the file. After
        an error (kept for the caller) or an abort it only drains the queue, so the caller never blocks."""
        import imageio_ffmpeg

        gen = None
        try:
            gen = imageio_ffmpeg.write_frames(
                str(self.tmp), size, fps=self.fps, codec="libx264", pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
                quality=self.quality, macro_block_size=1, ffmpeg_log_level="error",
                output_params=["-preset", self.preset, "-threads", "1", "-movflags", "+faststart"])
            gen.send(None)
            while (frame := frames.get()) is not None:
                if not self._discard:
                    gen.send(frame)
            gen, g = None, gen
            g.close()  # waits for ffmpeg to write the trailer
        except BaseException as err:  # noqa: BLE001 - handed to the caller's thread by write() / close()
            self._error = err
            if gen is not None:
                try:
                    gen.close()
                except BaseException:  # noqa: BLE001, S110 - the first error is the one reported
                    pass
            while frames.get() is not None:
                pass

    def _raise_pending(self) -> None:
        if self._error is not None:
            raise RuntimeError(f"{self.path}: ffmpeg failed: {self._error}") from self._error

    def write(self, frame: np.ndarray) -> None:
        """Append one RGB frame (copied: the caller may reuse its array)."""
        self._raise_pending()
        frame = np.asarray(frame)
        if frame.ndim == 2:
            frame = np.repeat(frame[..., None], 3, -1)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"Mp4Writer wants H x W x 3 uint8 RGB frames, got {frame.dtype} {frame.shape}")
        if self.width and frame.shape[1] != self.width:
            import cv2

            h = max(2, round(frame.shape[0] * self.width / frame.shape[1]))
            interp = cv2.INTER_AREA if self.width < frame.shape[1] else cv2.INTER_LINEAR
            frame = cv2.resize(frame, (int(self.width), int(h)), interpolation=interp)
        frame = _even(frame)
        size = (frame.shape[1], frame.shape[0])
        if self._queue is None:
            self._start(size)
        elif size != self._size:
            raise ValueError(f"{self.path}: frame size {size} differs from the first frame's {self._size}")
        assert self._queue is not None
        self._queue.put(np.array(frame, dtype=np.uint8, order="C", copy=True))
        self.frames += 1

    def _finish(self) -> bool:
        """Stop the writer thread after the frames queued so far; False when none was started."""
        q, thread = self._queue, self._thread
        if q is None or thread is None:
            return False
        self._queue = self._thread = None
        q.put(None)
        thread.join()
        return True

    def close(self) -> Path | None:
        """Finish the file and move it into place; returns its path (None when no frame was written)."""
        if not self._finish():
            return None
        if self._error is not None:
            self.tmp.unlink(missing_ok=True)
            self._raise_pending()
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Drop the frames not yet encoded, stop ffmpeg and remove the partial file."""
        self._discard = True
        self._finish()
        if self._error is not None:
            log.warning("%s: ffmpeg did not stop cleanly: %s", self.tmp, self._error)
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> Mp4Writer:  # noqa: PYI034 - Self needs Python 3.11
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def mp4_info(path: str | os.PathLike) -> dict[str, Any]:
    """What ffmpeg reads from an MP4: ``codec`` (e.g. ``h264``), ``fps``, ``size`` and the decoded ``frames``."""
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(path))
    try:
        meta = gen.__next__()
        frames = sum(1 for _ in gen)
    finally:
        gen.close()
    return {"codec": str(meta.get("codec", "")).split(" ")[0], "fps": float(meta.get("fps", 0.0)),
            "size": tuple(meta.get("size", ())), "frames": frames}
