"""Every bag kind and message type round-trips through BagWriter -> AnyReader -> decoders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mammoth.data.bags import decoders as dec
from mammoth.data.bags.reader import BagReadError, find_bags, open_bag, summarise_bag
from mammoth.data.bags.writer import BagWriter

KINDS = [
    ("ros1", None, "x.bag"),
    ("ros1", "lz4", "x.bag"),
    ("ros1", "bz2", "x.bag"),
    ("mcap", None, "x.mcap"),
    ("db3", None, "x.db3"),
    ("mcap", None, "x_dir"),   # rosbag2 directory with metadata.yaml
]


def _messages(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with open_bag(path) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((conn.msgtype, t, reader.deserialize(raw, conn.msgtype)))
    return out


@pytest.mark.parametrize("fmt,compression,name", KINDS)
def test_every_kind_and_type_round_trips(tmp_path: Path, fmt: str, compression: str | None, name: str) -> None:
    rgb = np.random.default_rng(0).integers(0, 255, (6, 8, 3), dtype=np.uint8)
    smooth = np.zeros((16, 16, 3), np.uint8)
    smooth[..., 0], smooth[..., 1], smooth[..., 2] = 200, np.arange(16)[:, None] * 8, 50
    mono16 = np.arange(48, dtype=np.uint16).reshape(6, 8) * 1000
    pts = np.array([[1, 2, 3, 4], [0, 0, 0, 9], [5, np.nan, 1, 1], [7, 8, 9, 10]], np.float32)
    path = tmp_path / name
    with BagWriter(path, fmt, compression) as w:
        w.write_image("/rgb", 1_000, rgb, "rgb8")
        w.write_image("/bgr", 1_000, rgb[:, :, ::-1], "bgr8")
        w.write_image("/mono8", 1_000, rgb[:, :, 0], "mono8")
        w.write_image("/mono16", 1_000, mono16, "mono16")
        w.write_compressed_image("/png", 1_000, rgb, "png")
        w.write_compressed_image("/jpeg", 1_000, smooth, "jpeg")
        w.write_pointcloud("/xyzi", 2_000, pts, layout="xyzi")
        w.write_pointcloud("/livox_pc2", 2_000, pts, layout="livox_xyzrtl")
        w.write_livox_custom("/livox_custom", 2_000, pts)
        w.write_imu("/imu", 3_000, (0.1, 0.2, 9.8), (0.01, 0.02, 0.03))
        w.write_odometry("/odom", 4_000, (1, 2, 3), (0, 0, 0, 1), (1.5, 0, 0), (0, 0, 0.1))
    assert path.exists() and not list(tmp_path.glob(".*tmp*"))
    msgs = _messages(path)
    assert dec.decode_image(msgs["/rgb"][0][2]).tolist() == rgb.tolist()
    assert dec.decode_image(msgs["/bgr"][0][2]).tolist() == rgb.tolist()
    assert dec.decode_image(msgs["/mono8"][0][2]).tolist() == rgb[:, :, 0].tolist()
    m16 = dec.decode_image(msgs["/mono16"][0][2])
    assert m16.dtype == np.uint16 and (m16 == mono16).all()
    assert (dec.decode_compressed_image(msgs["/png"][0][2]) == rgb).all()
    assert np.abs(dec.decode_compressed_image(msgs["/jpeg"][0][2]).astype(int) - smooth).mean() < 8
    want = pts[[0, 3]]
    pc = msgs["/livox_pc2"][0][2]
    assert pc.point_step == 18 and [f.name for f in pc.fields] == ["x", "y", "z", "intensity", "tag", "line"]
    for topic in ("/xyzi", "/livox_pc2"):
        np.testing.assert_array_equal(dec.decode_pointcloud2(msgs[topic][0][2]), want)
    assert msgs["/livox_custom"][0][0] == "livox_ros_driver/msg/CustomMsg"
    np.testing.assert_array_equal(dec.decode_livox_custom(msgs["/livox_custom"][0][2]), want)
    with open_bag(path) as reader:
        raw = next(r for c, _t, r in reader.messages() if c.topic == "/livox_custom")
    np.testing.assert_array_equal(dec.decode_livox_custom_raw(raw, 1 if fmt == "ros1" else 2), want)
    np.testing.assert_allclose(dec.decode_imu(msgs["/imu"][0][2]), [0.1, 0.2, 9.8, 0.01, 0.02, 0.03])
    odo = dec.decode_odometry(msgs["/odom"][0][2])
    np.testing.assert_allclose(odo, [1, 2, 3, 0, 0, 0, 1, 1.5, 0, 0, 0, 0, 0.1])
    assert dec.stamp_ns(msgs["/odom"][0][2]) == 4_000


@pytest.mark.parametrize("fmt,name", [("ros1", "a.bag"), ("mcap", "a.mcap")])
def test_livox_custom_raw_decoder_matches_deserialisation(tmp_path: Path, fmt: str, name: str) -> None:
    rng = np.random.default_rng(1)
    with BagWriter(tmp_path / name, fmt) as w:  # type: ignore[arg-type]
        for frame_id in ("a", "ab", "abc", "abcd", "livox_frame", "x" * 13):  # every CDR alignment
            pts = rng.uniform(-5, 5, (int(rng.integers(0, 40)), 4)).astype(np.float32)
            pts[:, 3] = np.abs(pts[:, 3]) * 20
            w.write_livox_custom("/lv", 1000, pts, frame_id=frame_id)
    with open_bag(tmp_path / name) as reader:
        for conn, _t, raw in reader.messages():
            slow = dec.decode_livox_custom(reader.deserialize(raw, conn.msgtype))
            np.testing.assert_array_equal(dec.decode_livox_custom_raw(raw, 1 if fmt == "ros1" else 2), slow)
            with pytest.raises(dec.DecodeError):
                if len(slow):
                    dec.decode_livox_custom_raw(bytes(raw)[:-25], 1 if fmt == "ros1" else 2)
                else:
                    raise dec.DecodeError("empty scans have nothing to truncate")


@pytest.mark.parametrize("fmt,name", [("ros1", "a.bag"), ("mcap", "a.mcap"), ("db3", "a.db3")])
def test_raw_imu_and_odometry_decoders_match_deserialisation(tmp_path: Path, fmt: str, name: str) -> None:
    rng = np.random.default_rng(2)
    with BagWriter(tmp_path / name, fmt) as w:  # type: ignore[arg-type]
        for frame_id in ("", "a", "ab", "abc", "abcd", "abcde", "imu_link_long"):  # every CDR alignment
            for child in ("", "b", "base_link", "xyzwvut"):
                v = rng.normal(size=19)
                w.write_imu("/imu", 123_456_789_012, v[:3], v[3:6], frame_id=frame_id)
                w.write_odometry("/odom", 987_654_321, v[10:13], v[6:10] / np.linalg.norm(v[6:10]), v[13:16],
                                 v[16:19], frame_id=frame_id, child_frame_id=child)
    version = 1 if fmt == "ros1" else 2
    with open_bag(tmp_path / name) as reader:
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            fast, slow = (dec.decode_imu_raw, dec.decode_imu) if conn.topic == "/imu" else \
                (dec.decode_odometry_raw, dec.decode_odometry)
            stamp, vec = fast(raw, version)
            assert stamp == dec.stamp_ns(msg)
            np.testing.assert_allclose(vec, slow(msg))
            with pytest.raises(dec.DecodeError, match="truncated"):
                fast(bytes(raw)[:40], version)


def test_writer_leaves_nothing_when_an_exception_escapes(tmp_path: Path) -> None:
    for fmt, name in (("ros1", "a.bag"), ("mcap", "b.mcap"), ("db3", "c")):
        with pytest.raises(RuntimeError), BagWriter(tmp_path / name, fmt) as w:  # type: ignore[arg-type]
            w.write_imu("/imu", 1, (0, 0, 9.8), (0, 0, 0))
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="compression"):
        BagWriter(tmp_path / "a.mcap", "mcap", "lz4")
    with BagWriter(tmp_path / "a.bag", "ros1") as w:
        with pytest.raises(ValueError, match="encoding"):
            w.write_image("/x", 1, np.zeros((2, 2), np.uint8), "yuv9")
        with pytest.raises(ValueError, match="png also takes mono uint16"):
            w.write_compressed_image("/t", 1, np.zeros((2, 2), np.uint16), "jpeg")
        with pytest.raises(ValueError, match=r"\(N,4\)"):
            w.write_pointcloud("/p", 1, np.zeros((3, 3), np.float32))


def test_header_stamp_from_raw_bytes_matches_deserialised(tmp_path: Path) -> None:
    for fmt, name in (("ros1", "a.bag"), ("mcap", "a.mcap")):
        with BagWriter(tmp_path / name, fmt) as w:  # type: ignore[arg-type]
            w.write_image("/rgb", 12_345_678_901, np.zeros((2, 2, 3), np.uint8), "rgb8")
        with open_bag(tmp_path / name) as reader:
            for conn, _t, raw in reader.messages():
                assert dec.raw_header_stamp_ns(raw, 1 if fmt == "ros1" else 2) == 12_345_678_901


def test_summary_and_find_bags(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "d" / "a.bag", "ros1") as w:
        for i in range(11):
            w.write_imu("/imu", 10**9 + i * 10**8, (0, 0, 9.8), (0, 0, 0))
    with BagWriter(tmp_path / "d" / "ros2bag", "mcap") as w:
        w.write_imu("/imu", 1, (0, 0, 9.8), (0, 0, 0))
    bags = find_bags([tmp_path / "d"])
    assert [b.name for b in bags] == ["a.bag", "ros2bag"]  # the .mcap inside the directory is not separate
    s = summarise_bag(bags[0])
    assert s.topics["/imu"].count == 11 and s.topics["/imu"].rate_hz == pytest.approx(10.0)
    assert s.duration_s == pytest.approx(1.0, abs=1e-6)


def test_unreadable_bag_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "garbage.bag"
    bad.write_bytes(b"not a bag at all")
    with pytest.raises(BagReadError, match="garbage.bag"), open_bag(bad):
        pass


def test_ros2_bag_without_embedded_definitions_uses_standard_types(tmp_path: Path) -> None:
    import sqlite3

    path = tmp_path / "foxy.db3"
    with BagWriter(path, "db3") as w:
        w.write_imu("/imu", 7, (0, 0, 9.8), (0, 0, 0))
    con = sqlite3.connect(path)
    con.execute("DELETE FROM message_definitions")  # as recorded by Foxy/Galactic
    con.commit()
    con.close()
    with open_bag(path) as reader:
        conn, _t, raw = next(iter(reader.messages()))
        assert dec.decode_imu(reader.deserialize(raw, conn.msgtype))[2] == pytest.approx(9.8)
