"""Write real ROS message types into ROS1 ``.bag`` or ROS2 (MCAP / SQLite3) bags.

Used by the simulator's recorder, the tests and the benchmark. Messages are built from the standard
ROS1 Noetic / ROS2 Humble types (plus the Livox driver's ``CustomMsg``) and serialised by ``rosbags``,
so the readers see exactly what a robot would have recorded.

Output is atomic: the bag is written under a hidden temporary name next to ``path`` and renamed when
the writer closes cleanly; if an exception escapes the ``with`` block the partial bag is deleted.

Paths: for ``fmt="ros1"`` ``path`` is the ``.bag`` file. For ``"mcap"``/``"db3"`` a ``path`` ending in
``.mcap``/``.db3`` gives a single storage file (readable by ``rosbags`` without ``metadata.yaml``); any
other ``path`` gives a standard rosbag2 directory (``metadata.yaml`` plus the storage file).
"""

from __future__ import annotations

import math
import os
import shutil
import struct
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import cv2
import numpy as np
from rosbags.interfaces import Connection
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

from mammoth.data.bags.types import LIVOX_CUSTOM_MSG, LIVOX_CUSTOM_POINT, typestore_for

BagFormat = Literal["ros1", "mcap", "db3"]
Compression = Literal["lz4", "bz2"] | None

# sensor_msgs/PointField datatypes
_FLOAT32 = 7
_UINT8 = 2

#: bytes per channel and channels for the raw Image encodings the writer accepts
_IMAGE_LAYOUT: dict[str, tuple[np.dtype, int]] = {
    "rgb8": (np.dtype(np.uint8), 3),
    "bgr8": (np.dtype(np.uint8), 3),
    "mono8": (np.dtype(np.uint8), 1),
    "mono16": (np.dtype("<u2"), 1),
    "16UC1": (np.dtype("<u2"), 1),
    "32FC1": (np.dtype("<f4"), 1),
}


