"""Read what can be read from a truncated or unindexed ROS1 bag, without a ROS install.

A ROS1 bag is a sequence of records (``header_len, header, data_len, data``). The index that
``rosbags`` needs sits at the end of the file, so a bag cut off while recording or copying (or one
whose recorder was killed, leaving ``index_pos = 0``) cannot be opened although most of its chunks
are intact. :func:`recover_ros1` walks the records from the start, decompresses every complete chunk
(none, LZ4, BZ2), collects the connection and message records inside it and stops at the first
damaged or missing byte, writing what it found into a new, indexed bag.
"""

from __future__ import annotations

import bz2
import mmap
import struct
from dataclasses import dataclass, field
from pathlib import Path

import lz4.frame

_MAGIC = b"#ROSBAG V2.0\n"
_OP_MSG, _OP_BAGHEADER, _OP_INDEX, _OP_CHUNK, _OP_CHUNKINFO, _OP_CONNECTION = 2, 3, 4, 5, 6, 7


class _Damaged(Exception):
    """The record at the current position is incomplete or malformed."""


@dataclass
class RecoveredConnection:
    """One ROS1 connection (topic, type and the message definition the bag carries)."""

    conn_id: int
    topic: str
    msgtype: str          # ROS2-style name, e.g. ``sensor_msgs/msg/Imu``
    md5sum: str
    msgdef: str
    callerid: str | None = None
    latching: int | None = None


@dataclass
class Recovery:
    """What :func:`recover_ros1` found (messages are streamed to the output bag, not kept)."""

    path: Path
    file_size: int
    connections: dict[int, RecoveredConnection] = field(default_factory=dict)
    num_messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    chunks: int = 0
    good_bytes: int = 0       # bytes up to the end of the last complete record
    stop_reason: str = ""

    @property
    def fraction(self) -> float:
        """Share of the file's bytes that lie in complete records."""
        return self.good_bytes / self.file_size if self.file_size else 0.0

    def describe(self) -> str:
        """One line for logs and manifests: how much was read and where it stopped."""
        topics = {c.topic for c in self.connections.values()}
        span = ""
        if self.first_ns is not None and self.last_ns is not None:
            span = f", {(self.last_ns - self.first_ns) * 1e-9:.1f} s"
        return (f"recovered {self.num_messages} messages on {len(topics)} topic(s) from {self.chunks} complete "
                f"chunk(s) ({self.fraction:.0%} of {self.file_size} bytes{span}); stopped at {self.stop_reason}")


def _fields(blob: bytes) -> dict[str, bytes]:
    """Parse a record header: ``(u32 len, b'name=value')*``."""
    out: dict[str, bytes] = {}
    pos = 0
    while pos < len(blob):
        if pos + 4 > len(blob):
            raise _Damaged("header field length cut off")
        (n,) = struct.unpack_from("<I", blob, pos)
        pos += 4
        item = blob[pos:pos + n]
        if len(item) != n or b"=" not in item:
            raise _Damaged("malformed header field")
        name, value = item.split(b"=", 1)
        out[name.decode("latin-1")] = value
        pos += n
    return out


def _record(buf: bytes | memoryview, pos: int) -> tuple[dict[str, bytes], memoryview, int]:
    """Record at ``pos`` of ``buf``: (header fields, data view, position after it)."""
    view = memoryview(buf)
    if pos + 4 > len(view):
        raise _Damaged("record header length cut off")
    (hlen,) = struct.unpack_from("<I", view, pos)
    hstart = pos + 4
    if hstart + hlen + 4 > len(view):
        raise _Damaged("record header cut off")
    header = _fields(bytes(view[hstart:hstart + hlen]))
    (dlen,) = struct.unpack_from("<I", view, hstart + hlen)
    dstart = hstart + hlen + 4
    if dstart + dlen > len(view):
        raise _Damaged(f"record data cut off ({len(view) - dstart} of {dlen} bytes)")
    if "op" not in header:
        raise _Damaged("record without op code")
    return header, view[dstart:dstart + dlen], dstart + dlen


def _ros2_type(ros1_type: str) -> str:
    pkg, _, name = ros1_type.partition("/")
    return f"{pkg}/msg/{name}" if name and "/msg/" not in ros1_type else ros1_type


def _connection(header: dict[str, bytes], data: memoryview) -> RecoveredConnection:
    info = _fields(bytes(data))
    (conn_id,) = struct.unpack("<I", header["conn"])
    latching = info.get("latching")
    return RecoveredConnection(
        conn_id=conn_id,
        topic=header.get("topic", info.get("topic", b"")).decode(),
        msgtype=_ros2_type(info["type"].decode()),
        md5sum=info.get("md5sum", b"").decode(),
        msgdef=info.get("message_definition", b"").decode(),
        callerid=info["callerid"].decode() if "callerid" in info else None,
        latching=int(latching.decode() or 0) if latching is not None else None,
    )


def _time_ns(raw: bytes) -> int:
    sec, nsec = struct.unpack("<II", raw)
    return sec * 1_000_000_000 + nsec


