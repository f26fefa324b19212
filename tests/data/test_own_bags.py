"""A researcher's own robot bag: configuration mistakes are detected and named, never silently baked in.

Each test writes its bag with real ROS message types (``robot_bags.write_robot_bag``) and first shows
the failure the issue reported, then the fix.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from robot_bags import ROBOT_TOPICS, RobotSpec, base_points, robot_source, write_robot_bag
from scipy.signal import welch

from mammoth.data.bags import decoders as dec
from mammoth.data.bags.checks import CalibrationError, gravity_axis, resolve_vertical_axis
from mammoth.data.bags.reader import open_bag, summarise_bag
from mammoth.data.cli import main
from mammoth.data.labels import LabelConfig, band_power, psd_plan
from mammoth.data.preprocess import PreprocessConfig, PreprocessError, preprocess_bags
from mammoth.data.sources import parse_source
from mammoth.data.storage import open_dataset


def _run(bags: list[Path], src: dict, out: Path, **cfg: object) -> dict:
    preprocess_bags(bags, parse_source(src), out, cfg=PreprocessConfig(**cfg), workers=1, progress=False)
    return json.loads((out / "manifest.json").read_text())


# ------------------------------------------------------------------------------------------ 1. IMU up axis
@pytest.mark.parametrize("up", ["y", "-x"])
def test_imu_up_axis_is_detected_and_a_contradicting_map_is_refused(tmp_path: Path, up: str) -> None:
    bag = write_robot_bag(tmp_path / "husky.bag", RobotSpec(imu_up=up, lidar_yaw=None))
    ref = write_robot_bag(tmp_path / "zup.bag", RobotSpec(imu_up="z", lidar_yaw=None))
    # the failure: with z assumed, the cost came from a horizontal axis. Now the map's z is refused ...
    with pytest.raises(PreprocessError) as err:
        _run([bag], robot_source(imu_vertical_axis="z"), tmp_path / "wrong")
    msg = str(err.value)
    assert f"gravity reads on {up}" in msg and "x=" in msg and "z=" in msg and f"imu_vertical_axis: {up!r}" in msg
    # ... and with no axis in the map it is detected, giving the costs of the same drive with a z-up IMU
    m = _run([bag], robot_source(), tmp_path / "auto")
    m_ref = _run([ref], robot_source(imu_vertical_axis="z"), tmp_path / "ref")
    assert m["shards"][0]["imu"]["vertical_axis"] == up
    assert "detected from gravity" in m["shards"][0]["imu"]["axis_from"]
    cost = np.load(tmp_path / "auto" / "shards" / m["shards"][0]["name"] / "cost_raw.npy")
    cost_ref = np.load(tmp_path / "ref" / "shards" / m_ref["shards"][0]["name"] / "cost_raw.npy")
    np.testing.assert_allclose(cost, cost_ref, rtol=1e-6, equal_nan=True)
    assert np.isfinite(cost).sum() > 50


def test_gravity_axis_rules() -> None:
    assert gravity_axis([0.08, 9.79, 0.08]) == "y"
    assert gravity_axis([0.1, 0.2, -9.7]) == "-z"
    assert gravity_axis([0.02, 0.01, 0.03]) is None           # gravity-compensated
    assert gravity_axis([6.9, 0.0, 6.9]) is None              # 45 deg tilt: no single axis
    assert resolve_vertical_axis([0, 0, 0.01], "z", 0.2, "w")[0] == "z"  # trusted, and said so
    with pytest.raises(CalibrationError, match="set imu_vertical_axis"):
        resolve_vertical_axis([0, 0, 0.01], None, 0.2, "w")


# ------------------------------------------------------------------------------------------ 2. heading
@pytest.mark.parametrize("yaw_error,fix", [(math.pi, math.pi), (math.pi / 2, -math.pi / 2)])
def test_reversed_heading_is_named_with_the_fixing_yaw_offset(tmp_path: Path, yaw_error: float, fix: float) -> None:
    bag = write_robot_bag(tmp_path / "jackal.bag", RobotSpec(yaw_error=yaw_error))
    # the failure: without the heading check every sample "reverses" (or drives sideways) ...
    if yaw_error == math.pi:
        with pytest.raises(PreprocessError, match="no usable samples: 0 of"):
            _run([bag], robot_source(), tmp_path / "nocheck", heading_disagree_share=None)
    # ... with it, the bag is refused and the message gives the yaw_offset that fixes it
    with pytest.raises(PreprocessError) as err:
        _run([bag], robot_source(), tmp_path / "ds")
    msg = str(err.value)
    assert "off the direction of travel" in msg and f"yaw_offset: {fix:.6f}" in msg
    m = _run([bag], robot_source(yaw_offset=fix), tmp_path / "fixed")
    shard = m["shards"][0]
    assert shard["num_anchors"] > 20
    wps = np.load(tmp_path / "fixed" / "shards" / shard["name"] / "waypoints.npy")
    ok = np.load(tmp_path / "fixed" / "shards" / shard["name"] / "waypoint_valid.npy")
    last = wps[ok][:, -1]
    np.testing.assert_allclose(last, np.broadcast_to([8 * 0.25, 0.0], last.shape), atol=1e-3)  # straight ahead


def test_a_bag_with_no_usable_sample_is_an_error(tmp_path: Path) -> None:
    short = write_robot_bag(tmp_path / "short.bag", RobotSpec(duration_s=1.5, lidar_yaw=None))
    with pytest.raises(PreprocessError, match="no usable samples"):
        _run([short], robot_source(), tmp_path / "ds")


# ------------------------------------------------------------------------------------------ 3. LiDAR mounting
def _points(ds_dir: Path, manifest: dict) -> np.ndarray:
    return np.load(ds_dir / "shards" / manifest["shards"][0]["name"] / "points.npy")


def test_sideways_lidar_uses_tf_static_or_the_map_and_warns_about_a_poor_crop(tmp_path: Path) -> None:
    want = base_points(300)  # in the base frame, all inside the crop
    bare = write_robot_bag(tmp_path / "bare.bag", RobotSpec(lidar_yaw=math.pi / 2))
    # the failure: the crop assumes x forward in the sensor frame and keeps a small share, silently
    m = _run([bare], robot_source(), tmp_path / "bare")
    lidar = m["shards"][0]["lidar"]
    assert lidar["source"] == "none" and lidar["crop_share"] < 0.25
    assert any("keeps only" in w and "lidar_extrinsic" in w for w in m["warnings"])
    # with /tf_static the scans are moved into the base frame first: every point survives the crop
    tf = write_robot_bag(tmp_path / "tf.bag", RobotSpec(lidar_yaw=math.pi / 2, tf_static=True))
    m = _run([tf], robot_source(), tmp_path / "tf")
    assert m["shards"][0]["lidar"]["source"] == "tf_static" and m["shards"][0]["lidar"]["crop_share"] == 1.0
    assert not any("keeps only" in w for w in m["warnings"])
    pts = _points(tmp_path / "tf", m)
    first = pts[: len(want)]
    np.testing.assert_allclose(first[np.lexsort(first.T[:3])], want[np.lexsort(want.T[:3])], atol=1e-4)
    # without /tf_static, the topic map's lidar_extrinsic does the same
    ext = {"translation": [0.2, 0.0, 0.5], "rotation_rpy": [0.0, 0.0, math.pi / 2]}
    m2 = _run([bare], robot_source(lidar_extrinsic=ext), tmp_path / "mapped")
    assert m2["shards"][0]["lidar"]["source"] == "topic map"
    np.testing.assert_allclose(_points(tmp_path / "mapped", m2), pts, atol=1e-4)
    # a map that contradicts /tf_static is reported (tf_static wins)
    m3 = _run([tf], robot_source(lidar_extrinsic={"rotation_rpy": [0.0, 0.0, 0.0]}), tmp_path / "both")
    assert any("differs from the bag's /tf_static" in w for w in m3["warnings"])


def test_sim_defaults_are_unchanged(tmp_path: Path) -> None:
    """The simulator's map: z up as configured, x-forward LiDAR without any transform."""
    from mammoth.data.sources import load_source

    sim = load_source("sim")
    assert sim.imu_vertical_axis == "z" and sim.lidar_extrinsic is None
    bag = write_robot_bag(tmp_path / "fwd.bag", RobotSpec(lidar_yaw=0.0))
    m = _run([bag], robot_source(imu_vertical_axis="z"), tmp_path / "ds")
    assert m["shards"][0]["lidar"]["source"] == "none" and m["shards"][0]["imu"]["vertical_axis"] == "z"


