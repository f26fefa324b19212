"""Open any bag kind through :class:`rosbags.highlevel.AnyReader` and summarise its topics.

Accepted inputs: ROS1 ``.bag`` files (plain, LZ4 or BZ2 chunks), ROS2 bag directories (with
``metadata.yaml``) and bare ``.mcap`` / ``.db3`` storage files. Message definitions embedded in the
bag (custom types such as Livox's ``CustomMsg``) are registered by ``AnyReader``.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.highlevel import AnyReader

from mammoth.data.bags.decoders import DecodeError, raw_header_stamp_ns
from mammoth.data.bags.recover import recover_ros1
from mammoth.data.bags.types import typestore_for

BAG_SUFFIXES = (".bag", ".mcap", ".db3")


class BagReadError(RuntimeError):
    """A bag cannot be opened or read; the message names the file."""


def is_bag(path: Path) -> bool:
    """True for a ROS1/ROS2 bag file or a rosbag2 directory."""
    return (path.is_file() and path.suffix in BAG_SUFFIXES) or (path.is_dir() and (path / "metadata.yaml").is_file())


def find_bags(paths: Sequence[Path | str]) -> list[Path]:
    """Expand files and folders into a sorted list of bags (rosbag2 directories count as one bag)."""
    found: list[Path] = []
    for p in map(Path, paths):
        if is_bag(p):
            found.append(p)
        elif p.is_dir():
            for child in sorted(p.rglob("*")):
                between = [q for q in child.parents if q != p and p in q.parents]
                hidden = child.name.startswith(".") or any(q.name.startswith(".") for q in between)
                inside_ros2_dir = any((q / "metadata.yaml").is_file() for q in between)
                if is_bag(child) and not hidden and not inside_ros2_dir:
                    found.append(child)
        else:
            raise BagReadError(f"{p}: not a bag (.bag, .mcap, .db3 or rosbag2 directory) or folder")
    return sorted(dict.fromkeys(found))


def ros_version(path: Path) -> int:
    """1 for ``.bag`` files, 2 otherwise."""
    return 1 if path.suffix == ".bag" else 2


def _open_reader(path: Path, version: int) -> AnyReader:
    # older ROS2 bags (Foxy/Galactic .db3) carry no message definitions: fall back to the
    # standard types of the matching ROS version (plus the Livox driver's)
    reader = AnyReader([path], default_typestore=typestore_for(version))
    reader.open()
    return reader


@contextmanager
def open_bag(path: Path, notes: list[str] | None = None, recover: bool = True) -> Iterator[AnyReader]:
    """Open a bag with ``AnyReader``, turning any failure (truncated, corrupt, unknown) into BagReadError.

    A ROS1 bag that cannot be opened (cut off, or its recorder killed before writing the index) is
    recovered with :func:`mammoth.data.bags.recover.recover_ros1` when ``recover``: every complete
    chunk is copied into a temporary indexed bag, which is what the reader then reads; a line saying
    how much was recovered is appended to ``notes``.
    """
    path = Path(path)
    if not path.exists():
        raise BagReadError(f"{path}: file does not exist")
    if path.is_file() and path.stat().st_size == 0:
        raise BagReadError(f"{path}: empty file (0 bytes)")
    tmpdir: Path | None = None
    try:
        reader = _open_reader(path, ros_version(path))
    except Exception as err:  # noqa: BLE001 - rosbags raises many types for damaged files
        problem = f"{path}: cannot open bag ({type(err).__name__}: {err})"
        if path.suffix != ".bag" or not path.is_file() or not recover:
            raise BagReadError(problem) from None
        tmpdir = Path(tempfile.mkdtemp(prefix="mammoth-recover-"))
        try:
            rec = recover_ros1(path, tmpdir / path.name)
            if rec.num_messages == 0:
                raise BagReadError(f"{problem}; nothing recoverable: no complete chunk with messages "
                                   f"({rec.stop_reason}). The file was cut off early or is not a bag: "
                                   f"copy it again and compare its size with the original's") from None
            reader = _open_reader(tmpdir / path.name, 1)
        except BaseException:
            shutil.rmtree(tmpdir, ignore_errors=True)
            raise
        if notes is not None:
            notes.append(f"{path}: bag is truncated or unindexed ({type(err).__name__}: {err}); {rec.describe()}. "
                         f"To keep an intact copy: mammoth-data recover {path} --out <fixed.bag>")
    try:
        yield reader
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001, S110 - closing a damaged bag may fail; the error was reported
            pass
        if tmpdir is not None:
            shutil.rmtree(tmpdir, ignore_errors=True)


def has_header(reader: AnyReader, msgtype: str) -> bool:
    """Whether messages of ``msgtype`` start with a ``std_msgs/Header`` (else their stamps are bag time)."""
    fields = reader.typestore.fielddefs.get(msgtype)
    if not fields or not fields[1]:
        return False
    name, (_kind, sub) = fields[1][0]
    return name == "header" and sub == "std_msgs/msg/Header"


def iter_raw(reader: AnyReader, path: Path, topics: Sequence[str]) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield ``(topic, msgtype, log_time_ns, rawdata)`` for the given topics in log-time order.

    Errors while reading (e.g. a truncated chunk in the middle) become BagReadError naming the file.
    """
    wanted = set(topics)
    conns = [c for c in reader.connections if c.topic in wanted]
    if not conns:
        return
    try:
        for conn, t, raw in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, t, raw
    except BagReadError:
        raise
    except Exception as err:  # noqa: BLE001
        raise BagReadError(f"{path}: bag is damaged while reading ({type(err).__name__}: {err})") from None


