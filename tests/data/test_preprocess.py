"""Bags -> dataset: every bag kind, availability, bad inputs, resume and integrity checks."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from conftest import BagSpec, write_bag
from mammoth.data.bags.writer import BagWriter
from mammoth.data.preprocess import PreprocessConfig, PreprocessError, preprocess_bags
from mammoth.data.sources import SourceConfig
from mammoth.data.storage import DatasetIntegrityError, open_dataset


def _run(bags, source, out, **kw):
    results = []
    path = preprocess_bags(bags, source, out, workers=1, progress=False, on_result=results.append, **kw)
    return path, json.loads((path / "manifest.json").read_text()), {Path(r.bag).name: r for r in results}


def _shard(ds_path: Path, manifest: dict, i: int = 0) -> Path:
    return ds_path / "shards" / manifest["shards"][i]["name"]


@pytest.mark.parametrize(
    "fmt,compression,name,spec",
    [
        ("ros1", "lz4", "a.bag", BagSpec(lidar="livox_xyzrtl")),
        ("ros1", "bz2", "a.bag", BagSpec(rgb="jpeg", thermal="mono8")),
        ("mcap", None, "a.mcap", BagSpec(rgb="png", lidar="custom", thermal="png16")),
        ("db3", None, "a.db3", BagSpec(rgb="bgr8")),
        ("mcap", None, "ros2dir", BagSpec(rgb="mono8")),
    ],
)
def test_each_bag_kind_preprocesses(tmp_path, test_source, fmt, compression, name, spec) -> None:
    bag = write_bag(tmp_path / name, fmt, compression, spec)
    ds, m, _ = _run([bag], test_source, tmp_path / "ds")
    assert m["errors"] == [] and m["warnings"] == []
    shard = _shard(ds, m)
    avail = np.load(shard / "available.npy")
    assert avail.all(), avail.mean(axis=0)
    rgb = np.load(shard / "rgb.npy")
    assert rgb.shape[1:] == (96, 96, 3) and rgb.dtype == np.uint8
    # the bag's frames: red = 10 * t (t = 1 s at sample 4), green = 100; mono8 replicates red
    want = (10, 10, 10) if spec.rgb == "mono8" else (10, 100)
    assert np.abs(rgb[4, 40, 40, : len(want)].astype(int) - want).max() <= 6  # JPEG: roughly
    thermal = np.load(shard / "thermal.npy")
    assert thermal.shape[1:] == (96, 96, 1)
    assert int(thermal[3, 10, 10, 0]) == 128  # 293.15 K in a 273.15..313.15 K window (mono8: as is)
    pts, off = np.load(shard / "points.npy"), np.load(shard / "point_offsets.npy")
    assert off[-1] == len(pts) and (np.diff(off) > 0).all()
    assert pts[:, 0].min() >= 0 and pts[:, 0].max() < 25.6 and np.abs(pts[:, 1]).max() < 17.92
    assert np.isfinite(pts).all()
    vel = np.load(shard / "velocity.npy")
    np.testing.assert_allclose(vel, 1.0)
    wps, ok = np.load(shard / "waypoints.npy"), np.load(shard / "waypoint_valid.npy")
    np.testing.assert_allclose(wps[ok][:, :, 0], np.broadcast_to(0.25 * np.arange(1, 9), (ok.sum(), 8)), atol=1e-5)
    assert m["label_stats"]["cost"]["median_band_power"] == pytest.approx(0.5, rel=0.05)  # 1 m/s^2 at 10 Hz
    open_dataset(ds)


def test_bad_inputs_are_reported_and_other_bags_still_process(tmp_path, test_source: SourceConfig) -> None:
    good = write_bag(tmp_path / "good.bag")
    truncated = write_bag(tmp_path / "truncated.bag")
    truncated.write_bytes(truncated.read_bytes()[: truncated.stat().st_size // 2])
    no_thermal = write_bag(tmp_path / "no_thermal.mcap", "mcap", spec=BagSpec(thermal=None))
    no_odom = write_bag(tmp_path / "no_odom.bag", spec=BagSpec(topics={**test_source.topics, "odom": "/other"}))

    def bad_encoding(bw: BagWriter, ts: float) -> None:
        ns = int(ts * 1e9)
        msg = bw.make("sensor_msgs/msg/Image", header=bw.header("/camera/rgb/image_raw", ns, "cam"), height=2,
                      width=2, encoding="32SC4", is_bigendian=0, step=32, data=np.zeros(64, np.uint8))
        bw.write_message("/camera/rgb/image_raw", "sensor_msgs/msg/Image", msg, ns)

    unsupported = write_bag(tmp_path / "unsupported.bag", spec=BagSpec(rgb=None, extra=bad_encoding))

    def empty_scan(bw: BagWriter, ts: float) -> None:
        bw.write_pointcloud("/livox/lidar", int(ts * 1e9), np.zeros((0, 4), np.float32))

    empty = write_bag(tmp_path / "empty_scans.bag", spec=BagSpec(lidar=None, extra=empty_scan))

    ds, m, res = _run([good, truncated, no_thermal, no_odom, unsupported, empty], test_source, tmp_path / "ds")
    errors = "\n".join(m["errors"])
    warns = "\n".join(m["warnings"])
    assert "truncated.bag" in errors
    assert "no_odom.bag" in errors and "/odom" in errors and "not found" in errors
    assert "no_thermal.mcap: topic /thermal/image_raw (thermal) not found" in warns
    assert "unsupported.bag: topic /camera/rgb/image_raw" in warns and "unsupported image encoding '32SC4'" in warns
    assert "empty_scans.bag: topic /livox/lidar" in warns and "empty scan" in warns
    assert res["good.bag"].status == "ok" and res["truncated.bag"].status == "error"
    assert len(m["shards"]) == 4
    by_file = {Path(s["source_file"]["path"]).name: s for s in m["shards"]}
    assert by_file["no_thermal.mcap"]["availability"]["thermal"] == 0.0
    assert by_file["unsupported.bag"]["availability"]["rgb"] == 0.0
    assert by_file["empty_scans.bag"]["availability"]["lidar"] == 0.0
    assert by_file["good.bag"]["availability"] == {"rgb": 1.0, "thermal": 1.0, "lidar": 1.0, "velocity": 1.0}
    assert not list((ds / "shards").glob(".tmp-*"))
    with pytest.raises(PreprocessError, match="truncated.bag"):
        _run([truncated], test_source, tmp_path / "ds2")


def test_out_of_order_timestamps_are_reported_and_sorted(tmp_path, test_source) -> None:
    path = tmp_path / "disorder.bag"
    with BagWriter(path, "ros1") as bw:
        stamps = np.arange(0, 5, 0.05) + 100.0
        stamps[[10, 11]] = stamps[[11, 10]]  # header stamps swapped; log times stay in order
        for i, s in enumerate(stamps):
            log = int((100 + i * 0.05) * 1e9)
            bw.write_odometry("/odom", int(s * 1e9), (float(s - 100), 0, 0), (0, 0, 0, 1), (1, 0, 0), (0, 0, 0),
                              log_ns=log)
            bw.write_imu("/imu/data", log, (0, 0, 9.8), (0, 0, 0))
    ds, m, _ = _run([path], test_source, tmp_path / "ds")
    warns = "\n".join(m["warnings"])
    assert "disorder.bag: topic /odom: 1 message(s) with timestamps out of order" in warns
    shard = _shard(ds, m)
    wps, ok = np.load(shard / "waypoints.npy"), np.load(shard / "waypoint_valid.npy")
    np.testing.assert_allclose(wps[ok][:, :, 0], np.broadcast_to(0.25 * np.arange(1, 9), (ok.sum(), 8)), atol=1e-5)
    avail = np.load(shard / "available.npy")
    assert not avail[:, :3].any() and avail[:, 3].all()  # no camera/lidar topics: unavailable, never faked


def test_nan_odometry_and_imu_messages_are_skipped(tmp_path, test_source) -> None:
    path = tmp_path / "nan.bag"
    with BagWriter(path, "ros1") as bw:
        for i in range(100):
            s = 100 + i * 0.05
            x = float("nan") if i == 30 else s - 100
            bw.write_odometry("/odom", int(s * 1e9), (x, 0, 0), (0, 0, 0, 1), (1, 0, 0), (0, 0, 0))
            bw.write_imu("/imu/data", int(s * 1e9), (0, 0, float("inf") if i == 40 else 9.8), (0, 0, 0))
    ds, m, _ = _run([path], test_source, tmp_path / "ds")
    warns = "\n".join(m["warnings"])
    assert "/odom: 1 message(s) skipped: Odometry has non-finite" in warns
    assert "/imu/data: 1 message(s) skipped: Imu has non-finite" in warns
    shard = _shard(ds, m)
    for name in ("waypoints", "velocity", "cost_raw"):
        arr = np.load(shard / f"{name}.npy")
        assert np.isfinite(arr).all() or name == "cost_raw"


def test_resume_skips_verified_shards_and_redoes_broken_ones(tmp_path, test_source) -> None:
    bags = [write_bag(tmp_path / "a.bag"), write_bag(tmp_path / "b.bag", spec=BagSpec(heading=0.5))]
    ds, m1, _ = _run(bags, test_source, tmp_path / "ds")
    # leftovers of an interrupted run and a damaged shard
    (ds / "shards" / ".tmp-a.bag-deadbeef-999").mkdir()
    (ds / "shards" / ".tmp-a.bag-deadbeef-999" / "rgb.npy").write_bytes(b"partial")
    broken = _shard(ds, m1, 1) / "waypoints.npy"
    broken.write_bytes(broken.read_bytes()[:-10])
    ds, m2, res = _run(bags, test_source, tmp_path / "ds")
    assert res["a.bag"].status == "skipped" and res["b.bag"].status == "ok"
    assert not list((ds / "shards").glob(".tmp-*"))
    assert sorted(p.name for p in (ds / "shards").iterdir()) == sorted(s["name"] for s in m2["shards"])
    assert m2["shards"][1]["files"] == m1["shards"][1]["files"]  # deterministic output
    open_dataset(ds)
    # a bag dropped from the list leaves no stale shard
    ds, _, _ = _run(bags[:1], test_source, tmp_path / "ds")
    assert len(list((ds / "shards").iterdir())) == 1


def test_resume_after_a_killed_worker(tmp_path, test_source) -> None:
    bags = [write_bag(tmp_path / "a.bag"), write_bag(tmp_path / "b.bag")]
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from pathlib import Path
        import mammoth.data.preprocess as pp
        from conftest import TOPICS
        from mammoth.data.sources import parse_source
        real = pp.finish_shard
        calls = []
        def finish(tmp, final, meta):
            calls.append(1)
            if len(calls) == 2:   # die hard in the middle of the second bag, arrays half written
                os.kill(os.getpid(), signal.SIGKILL)
            return real(tmp, final, meta)
        pp.finish_shard = finish
        src = parse_source({{"name": "testbot", "topics": dict(TOPICS), "imu_vertical_axis": "z",
                            "thermal": {{"min_kelvin": 273.15, "max_kelvin": 313.15}}}})
        pp.preprocess_bags([Path(p) for p in {[str(b) for b in bags]!r}], src, Path({str(tmp_path / "ds")!r}),
                           workers=1, progress=False)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120, check=False)
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    assert list((tmp_path / "ds" / "shards").glob(".tmp-*"))  # the kill left a temporary folder
    assert not (tmp_path / "ds" / "manifest.json").exists()
    ds, m, res = _run(bags, test_source, tmp_path / "ds")
    assert res["a.bag"].status == "skipped" and res["b.bag"].status == "ok"
    assert not list((ds / "shards").glob(".tmp-*")) and len(m["shards"]) == 2
    assert open_dataset(ds).num_frames == sum(s["num_frames"] for s in m["shards"])


def test_checksum_mismatch_on_open_names_the_file(tmp_path, test_source, monkeypatch) -> None:
    ds, m, _ = _run([write_bag(tmp_path / "a.bag")], test_source, tmp_path / "ds")
    from mammoth.data import storage

    calls = []
    real = storage.sha256_file
    monkeypatch.setattr(storage, "sha256_file", lambda p, *a: calls.append(p) or real(p, *a))
    open_dataset(ds)
    open_dataset(ds)
    assert calls == []  # fast path: files hashed when written, unchanged size+mtime are not hashed again
    target = _shard(ds, m) / "velocity.npy"
    data = bytearray(target.read_bytes())
    data[-1] ^= 0xFF
    target.write_bytes(bytes(data))
    with pytest.raises(DatasetIntegrityError, match="velocity.npy.*sha256"):
        open_dataset(ds)
    assert calls  # the changed file was hashed
    target.write_bytes(bytes(data[:-4]))
    with pytest.raises(DatasetIntegrityError, match="velocity.npy.*truncated"):
        open_dataset(ds)


def test_parallel_workers_match_serial(tmp_path, test_source) -> None:
    bags = [write_bag(tmp_path / f"{i}.bag", spec=BagSpec(duration_s=4.0, heading=i)) for i in range(2)]
    serial = preprocess_bags(bags, test_source, tmp_path / "s", workers=1, progress=False)
    par = preprocess_bags(bags, test_source, tmp_path / "p", workers=2, progress=False)
    ms, mp = (json.loads((d / "manifest.json").read_text()) for d in (serial, par))
    assert [s["files"] for s in ms["shards"]] == [s["files"] for s in mp["shards"]]


def test_settings_are_validated(tmp_path, test_source) -> None:
    with pytest.raises(PreprocessError, match="image_tolerance_s"):
        preprocess_bags([tmp_path / "x.bag"], test_source, tmp_path / "ds", cfg=PreprocessConfig(image_tolerance_s=1.0))
    with pytest.raises(PreprocessError, match="depth_model .*missing.pt: file not found"):
        preprocess_bags([tmp_path / "x.bag"], test_source, tmp_path / "ds",
                        cfg=PreprocessConfig(depth_model=str(tmp_path / "missing.pt")))


def test_depth_topic_and_low_availability_warning(tmp_path, test_source) -> None:
    from mammoth.data.sources import parse_source

    src = parse_source({**{k: v for k, v in test_source.to_dict().items() if k not in ("path",)},
                        "topics": {**test_source.topics, "depth": "/camera/depth"}})

    def depth(bw: BagWriter, ts: float) -> None:
        if round(ts * 20) % 2 == 0:
            bw.write_image("/camera/depth", int(ts * 1e9), np.full((6, 8), 10.0, np.float32), "32FC1")

    def late_thermal(bw: BagWriter, ts: float) -> None:
        if round(ts * 20) % 20 == 0:  # 1 Hz: at most a quarter of the 4 Hz samples
            bw.write_image("/thermal/image_raw", int(ts * 1e9), np.full((6, 8), 29315, np.uint16), "mono16")

    bag = write_bag(tmp_path / "d.bag", spec=BagSpec(thermal=None, extra=lambda bw, ts: (depth(bw, ts),
                                                                                       late_thermal(bw, ts))))
    ds, m, _ = _run([bag], src, tmp_path / "ds")
    shard = _shard(ds, m)
    d = np.load(shard / "depth.npy")
    assert d.shape[1:] == (96, 96, 1) and int(d[5, 0, 0, 0]) == 128  # 10 m of 20 m
    assert np.load(shard / "depth_available.npy").all()
    assert "topic /thermal/image_raw (thermal): only 2" in "\n".join(m["warnings"])

    from mammoth.data.batch import validate_batch
    from mammoth.data.datamodule import MammothDataModule

    dm = MammothDataModule(datasets=[str(ds)], batch_size=4, num_workers=0, include_depth=True)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    validate_batch(batch, 4, 8)
    assert batch["depth"].shape[2:] == (1, 96, 96) and batch["depth"].max() == 128


def test_depth_model_hook(tmp_path, test_source) -> None:
    import torch

    class Flat(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return torch.full_like(x[:, :1], 5.0)

    model = tmp_path / "depth.pt2"
    torch.export.save(torch.export.export(Flat(), (torch.zeros(2, 3, 96, 96),),
                                          dynamic_shapes=({0: torch.export.Dim("batch")},)), str(model))
    ds, m, _ = _run([write_bag(tmp_path / "a.bag", spec=BagSpec(duration_s=3.0))], test_source, tmp_path / "ds",
                    cfg=PreprocessConfig(depth_model=str(model)))
    d = np.load(_shard(ds, m) / "depth.npy")
    assert (d == 64).all()  # 5 m of 20 m


def test_bogus_far_stamp_does_not_blow_up_the_grid(tmp_path, test_source) -> None:
    def bogus(bw: BagWriter, ts: float) -> None:
        if abs(ts - 1002.0) < 1e-6:  # one odometry and one IMU message a month in the future
            far = int((ts + 3e6) * 1e9)
            bw.write_odometry("/odom", far, (2, 0, 0), (0, 0, 0, 1), (1, 0, 0), (0, 0, 0), log_ns=int(ts * 1e9))
            bw.write_imu("/imu/data", far, (0, 0, 9.8), (0, 0, 0), log_ns=int(ts * 1e9))

    bag = write_bag(tmp_path / "far.bag", spec=BagSpec(extra=bogus))
    ds, m, _ = _run([bag], test_source, tmp_path / "ds")
    shard = m["shards"][0]
    assert shard["num_frames"] < 30 and shard["num_anchors"] == 25 - 8  # 6 s at 4 Hz, minus the horizon
    warns = "\n".join(m["warnings"])
    assert "gap(s) longer than" in warns and "/imu/data: 1 message(s) with timestamps out of order" in warns
    cost = np.load(_shard(ds, m) / "cost_raw.npy")
    assert np.isfinite(cost).any()


def test_camera_stamps_out_of_order_still_pick_the_nearest_frame(tmp_path, test_source) -> None:
    path = tmp_path / "cam.bag"
    with BagWriter(path, "ros1") as bw:
        for i in range(121):
            t = 100 + i * 0.05
            bw.write_odometry("/odom", int(t * 1e9), (t - 100, 0, 0), (0, 0, 0, 1), (1, 0, 0), (0, 0, 0))
        stamps = 100.02 + np.arange(60) * 0.1  # offset: no sample is equidistant from two frames
        order = np.arange(60)
        order[1::4], order[2::4] = order[2::4].copy(), order[1::4].copy()  # pairs arrive swapped
        for j, i in enumerate(order):
            img = np.full((8, 8, 3), i, np.uint8)  # the frame index is written into the pixels
            bw.write_image("/camera/rgb/image_raw", int(stamps[i] * 1e9), img, "rgb8",
                           log_ns=int((100 + j * 0.1 + 0.01) * 1e9))
    ds, m, _ = _run([path], test_source, tmp_path / "ds")
    assert "topic /camera/rgb/image_raw: 15 message(s) with timestamps out of order" in "\n".join(m["warnings"])
    shard = _shard(ds, m)
    rgb, avail = np.load(shard / "rgb.npy"), np.load(shard / "available.npy")
    t = (np.load(shard / "t_ns.npy") - int(100e9)) * 1e-9
    ok = avail[:, 0]
    assert ok[t < 5.8].all()
    nearest = np.minimum(np.round((t[ok] - 0.02) / 0.1), 59).astype(np.uint8)  # the frame closest in time
    np.testing.assert_array_equal(rgb[ok, 0, 0, 0], nearest)