# ------------------------------------------------------------------------------------------ 4. low-rate IMUs
def _vibration(fs: float, seconds: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """Broadband (1.5-12 Hz) vibration sampled at ``fs``: identical physical signal at every rate."""
    from scipy.signal import butter, sosfiltfilt

    fine = 1000.0
    tt = np.arange(0, seconds, 1 / fine)
    sos = butter(4, [1.5, 12.0], btype="band", fs=fine, output="sos")
    sig = sosfiltfilt(sos, np.random.default_rng(0).normal(0, 1, len(tt)))
    sig = 9.81 + 0.7 * sig / sig.std() + 0.8 * np.sin(2 * np.pi * 3.0 * tt) + 0.5 * np.sin(2 * np.pi * 7.3 * tt)
    ts = np.arange(0, seconds, 1 / fs)
    return (ts * 1e9).astype(np.int64), np.interp(ts, tt, sig)


@pytest.mark.parametrize("fs", [30.0, 50.0, 100.0, 200.0])
def test_cost_psd_matches_scipy_at_every_imu_rate(fs: float) -> None:
    cfg = LabelConfig()
    tn, x = _vibration(fs)
    centres = (np.arange(2.0, 28.0, 0.25) * 1e9 + 7e6).astype(np.int64)  # off the half-sample ties
    bp = band_power(tn, x, centres, cfg)
    plan = psd_plan(fs, cfg)
    # an independent scipy computation of the documented definition, window by window
    hi = min(cfg.cost_band_hz[1], fs / 2)
    ref = []
    for c in centres:
        start = round(c * 1e-9 * fs) - plan.window_samples // 2
        f, p = welch(x[start:start + plan.window_samples], fs=fs, nperseg=plan.nperseg, detrend="constant")
        band = (f >= cfg.cost_band_hz[0]) & (f <= hi)
        ref.append(np.trapezoid(p[band], f[band]))
    np.testing.assert_allclose(bp, ref, rtol=5e-3)  # same definition; only the ns-rounded stamps differ
    # and the same physical vibration gives the same cost at every rate (the 200 Hz definition)
    tn200, x200 = _vibration(200.0)
    med200 = np.median(band_power(tn200, x200, centres, cfg))
    assert abs(np.median(bp) / med200 - 1) < 0.05
    if fs == 30.0:
        # the failure: a 64-sample segment cut to the 30-sample window drifts far from the 200 Hz cost
        f, p = welch(np.lib.stride_tricks.sliding_window_view(x, 30)[::8], fs=fs, nperseg=30, detrend="constant")
        band = (f >= 1.0) & (f <= 15.0)
        assert abs(np.median(np.trapezoid(p[:, band], f[band], axis=-1)) / med200 - 1) > 0.25
        assert plan.nperseg == 10 and plan.window_samples == 30


def test_psd_plan_grows_the_window_for_very_slow_imus() -> None:
    plan = psd_plan(10.0, LabelConfig())
    assert plan.nperseg == 6 and plan.window_samples == 12 and plan.adapted == "window"
    assert psd_plan(200.0, LabelConfig()).nperseg == 64  # the simulator's 200 Hz IMU: as before


def test_low_rate_imu_bag_says_how_the_psd_was_adapted(tmp_path: Path) -> None:
    slow = write_robot_bag(tmp_path / "slow.bag", RobotSpec(imu_hz=30.0, vib_hz=6.0, lidar_yaw=None))
    fast = write_robot_bag(tmp_path / "fast.bag", RobotSpec(imu_hz=200.0, vib_hz=6.0, lidar_yaw=None))
    ms = _run([slow], robot_source(), tmp_path / "s")
    mf = _run([fast], robot_source(), tmp_path / "f")
    imu = ms["shards"][0]["imu"]
    assert imu["imu_rate_hz"] == pytest.approx(30.0, rel=1e-3) and imu["nperseg"] == 10 and imu["adapted"] == "segment"
    cs = np.load(tmp_path / "s" / "shards" / ms["shards"][0]["name"] / "cost_raw.npy")
    cf = np.load(tmp_path / "f" / "shards" / mf["shards"][0]["name"] / "cost_raw.npy")
    assert abs(np.nanmedian(cs) / np.nanmedian(cf) - 1) < 0.1


# ------------------------------------------------------------------------------------------ 5. inspect
def test_inspect_uses_bag_time_for_header_less_topics(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bag = write_robot_bag(tmp_path / "tf.bag", RobotSpec(tf_dynamic=True, tf_static=True, lidar_yaw=0.3))
    s = summarise_bag(bag)
    tf = s.topics["/tf"]
    # the failure: the first bytes of a TFMessage are no header; read as one they gave absurd rates
    with open_bag(bag) as reader:
        raw = next(r for c, _t, r in reader.messages() if c.topic == "/tf")
    assert abs(dec.raw_header_stamp_ns(raw, 1) - round(2000e9)) > 1e9
    assert not tf.header_stamps and tf.rate_hz == pytest.approx(20.0, rel=1e-3)
    assert (tf.last_ns - tf.first_ns) * 1e-9 == pytest.approx(8.0, abs=0.01)
    assert s.topics["/tf_static"].count == 1 and s.topics[ROBOT_TOPICS["odom"]].header_stamps
    assert main(["inspect", str(bag)]) == 0
    assert "(no header: bag time)" in capsys.readouterr().out


def test_inspect_of_a_bag_without_messages_fails(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from mammoth.data.bags.writer import BagWriter

    with BagWriter(tmp_path / "empty.bag", "ros1") as bw:
        bw._connection("/imu", "sensor_msgs/msg/Imu")
    assert main(["inspect", str(tmp_path / "empty.bag")]) == 1
    out = capsys.readouterr()
    assert "no messages" in out.out and "9223372036" not in out.out and "(no messages)" in out.err


def test_inspect_of_a_folder_lists_failed_bags_once(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    good = write_robot_bag(tmp_path / "good.bag", RobotSpec(duration_s=3.0, lidar_yaw=None))
    (tmp_path / "zero.bag").write_bytes(b"")
    (tmp_path / "junk.bag").write_bytes(good.read_bytes()[:3000])
    assert main(["inspect", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("ERROR")]
    assert len(errors) == len(set(errors)) == 2
    assert "2 of 3 bag(s) unusable" in err and "zero.bag (cannot be read)" in err
    assert "empty file (0 bytes)" in err and "reindex" not in err


# ------------------------------------------------------------------------------------------ 6. truncated bags
def test_truncated_bag_is_partly_recovered(tmp_path: Path, capsys: pytest.CaptureFixture,
                                           caplog: pytest.LogCaptureFixture) -> None:
    full = write_robot_bag(tmp_path / "full.bag", RobotSpec(duration_s=12.0, chunk_bytes=64 * 1024, lidar_yaw=0.0))
    blob = full.read_bytes()
    cut = tmp_path / "cut" / "half.bag"
    cut.parent.mkdir()
    cut.write_bytes(blob[: len(blob) // 2])
    from rosbags.highlevel import AnyReader

    with pytest.raises(Exception, match="damaged|index"), AnyReader([cut]) as r:  # the failure: nothing read
        list(r.messages())
    s = summarise_bag(cut)
    n_full = summarise_bag(full).num_messages
    assert 0.3 * n_full < s.num_messages < 0.6 * n_full
    assert "recovered" in s.notes[0] and "mammoth-data recover" in s.notes[0] and "reindex" not in s.notes[0]
    # folder mode: the truncated bag yields a shard with a warning, a 0-byte file an error without a hint
    (tmp_path / "cut" / "zero.bag").write_bytes(b"")
    out = tmp_path / "ds"
    rc = main(["preprocess", str(tmp_path / "cut"), "--source", _write_map(tmp_path, robot_source()),
               "--out", str(out), "--workers", "1"])
    assert rc == 2
    m = json.loads((out / "manifest.json").read_text())
    assert len(m["shards"]) == 1 and m["shards"][0]["num_anchors"] > 0
    assert any("recovered" in w for w in m["warnings"])
    assert m["errors"] == [f"{tmp_path / 'cut' / 'zero.bag'}: empty file (0 bytes)"]
    lines = capsys.readouterr().err.splitlines() + caplog.text.splitlines()
    assert sum("empty file (0 bytes)" in line for line in lines) == 1  # logged once, not printed again
    # the hint works here: recover writes an intact, indexed bag
    fixed = tmp_path / "fixed.bag"
    assert main(["recover", str(cut), "--out", str(fixed)]) == 0
    with AnyReader([fixed]) as r:
        assert r.message_count == s.num_messages


# ------------------------------------------------------------------------------------------ 8. compressedDepth
@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_compressed_depth_decodes(tmp_path: Path, encoding: str) -> None:
    bag = write_robot_bag(tmp_path / "d.bag", RobotSpec(depth=encoding, duration_s=3.0, lidar_yaw=None))
    with open_bag(bag) as reader:
        conn, _t, raw = next(x for x in reader.messages() if x[0].topic == ROBOT_TOPICS["depth"])
        msg = reader.deserialize(raw, conn.msgtype)
    assert "compressedDepth" in msg.format
    # the failure: the 12-byte header went to cv2.imdecode, which cannot read it
    import cv2

    assert cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_UNCHANGED) is None
    img = dec.decode_compressed_image(msg)
    want = np.tile(np.linspace(0.5, 8.0, 32, dtype=np.float32), (24, 1))
    want[0, 0] = 0.0
    if encoding == "16UC1":
        assert img.dtype == np.uint16 and (img == (want * 1000).astype(np.uint16)).all()
    else:
        assert img.dtype == np.float32 and img[0, 0] == 0.0
        np.testing.assert_allclose(img, want, rtol=2e-3, atol=1e-3)  # quantised inverse depth
    m = _run([bag], robot_source(), tmp_path / "ds")
    assert "depth" in m["shards"][0]["modalities"] and not any("(depth)" in w for w in m["warnings"])
    have = np.load(tmp_path / "ds" / "shards" / m["shards"][0]["name"] / "depth_available.npy")
    assert have.mean() > 0.9


# ------------------------------------------------------------------------------------------ 7. init-source
def _write_map(tmp_path: Path, data: dict) -> str:
    p = tmp_path / f"{data['name']}.yaml"
    p.write_text(yaml.safe_dump(data))
    return str(p)


def test_init_source_drafts_a_map_that_preprocesses_and_verifies(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture) -> None:
    spec = RobotSpec(imu_up="y", yaw_error=math.pi, lidar_yaw=math.pi / 2, tf_static=True, depth="32FC1",
                     rgb="jpeg", tf_dynamic=True)
    bags = tmp_path / "bags"
    bags.mkdir()
    write_robot_bag(bags / "run1.bag", spec)
    write_robot_bag(bags / "run2.mcap", spec, fmt="mcap")
    out = tmp_path / "fieldbot.yaml"
    assert main(["init-source", str(bags), "--name", "fieldbot", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    text = out.read_text()
    assert printed == text
    data = yaml.safe_load(text)
    assert data["topics"] == ROBOT_TOPICS
    assert data["imu_vertical_axis"] == "y" and data["yaw_offset"] == pytest.approx(math.pi)
    assert data["lidar_extrinsic"]["rotation_rpy"] == pytest.approx([0.0, 0.0, math.pi / 2], abs=1e-6)
    assert data["lidar_extrinsic"]["translation"] == pytest.approx([0.2, 0.0, 0.5], abs=1e-6)
    for key in ("rgb:", "thermal:", "lidar:", "imu:", "odom:", "depth:", "yaw_offset:", "imu_vertical_axis:",
                "lidar_extrinsic:"):
        assert any(line.strip().startswith(key) and "#" in line for line in text.splitlines()), key
    ds = tmp_path / "ds"
    assert main(["preprocess", str(bags), "--source", str(out), "--out", str(ds), "--workers", "1"]) == 0
    assert main(["verify", str(ds)]) == 0
    m = json.loads((ds / "manifest.json").read_text())
    assert len(m["shards"]) == 2 and m["cost_available"] and not m["warnings"]
    assert all(s["num_anchors"] > 20 and s["lidar"]["crop_share"] == 1.0 for s in m["shards"])
    assert open_dataset(ds).num_frames == sum(s["num_frames"] for s in m["shards"])


def test_init_source_guesses_on_a_plain_robot(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_robot_bag(tmp_path / "plain.bag", RobotSpec(thermal=False, lidar_yaw=0.0))
    assert main(["init-source", str(tmp_path / "plain.bag"), "--dry-run"]) == 0
    data = yaml.safe_load(capsys.readouterr().out)
    assert data["name"] == "plain" and data["topics"]["thermal"] is None and data["topics"]["depth"] is None
    assert data["imu_vertical_axis"] == "z" and data["yaw_offset"] == 0.0 and data["lidar_extrinsic"] is None


DRAFT_CASES = {
    "gravity_y": (RobotSpec(imu_up="y", lidar_yaw=None), {"imu_vertical_axis": "y"}),
    "gravity_minus_x": (RobotSpec(imu_up="-x", lidar_yaw=None), {"imu_vertical_axis": "-x"}),
    "reversed_yaw": (RobotSpec(yaw_error=math.pi, lidar_yaw=None), {"yaw_offset": math.pi}),
    "sideways_yaw": (RobotSpec(yaw_error=math.pi / 2, lidar_yaw=None), {"yaw_offset": -math.pi / 2}),
    "sideways_lidar_tf": (RobotSpec(lidar_yaw=-math.pi / 2, tf_static=True), {"lidar_yaw": -math.pi / 2}),
    "imu_30hz": (RobotSpec(imu_hz=30.0, lidar_yaw=None), {"imu_vertical_axis": "z"}),
    "header_less_tf": (RobotSpec(tf_dynamic=True, lidar_yaw=0.0), {"lidar_extrinsic": None}),
    "compressed_depth_16": (RobotSpec(depth="16UC1", lidar_yaw=None), {}),
}


@pytest.mark.parametrize("case", sorted(DRAFT_CASES))
def test_init_source_guesses_right_on_every_test_bag(tmp_path: Path, case: str, capsys: pytest.CaptureFixture) -> None:
    spec, want = DRAFT_CASES[case]
    bag = write_robot_bag(tmp_path / f"{case}.bag", spec)
    out = tmp_path / "map.yaml"
    assert main(["init-source", str(bag), "--out", str(out)]) == 0
    data = yaml.safe_load(out.read_text())
    expected_topics = {k: (v if (k != "lidar" or spec.lidar_yaw is not None) and (k != "depth" or spec.depth)
                           else None) for k, v in ROBOT_TOPICS.items()}
    assert data["topics"] == expected_topics
    assert data["imu_vertical_axis"] == want.get("imu_vertical_axis", spec.imu_up)
    assert data["yaw_offset"] == pytest.approx(want.get("yaw_offset", 0.0), abs=1e-9)
    if "lidar_yaw" in want:
        assert data["lidar_extrinsic"]["rotation_rpy"] == pytest.approx([0, 0, want["lidar_yaw"]], abs=1e-9)
    else:
        assert data["lidar_extrinsic"] is None
    # no edits: preprocess and verify succeed on the drafted map, with no warning about the guesses
    ds = tmp_path / "ds"
    assert main(["preprocess", str(bag), "--source", str(out), "--out", str(ds), "--workers", "1"]) == 0
    assert main(["verify", str(ds)]) == 0
    m = json.loads((ds / "manifest.json").read_text())
    assert not m["warnings"] and m["shards"][0]["num_anchors"] > 20 and m["cost_available"]
    capsys.readouterr()


@pytest.mark.parametrize("compression", ["lz4", "bz2"])
def test_recovery_reads_compressed_chunks_up_to_the_cut(tmp_path: Path, compression: str) -> None:
    from mammoth.data.bags.recover import recover_ros1
    from mammoth.data.bags.writer import BagWriter

    path = tmp_path / "c.bag"
    with BagWriter(path, "ros1", compression, chunk_bytes=4096) as bw:  # type: ignore[arg-type]
        for i in range(400):
            bw.write_imu("/imu", 10**9 + i * 5_000_000, (0.0, 0.0, 9.8 + 0.001 * i), (0.0, 0.0, 0.0))
    blob = path.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(blob[: int(len(blob) * 0.7)])
    rec = recover_ros1(cut, tmp_path / "fixed.bag")
    assert rec.chunks >= 2 and 0.4 * 400 < rec.num_messages < 400 and "cut off" in rec.stop_reason
    with open_bag(tmp_path / "fixed.bag") as reader:
        acc = [dec.decode_imu(reader.deserialize(raw, c.msgtype))[2] for c, _t, raw in reader.messages()]
    np.testing.assert_allclose(acc, 9.8 + 0.001 * np.arange(rec.num_messages))  # the first messages, in order


def test_tf_lookup_composes_a_chain_in_either_direction() -> None:
    from mammoth.data.bags.checks import lookup_transform, rigid, rpy_matrix

    edges = {("base_link", "mount"): rigid(rpy_matrix(0, 0, math.pi / 2), (1.0, 0, 0)),
             ("mount", "os_sensor"): rigid(np.eye(3), (0, 2.0, 0))}
    m = lookup_transform(edges, "/base_link", "os_sensor")
    np.testing.assert_allclose(m @ [0, 0, 0, 1], [-1.0, 0, 0, 1], atol=1e-12)   # (0,2) in mount -> (-2,0) + (1,0)
    np.testing.assert_allclose(lookup_transform(edges, "os_sensor", "base_link"), np.linalg.inv(m), atol=1e-12)
    assert lookup_transform(edges, "base_link", "camera") is None