@dataclass
class TopicSummary:
    """Per-topic statistics of a bag."""

    topic: str
    msgtype: str
    count: int
    first_ns: int | None = None
    last_ns: int | None = None
    out_of_order: int = 0
    #: the stamps are header stamps (False: the message has no header, the bag's log time is used)
    header_stamps: bool = True

    @property
    def rate_hz(self) -> float:
        """Mean message rate over the topic's own time span."""
        if self.count < 2 or self.first_ns is None or self.last_ns is None or self.last_ns <= self.first_ns:
            return 0.0
        return (self.count - 1) / ((self.last_ns - self.first_ns) * 1e-9)


@dataclass
class BagSummary:
    """What ``mammoth-data inspect`` prints for one bag."""

    path: Path
    ros_version: int
    start_ns: int | None      # None when the bag holds no messages
    end_ns: int | None
    topics: dict[str, TopicSummary] = field(default_factory=dict)
    #: problems that did not stop the reading (e.g. how much of a truncated bag was recovered)
    notes: list[str] = field(default_factory=list)

    @property
    def num_messages(self) -> int:
        """Messages on all topics."""
        return sum(t.count for t in self.topics.values())

    @property
    def duration_s(self) -> float:
        """Time span of the bag in seconds (0 without messages)."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return max(0, self.end_ns - self.start_ns) * 1e-9


def summarise_bag(path: Path, header_stamps: bool = True) -> BagSummary:
    """Read a bag once (without deserialising) and collect counts, rates and time spans per topic.

    With ``header_stamps`` the header stamp is used where the message type has one (so out-of-order
    stamps are counted); otherwise, and for header-less types such as ``tf2_msgs/TFMessage``, the
    bag's log time.
    """
    path = Path(path)
    version = ros_version(path)
    notes: list[str] = []
    with open_bag(path, notes=notes) as reader:
        summary = BagSummary(path, version, None, None, notes=notes)
        for conn in reader.connections:
            summary.topics.setdefault(conn.topic, TopicSummary(conn.topic, conn.msgtype, 0,
                                                               header_stamps=has_header(reader, conn.msgtype)))
        last: dict[str, int] = {}
        for topic, _msgtype, t, raw in iter_raw(reader, path, list(summary.topics)):
            s = summary.topics[topic]
            stamp = t
            summary.start_ns = t if summary.start_ns is None else min(summary.start_ns, t)
            summary.end_ns = t if summary.end_ns is None else max(summary.end_ns, t)
            if header_stamps and s.header_stamps:
                try:
                    hs = raw_header_stamp_ns(raw, version)
                    stamp = hs if hs > 0 else t
                except DecodeError:
                    stamp = t
            s.count += 1
            s.first_ns = stamp if s.first_ns is None else min(s.first_ns, stamp)
            s.last_ns = stamp if s.last_ns is None else max(s.last_ns, stamp)
            if topic in last and stamp < last[topic]:
                s.out_of_order += 1
            last[topic] = stamp
    return summary
