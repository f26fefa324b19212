"""GNM import round trip, the mammoth-data CLI and topic-map validation."""

from __future__ import annotations

import json
import math
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import BagSpec, write_bag
from mammoth.data.batch import validate_batch
from mammoth.data.cli import main
from mammoth.data.datamodule import MammothDataModule
from mammoth.data.gnm_import import import_gnm
from mammoth.data.preprocess import PreprocessConfig
from mammoth.data.sources import SourceConfigError, load_source, parse_source
from mammoth.data.storage import open_dataset

CONF = Path(__file__).resolve().parents[2] / "conf" / "data"


def _gnm_traj(folder: Path, n: int, heading: float, step: float = 0.3) -> None:
    folder.mkdir(parents=True)
    pos = np.stack([np.arange(n) * step * math.cos(heading), np.arange(n) * step * math.sin(heading)], axis=1)
    with open(folder / "traj_data.pkl", "wb") as fh:
        pickle.dump({"position": pos, "yaw": np.full(n, heading)}, fh)
    for i in range(n):
        img = np.full((64, 85, 3), (i * 7) % 255, np.uint8)
        cv2.imwrite(str(folder / f"{i}.jpg"), img)


def test_gnm_import_round_trip(tmp_path: Path) -> None:
    _gnm_traj(tmp_path / "gnm" / "traj_a", 40, 0.0)
    _gnm_traj(tmp_path / "gnm" / "traj_b", 30, 1.2)
    (tmp_path / "gnm" / "broken").mkdir()
    (tmp_path / "gnm" / "broken" / "traj_data.pkl").write_bytes(b"not a pickle")
    out = import_gnm(tmp_path / "gnm", tmp_path / "ds")
    m = json.loads((out / "manifest.json").read_text())
    assert m["kind"] == "gnm" and m["cost_available"] is False and len(m["shards"]) == 2
    assert any("broken" in e for e in m["errors"])
    ds = open_dataset(out)
    sh = ds.shards[0]
    avail = sh.array("available")
    assert avail[:, 0].all() and not avail[:, 1:].any()
    wps, ok = sh.array("waypoints"), sh.array("waypoint_valid")
    np.testing.assert_allclose(wps[ok][:, :, 0], np.broadcast_to(0.3 * np.arange(1, 9), (ok.sum(), 8)), atol=1e-5)
    np.testing.assert_allclose(wps[ok][:, :, 1], 0.0, atol=1e-5)
    rgb = sh.array("rgb")
    assert rgb.shape[1:] == (96, 96, 3) and abs(int(rgb[3, 50, 50, 0]) - 21) <= 2
    dm = MammothDataModule(datasets=[str(out)], batch_size=4, num_workers=0)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    validate_batch(batch, 4, 8)
    assert (batch["cost"] == 0).all() and batch["lidar_points"].shape[0] == 0
    assert not batch["available"][:, 1:].any()


def test_cli_inspect_and_preprocess(tmp_path: Path, capsys) -> None:
    bag = write_bag(tmp_path / "x.bag", spec=BagSpec(thermal=None, duration_s=3.0))
    assert main(["inspect", str(bag), "--source", "sim"]) == 0
    out = capsys.readouterr().out
    assert "/camera/rgb/image_raw" in out and "sensor_msgs/msg/Image" in out and "10.00" in out
    assert "thermal  MISSING (/thermal/image_raw)" in out and "rgb      found /camera/rgb/image_raw" in out
    assert "depth    MISSING (/camera/depth/image)" in out  # the simulator records depth; this bag has none
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n garbage")
    assert main(["preprocess", str(bag), str(bad), "--source", "sim", "--out", str(tmp_path / "ds"),
                 "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert "bad.bag" in err
    assert main(["verify", str(tmp_path / "ds")]) == 0
    assert main(["verify", str(tmp_path / "nope")]) == 1


def test_preprocess_yaml_mirrors_the_dataclass() -> None:
    import yaml

    data = yaml.safe_load((CONF / "preprocess" / "default.yaml").read_text())
    assert PreprocessConfig.from_dict(data) == PreprocessConfig()


def test_bundled_sources_load() -> None:
    td = load_source("tartandrive2")
    assert td.topics["rgb"] == "/multisense/left/image_rect_color" and td.topics["thermal"] is None
    assert td.topics["odom"] == "/odometry/filtered_odom" and td.yaw_offset == pytest.approx(math.pi / 2)
    assert td.topics["imu"] == "/multisense/imu/imu_data" and td.topics["lidar"] == "/livox/lidar"
    assert load_source("thermal_robot").topics["thermal"] is not None
    sim = load_source("sim")
    assert sim.yaw_offset == 0 and sim.topics["thermal"] and sim.topics["odom"] == "/odom"


@pytest.mark.parametrize(
    "patch,key",
    [
        ({"topics": {"odom": None}}, "topics.odom"),
        ({"topics": {"rgb": "no_slash"}}, "topics.rgb"),
        ({"topics": {"sonar": "/x"}}, "topics.sonar"),
        ({"imu_vertical_axis": "up"}, "imu_vertical_axis"),
        ({"yaw_offset": "pi"}, "yaw_offset"),
        ({"thermal": {"min_kelvin": 300, "max_kelvin": 200}}, "thermal.max_kelvin"),
        ({"colour": 1}, "colour"),
    ],
)
def test_source_errors_name_file_and_key(tmp_path: Path, patch: dict, key: str) -> None:
    import yaml

    data = yaml.safe_load((CONF / "source" / "sim.yaml").read_text())
    for k, v in patch.items():
        if isinstance(v, dict) and isinstance(data.get(k), dict):
            data[k] = {**data[k], **v}
        else:
            data[k] = v
    path = tmp_path / "broken.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(SourceConfigError) as err:
        load_source(path)
    assert "broken.yaml" in str(err.value) and f"'{key}'" in str(err.value)
    with pytest.raises(SourceConfigError, match="not found"):
        load_source("no_such_platform")
    assert parse_source({"name": "x", "topics": {"odom": "/o"}}).topics["rgb"] is None