def _decompress(kind: str, data: memoryview, size: int) -> bytes:
    if kind == "none":
        return bytes(data)
    try:
        out = lz4.frame.decompress(bytes(data)) if kind == "lz4" else bz2.decompress(bytes(data)) if kind == "bz2" \
            else None
    except Exception as err:  # noqa: BLE001 - a cut-off compressed stream raises library-specific errors
        raise _Damaged(f"chunk does not decompress ({type(err).__name__})") from None
    if out is None:
        raise _Damaged(f"unknown chunk compression {kind!r}")
    if size and len(out) != size:
        raise _Damaged(f"chunk decompressed to {len(out)} bytes, header says {size}")
    return out


def recover_ros1(path: Path, out: Path | None = None) -> Recovery:
    """Scan a ROS1 bag from the start; write every message of every complete chunk to ``out`` (a new,
    indexed ROS1 bag, written atomically) when given. The input is memory-mapped, so hour-long bags
    are not read into memory."""
    path = Path(path)
    size = path.stat().st_size
    rec = Recovery(path, size)
    if size == 0:
        rec.stop_reason = "byte 0: empty file"
        return rec
    writer = None
    tmp = None
    if out is not None:
        from rosbags.rosbag1 import Writer

        out = Path(out)
        if out.exists():
            raise FileExistsError(f"{out} exists already, not overwriting")
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.unlink(missing_ok=True)
        writer = Writer(tmp)
        writer.open()
    written: dict[int, object] = {}
    try:
        with path.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as blob:
            _scan(memoryview(blob), rec, writer, written)
        if writer is not None:
            writer.close()
            writer = None
            assert tmp is not None and out is not None
            tmp.replace(out)
    finally:
        if writer is not None:  # an exception escaped: drop the partial output
            try:
                writer.close()
            except Exception:  # noqa: BLE001, S110 - cleanup must not mask the original error
                pass
        if tmp is not None:
            tmp.unlink(missing_ok=True)
    return rec


def _scan(blob: memoryview, rec: Recovery, writer: object | None, written: dict[int, object]) -> None:
    def emit(conns: dict[int, RecoveredConnection], msgs: list[tuple[int, int, memoryview]]) -> None:
        for cid, t, raw in msgs:
            c = conns.get(cid) or rec.connections.get(cid)
            if c is None:
                continue  # a message whose connection record was lost cannot be typed
            rec.num_messages += 1
            rec.first_ns = t if rec.first_ns is None else min(rec.first_ns, t)
            rec.last_ns = t if rec.last_ns is None else max(rec.last_ns, t)
            if writer is not None:
                if cid not in written:
                    written[cid] = writer.add_connection(  # type: ignore[attr-defined]
                        c.topic, c.msgtype, msgdef=c.msgdef, md5sum=c.md5sum, callerid=c.callerid,
                        latching=c.latching)
                writer.write(written[cid], t, bytes(raw))  # type: ignore[attr-defined]

    if bytes(blob[:len(_MAGIC)]) != _MAGIC:
        rec.stop_reason = "byte 0: not a ROS1 bag (file magic missing)"
        return
    pos = len(_MAGIC)
    try:
        header, _data, pos = _record(blob, pos)
        if header["op"] != bytes([_OP_BAGHEADER]):
            raise _Damaged("first record is not the bag header")
        rec.good_bytes = pos
        while pos < len(blob):
            header, data, end = _record(blob, pos)
            op = header["op"][0]
            if op == _OP_CHUNK:
                (size,) = struct.unpack("<I", header["size"])
                inner = memoryview(_decompress(header["compression"].decode(), data, size))
                conns: dict[int, RecoveredConnection] = {}
                msgs: list[tuple[int, int, memoryview]] = []
                ipos = 0
                while ipos < len(inner):  # a chunk counts only when all of it parses
                    ih, idata, ipos = _record(inner, ipos)
                    if ih["op"][0] == _OP_CONNECTION:
                        c = _connection(ih, idata)
                        conns[c.conn_id] = c
                    elif ih["op"][0] == _OP_MSG:
                        (cid,) = struct.unpack("<I", ih["conn"])
                        msgs.append((cid, _time_ns(ih["time"]), idata))
                for cid, c in conns.items():
                    rec.connections.setdefault(cid, c)
                emit(conns, msgs)
                rec.chunks += 1
            elif op == _OP_CONNECTION:
                c = _connection(header, data)
                rec.connections.setdefault(c.conn_id, c)
            elif op not in (_OP_INDEX, _OP_CHUNKINFO):
                raise _Damaged(f"unexpected record op {op}")
            pos = end
            rec.good_bytes = pos
        rec.stop_reason = "the end of the file"
    except (_Damaged, KeyError, struct.error, UnicodeDecodeError) as err:
        what = str(err) if isinstance(err, _Damaged) else f"malformed record ({type(err).__name__}: {err})"
        rec.stop_reason = f"byte {pos}: {what}"
