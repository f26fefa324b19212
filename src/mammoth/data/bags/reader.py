"""Open any bag kind through :class:`rosbags.highlevel.AnyReader` and summarise its topics.

Accepted inputs: ROS1 ``.bag`` files (plain, LZ4 or BZ2 chunks), ROS2 bag directories (with
``metadata.yaml``) and bare ``.mcap`` / ``.db3`` storage files. Message definitions embedded in the
bag (custom types such as Livox's ``CustomMsg``) are registered by ``AnyReader``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.highlevel import AnyReader

from mammoth.data.bags.decoders import DecodeError, raw_header_stamp_ns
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


@contextmanager
def open_bag(path: Path) -> Iterator[AnyReader]:
    """Open a bag with ``AnyReader``, turning any failure (truncated, corrupt, unknown) into BagReadError."""
    path = Path(path)
    if not path.exists():
        raise BagReadError(f"{path}: file does not exist")
    try:
        # older ROS2 bags (Foxy/Galactic .db3) carry no message definitions: fall back to the
        # standard types of the matching ROS version (plus the Livox driver's)
        reader = AnyReader([path], default_typestore=typestore_for(ros_version(path)))
        reader.open()
    except Exception as err:  # noqa: BLE001 - rosbags raises many types for damaged files
        hint = " (truncated or unindexed? `rosbag reindex` may recover it)" if path.suffix == ".bag" else ""
        raise BagReadError(f"{path}: cannot open bag ({type(err).__name__}: {err}){hint}") from None
    try:
        yield reader
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001, S110 - closing a damaged bag may fail; the error was reported
            pass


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
    start_ns: int
    end_ns: int
    topics: dict[str, TopicSummary] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """Time span of the bag in seconds."""
        return max(0, self.end_ns - self.start_ns) * 1e-9


def summarise_bag(path: Path, header_stamps: bool = True) -> BagSummary:
    """Read a bag once (without deserialising) and collect counts, rates and time spans per topic.

    With ``header_stamps`` the header stamp is used where the message has one (so out-of-order
    stamps are counted); otherwise the bag's log time.
    """
    path = Path(path)
    version = ros_version(path)
    with open_bag(path) as reader:
        summary = BagSummary(path, version, int(reader.start_time), int(reader.end_time))
        for conn in reader.connections:
            summary.topics.setdefault(conn.topic, TopicSummary(conn.topic, conn.msgtype, 0))
        last: dict[str, int] = {}
        for topic, _msgtype, t, raw in iter_raw(reader, path, list(summary.topics)):
            s = summary.topics[topic]
            stamp = t
            if header_stamps:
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