class BagWriter:
    """Context manager writing sensor messages into a ROS1 or ROS2 bag.

    Args:
        path: output bag (see module docstring for the path convention of each format).
        fmt: ``"ros1"``, ``"mcap"`` or ``"db3"``.
        compression: ROS1 chunk compression ``"lz4"``/``"bz2"``; ``None`` for plain chunks. ROS2
            bags are written uncompressed.
        chunk_bytes: ROS1 chunk size threshold (rosbags' default is 1 MiB); small chunks let tests cut
            a bag between chunks.

    Connections are added lazily the first time a topic is written. ``stamp_ns`` is the header stamp
    and, unless ``log_ns`` is given, also the bag's log (receive) time.
    """

    def __init__(self, path: Path, fmt: BagFormat, compression: Compression = None,
                 chunk_bytes: int | None = None) -> None:
        if fmt not in ("ros1", "mcap", "db3"):
            raise ValueError(f"BagWriter: unknown format {fmt!r}; expected 'ros1', 'mcap' or 'db3'")
        if compression not in (None, "lz4", "bz2"):
            raise ValueError(f"BagWriter: unknown compression {compression!r}; expected None, 'lz4', 'bz2'")
        if compression is not None and fmt != "ros1":
            raise ValueError(f"BagWriter: compression {compression!r} is only supported for ROS1 bags")
        self.path = Path(path)
        self.fmt = fmt
        self.compression = compression
        self.chunk_bytes = chunk_bytes
        self.ros_version = 1 if fmt == "ros1" else 2
        self.typestore = typestore_for(self.ros_version)
        self._single_file = fmt != "ros1" and self.path.suffix == f".{fmt}"
        self._tmp_dir: Path | None = None
        self._writer: Writer1 | Writer2 | None = None
        self._connections: dict[str, Connection] = {}
        self._seq: dict[str, int] = {}

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> BagWriter:
        """Create the temporary bag; prefer using the writer as a context manager."""
        if self.path.exists():
            raise FileExistsError(f"BagWriter: {self.path} exists already, not overwriting")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp_dir = self.path.parent / f".{self.path.name}.tmp-{os.getpid()}"
        if self._tmp_dir.exists():
            shutil.rmtree(self._tmp_dir)
        self._tmp_dir.mkdir()
        if self.fmt == "ros1":
            writer1 = Writer1(self._tmp_dir / self.path.name)
            if self.compression is not None:
                writer1.set_compression(Writer1.CompressionFormat[self.compression.upper()])
            if self.chunk_bytes is not None:
                writer1.chunk_threshold = int(self.chunk_bytes)
            self._writer = writer1
        else:
            plugin = StoragePlugin.MCAP if self.fmt == "mcap" else StoragePlugin.SQLITE3
            inner = self.path.stem if self._single_file else self.path.name
            self._writer = Writer2(self._tmp_dir / inner, version=9, storage_plugin=plugin)
        self._writer.open()
        return self

    def close(self) -> None:
        """Finish the bag and move it to its final name."""
        if self._writer is None or self._tmp_dir is None:
            return
        self._writer.close()
        self._writer = None
        if self.fmt == "ros1":
            produced = self._tmp_dir / self.path.name
        elif self._single_file:
            produced = self._tmp_dir / self.path.stem / f"{self.path.stem}.{self.fmt}"
        else:
            produced = self._tmp_dir / self.path.name
        os.replace(produced, self.path)
        shutil.rmtree(self._tmp_dir, ignore_errors=True)
        self._tmp_dir = None

    def abort(self) -> None:
        """Drop everything written so far."""
        if self._writer is not None:
            try:
                self._writer.abort()
            except Exception:  # noqa: BLE001, S110 - cleanup must not mask the original error
                pass
            self._writer = None
        if self._tmp_dir is not None:
            shutil.rmtree(self._tmp_dir, ignore_errors=True)
            self._tmp_dir = None

    def __enter__(self) -> BagWriter:  # noqa: PYI034 - Self needs Python 3.11
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # ------------------------------------------------------------------ generic
    def _connection(self, topic: str, msgtype: str) -> Connection:
        conn = self._connections.get(topic)
        if conn is None:
            if self._writer is None:
                raise RuntimeError("BagWriter is not open; use it as a context manager")
            conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
            self._connections[topic] = conn
        elif conn.msgtype != msgtype:
            raise ValueError(f"BagWriter: topic {topic} already carries {conn.msgtype}, not {msgtype}")
        return conn

    def header(self, topic: str, stamp_ns: int, frame_id: str) -> Any:
        """A ``std_msgs/Header`` for this bag's ROS version (ROS1 headers carry a sequence number)."""
        types = self.typestore.types
        stamp = types["builtin_interfaces/msg/Time"](sec=int(stamp_ns) // 10**9, nanosec=int(stamp_ns) % 10**9)
        if self.ros_version == 1:
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return types["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)
        return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def write_message(self, topic: str, msgtype: str, msg: Any, stamp_ns: int) -> None:
        """Serialise any message object of this writer's type store and write it at ``stamp_ns``."""
        conn = self._connection(topic, msgtype)
        if self.ros_version == 1:
            data = self.typestore.serialize_ros1(msg, msgtype)
        else:
            data = self.typestore.serialize_cdr(msg, msgtype)
        assert self._writer is not None
        self._writer.write(conn, int(stamp_ns), data)

    def make(self, msgtype: str, **fields: Any) -> Any:
        """Build a message object of ``msgtype`` from this writer's type store."""
        return self.typestore.types[msgtype](**fields)

    # ------------------------------------------------------------------ sensors
    def write_image(
        self, topic: str, stamp_ns: int, array: np.ndarray, encoding: str, frame_id: str = "camera",
        log_ns: int | None = None,
    ) -> None:
        """Write a ``sensor_msgs/Image``: HxWx3 uint8 (rgb8/bgr8), HxW uint8 (mono8), HxW uint16 (mono16)."""
        if encoding not in _IMAGE_LAYOUT:
            raise ValueError(f"BagWriter.write_image: unsupported encoding {encoding!r}")
        dtype, channels = _IMAGE_LAYOUT[encoding]
        arr = np.asarray(array)
        if arr.ndim == 3 and arr.shape[2] == 1:
            arr = arr[:, :, 0]
        expected_ndim = 3 if channels > 1 else 2
        if arr.ndim != expected_ndim or (channels > 1 and arr.shape[2] != channels):
            raise ValueError(f"BagWriter.write_image: {encoding} needs {channels} channel(s), got {arr.shape}")
        arr = np.ascontiguousarray(arr.astype(dtype, copy=False))
        height, width = arr.shape[:2]
        msg = self.make(
            "sensor_msgs/msg/Image",
            header=self.header(topic, stamp_ns, frame_id),
            height=height,
            width=width,
            encoding=encoding,
            is_bigendian=0,
            step=width * channels * dtype.itemsize,
            data=arr.view(np.uint8).reshape(-1),
        )
        self.write_message(topic, "sensor_msgs/msg/Image", msg, stamp_ns if log_ns is None else log_ns)

    def write_compressed_image(
        self,
        topic: str,
        stamp_ns: int,
        array: np.ndarray,
        fmt: Literal["jpeg", "png"] = "jpeg",
        frame_id: str = "camera",
        log_ns: int | None = None,
    ) -> None:
        """Write a ``sensor_msgs/CompressedImage``; ``array`` is RGB HxWx3 or mono HxW (encoded by OpenCV)."""
        if fmt not in ("jpeg", "png"):
            raise ValueError(f"BagWriter.write_compressed_image: fmt must be 'jpeg' or 'png', got {fmt!r}")
        arr = np.asarray(array)
        if arr.dtype not in (np.uint8, np.uint16) or (arr.dtype == np.uint16 and (fmt == "jpeg" or arr.ndim == 3)):
            raise ValueError(f"BagWriter.write_compressed_image: {fmt} needs uint8 images (png also takes mono "
                             f"uint16), got {arr.dtype} {arr.shape}")
        if arr.ndim == 3:
            arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)  # OpenCV encodes BGR order
        ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", arr)
        if not ok:
            raise ValueError(f"BagWriter.write_compressed_image: OpenCV could not encode {arr.shape} as {fmt}")
        # image_transport convention: "<encoding>; <fmt> compressed <encoding>"
        enc = "rgb8" if arr.ndim == 3 else ("mono16" if arr.dtype == np.uint16 else "mono8")
        msg = self.make(
            "sensor_msgs/msg/CompressedImage",
            header=self.header(topic, stamp_ns, frame_id),
            format=f"{enc}; {fmt} compressed {'bgr8' if enc == 'rgb8' else enc}",
            data=np.frombuffer(buf.tobytes(), dtype=np.uint8),
        )
        self.write_message(topic, "sensor_msgs/msg/CompressedImage", msg, stamp_ns if log_ns is None else log_ns)

    def write_compressed_depth(
        self, topic: str, stamp_ns: int, depth: np.ndarray, encoding: Literal["16UC1", "32FC1"] = "32FC1",
        depth_max: float = 10.0, quantization: float = 100.0, frame_id: str = "camera", log_ns: int | None = None,
    ) -> None:
        """Write a ``sensor_msgs/CompressedImage`` as image_transport's ``compressedDepth`` plugin does.

        ``16UC1``: uint16 millimetres, PNG-compressed as they are. ``32FC1``: float metres, stored as
        quantised inverse depth ``q = A / d + B`` (``A = quantization * (quantization + 1)``,
        ``B = 1 - A / depth_max``) in a 16-bit PNG; 0, NaN and depths beyond ``depth_max`` become 0.
        Either payload follows a 12-byte header (int32 format, float32 A, float32 B).
        """
        arr = np.asarray(depth)
        if arr.ndim != 2:
            raise ValueError(f"BagWriter.write_compressed_depth: depth must be HxW, got {arr.shape}")
        quant_a = quant_b = 0.0
        if encoding == "16UC1":
            plane = arr.astype(np.uint16)
        elif encoding == "32FC1":
            quant_a = quantization * (quantization + 1.0)
            quant_b = 1.0 - quant_a / depth_max
            d = arr.astype(np.float32)
            ok = np.isfinite(d) & (d > 0) & (d <= depth_max)
            with np.errstate(divide="ignore", invalid="ignore"):
                plane = np.where(ok, quant_a / d + quant_b, 0.0).round().clip(0, 65535).astype(np.uint16)
        else:
            raise ValueError(f"BagWriter.write_compressed_depth: encoding must be 16UC1 or 32FC1, got {encoding!r}")
        ok_png, buf = cv2.imencode(".png", plane)
        if not ok_png:
            raise ValueError("BagWriter.write_compressed_depth: OpenCV could not encode the depth PNG")
        payload = struct.pack("<iff", 0, quant_a, quant_b) + buf.tobytes()
        msg = self.make(
            "sensor_msgs/msg/CompressedImage",
            header=self.header(topic, stamp_ns, frame_id),
            format=f"{encoding}; compressedDepth png",
            data=np.frombuffer(payload, dtype=np.uint8),
        )
        self.write_message(topic, "sensor_msgs/msg/CompressedImage", msg, stamp_ns if log_ns is None else log_ns)

    def write_tf_static(
        self, stamp_ns: int, transforms: Sequence[tuple[str, str, Sequence[float], Sequence[float]]],
        topic: str = "/tf_static",
    ) -> None:
        """Write one ``tf2_msgs/TFMessage`` of ``(parent, child, translation xyz, rotation xyzw)`` transforms
        (each maps points in ``child`` into ``parent``, as tf does)."""
        t = self.typestore.types
        items = [
            t["geometry_msgs/msg/TransformStamped"](
                header=self.header(topic, stamp_ns, parent),
                child_frame_id=child,
                transform=t["geometry_msgs/msg/Transform"](translation=self._vec3(xyz), rotation=self._quat(q)),
            )
            for parent, child, xyz, q in transforms
        ]
        msg = self.make("tf2_msgs/msg/TFMessage", transforms=items)
        self.write_message(topic, "tf2_msgs/msg/TFMessage", msg, stamp_ns)

    def _point_field(self, name: str, offset: int, datatype: int) -> Any:
        return self.make("sensor_msgs/msg/PointField", name=name, offset=offset, datatype=datatype, count=1)

    def write_pointcloud(
        self,
        topic: str,
        stamp_ns: int,
        points: np.ndarray,
        frame_id: str = "lidar",
        layout: Literal["xyzi", "livox_xyzrtl"] = "xyzi",
        log_ns: int | None = None,
    ) -> None:
        """Write a ``sensor_msgs/PointCloud2`` from (N,4) float32 x, y, z, intensity.

        ``layout="livox_xyzrtl"`` reproduces the Livox ROS driver's packed ``PointXYZRTL``: x, y, z,
        intensity as float32 at offsets 0/4/8/12, then ``tag`` (uint8, offset 16) and ``line`` (uint8,
        offset 17), ``point_step`` 18 with no padding.
        """
        pts = np.asarray(points, dtype=np.float32)
        if pts.ndim != 2 or pts.shape[1] != 4:
            raise ValueError(f"BagWriter.write_pointcloud: points must be (N,4), got {pts.shape}")
        n = pts.shape[0]
        if layout == "xyzi":
            dtype = np.dtype({"names": ["x", "y", "z", "intensity"], "formats": ["<f4"] * 4,
                              "offsets": [0, 4, 8, 12], "itemsize": 16})
            fields = [self._point_field(c, 4 * i, _FLOAT32) for i, c in enumerate(("x", "y", "z", "intensity"))]
        elif layout == "livox_xyzrtl":
            dtype = np.dtype({"names": ["x", "y", "z", "intensity", "tag", "line"],
                              "formats": ["<f4"] * 4 + ["u1", "u1"],
                              "offsets": [0, 4, 8, 12, 16, 17], "itemsize": 18})
            fields = [self._point_field(c, 4 * i, _FLOAT32) for i, c in enumerate(("x", "y", "z", "intensity"))]
            fields += [self._point_field("tag", 16, _UINT8), self._point_field("line", 17, _UINT8)]
        else:
            raise ValueError(f"BagWriter.write_pointcloud: unknown layout {layout!r}")
        rec = np.zeros(n, dtype=dtype)
        for i, c in enumerate(("x", "y", "z", "intensity")):
            rec[c] = pts[:, i]
        if layout == "livox_xyzrtl":
            rec["line"] = np.arange(n) % 6  # Livox Horizon/Avia have six laser lines
        self.write_pointcloud_raw(topic, stamp_ns, fields, dtype.itemsize, rec.view(np.uint8).reshape(-1),
                                  width=n, frame_id=frame_id, log_ns=log_ns)

    def write_pointcloud_raw(
        self,
        topic: str,
        stamp_ns: int,
        fields: Sequence[Any],
        point_step: int,
        data: np.ndarray,
        width: int,
        height: int = 1,
        row_step: int | None = None,
        is_bigendian: bool = False,
        is_dense: bool = False,
        frame_id: str = "lidar",
        log_ns: int | None = None,
    ) -> None:
        """Write a ``sensor_msgs/PointCloud2`` with an arbitrary field layout (for decoder tests)."""
        msg = self.make(
            "sensor_msgs/msg/PointCloud2",
            header=self.header(topic, stamp_ns, frame_id),
            height=height,
            width=width,
            fields=list(fields),
            is_bigendian=is_bigendian,
            point_step=point_step,
            row_step=row_step if row_step is not None else width * point_step,
            data=np.ascontiguousarray(data, dtype=np.uint8).reshape(-1),
            is_dense=is_dense,
        )
        self.write_message(topic, "sensor_msgs/msg/PointCloud2", msg, stamp_ns if log_ns is None else log_ns)

    def write_livox_custom(
        self, topic: str, stamp_ns: int, points: np.ndarray, frame_id: str = "livox_frame",
        log_ns: int | None = None,
    ) -> None:
        """Write a ``livox_ros_driver/msg/CustomMsg`` from (N,4) x, y, z, reflectivity (0..255)."""
        pts = np.asarray(points, dtype=np.float32)
        point_cls = self.typestore.types[LIVOX_CUSTOM_POINT]
        refl = np.clip(pts[:, 3], 0, 255).astype(np.uint8) if len(pts) else np.zeros(0, np.uint8)
        custom_points = [
            point_cls(offset_time=i * 1000, x=float(p[0]), y=float(p[1]), z=float(p[2]),
                      reflectivity=int(r), tag=0, line=i % 6)
            for i, (p, r) in enumerate(zip(pts, refl))
        ]
        msg = self.make(
            LIVOX_CUSTOM_MSG,
            header=self.header(topic, stamp_ns, frame_id),
            timebase=int(stamp_ns),
            point_num=len(custom_points),
            lidar_id=0,
            rsvd=np.zeros(3, dtype=np.uint8),
            points=custom_points,
        )
        self.write_message(topic, LIVOX_CUSTOM_MSG, msg, stamp_ns if log_ns is None else log_ns)

    def write_imu(
        self,
        topic: str,
        stamp_ns: int,
        linear_acceleration: Sequence[float],
        angular_velocity: Sequence[float],
        orientation_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
        frame_id: str = "imu",
        log_ns: int | None = None,
    ) -> None:
        """Write a ``sensor_msgs/Imu`` (covariances zero = unknown)."""
        msg = self.make(
            "sensor_msgs/msg/Imu",
            header=self.header(topic, stamp_ns, frame_id),
            orientation=self._quat(orientation_xyzw),
            orientation_covariance=np.zeros(9),
            angular_velocity=self._vec3(angular_velocity),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=self._vec3(linear_acceleration),
            linear_acceleration_covariance=np.zeros(9),
        )
        self.write_message(topic, "sensor_msgs/msg/Imu", msg, stamp_ns if log_ns is None else log_ns)

    def write_odometry(
        self,
        topic: str,
        stamp_ns: int,
        position: Sequence[float],
        orientation_xyzw: Sequence[float],
        linear_velocity: Sequence[float],
        angular_velocity: Sequence[float],
        frame_id: str = "odom",
        child_frame_id: str = "base_link",
        log_ns: int | None = None,
    ) -> None:
        """Write a ``nav_msgs/Odometry`` (twist in ``child_frame_id``, as REP 105 specifies)."""
        t = self.typestore.types
        pose = t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=float(position[0]), y=float(position[1]),
                                                      z=float(position[2])),
                orientation=self._quat(orientation_xyzw),
            ),
            covariance=np.zeros(36),
        )
        twist = t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=self._vec3(linear_velocity),
                                              angular=self._vec3(angular_velocity)),
            covariance=np.zeros(36),
        )
        msg = self.make(
            "nav_msgs/msg/Odometry",
            header=self.header(topic, stamp_ns, frame_id),
            child_frame_id=child_frame_id,
            pose=pose,
            twist=twist,
        )
        self.write_message(topic, "nav_msgs/msg/Odometry", msg, stamp_ns if log_ns is None else log_ns)

    def write_path(self, topic: str, stamp_ns: int, poses: np.ndarray, frame_id: str = "odom") -> None:
        """Write a ``nav_msgs/Path``; ``poses`` is ``[K, 4]`` rows of (stamp ns, x, y, yaw): each pose's
        header carries its own (future) stamp, as a planner's timed trajectory does."""
        t = self.typestore.types
        items = []
        for st, x, y, yaw in np.asarray(poses, float):
            q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
            items.append(t["geometry_msgs/msg/PoseStamped"](
                header=self.header(topic, int(st), frame_id),
                pose=t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
                                                 orientation=self._quat(q))))
        msg = self.make("nav_msgs/msg/Path", header=self.header(topic, stamp_ns, frame_id), poses=items)
        self.write_message(topic, "nav_msgs/msg/Path", msg, stamp_ns)

    def _vec3(self, v: Sequence[float]) -> Any:
        return self.typestore.types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def _quat(self, q: Sequence[float]) -> Any:
        return self.typestore.types["geometry_msgs/msg/Quaternion"](
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        )
