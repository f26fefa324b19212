"""Decode deserialised ROS messages into numpy arrays, vectorised and strict.

Every decoder either returns finite data or raises :class:`DecodeError` with a short reason; the
preprocessing adds the file and topic. Nothing here loops over points or pixels in Python.
"""

from __future__ import annotations

import struct
from typing import Any

import cv2
import numpy as np


class DecodeError(ValueError):
    """A message cannot be decoded (unsupported encoding, inconsistent sizes, non-finite values...)."""


# ---------------------------------------------------------------------------------------------- stamps
def stamp_ns(msg: Any) -> int:
    """Header stamp of a message in nanoseconds."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def raw_header_stamp_ns(raw: bytes | memoryview, ros_version: int) -> int:
    """Header stamp read straight from serialised bytes, without deserialising the message.

    Every sensor message starts with ``std_msgs/Header``: ROS1 serialises ``seq`` (uint32) then
    ``stamp`` (uint32 sec, uint32 nsec); CDR has a 4-byte encapsulation header (byte 1: 1 = little
    endian) followed by ``stamp`` (int32 sec, uint32 nanosec). Used to pick which messages to decode.
    """
    if ros_version == 1:
        if len(raw) < 12:
            raise DecodeError(f"message of {len(raw)} bytes is too short for a header")
        sec, nsec = struct.unpack_from("<II", raw, 4)
    else:
        if len(raw) < 12:
            raise DecodeError(f"message of {len(raw)} bytes is too short for a header")
        endian = "<" if raw[1] & 1 else ">"
        sec, nsec = struct.unpack_from(endian + "iI", raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def raw_frame_id(raw: bytes | memoryview, ros_version: int) -> str:
    """``header.frame_id`` read straight from serialised bytes (layout as in :func:`raw_header_stamp_ns`)."""
    buf = memoryview(raw).cast("B")
    try:
        if ros_version == 1:
            (flen,) = struct.unpack_from("<I", buf, 12)
            return bytes(buf[16:16 + flen]).decode()
        endian = "<" if buf[1] & 1 else ">"
        (flen,) = struct.unpack_from(endian + "I", buf, 12)
        return bytes(buf[16:16 + flen]).rstrip(b"\0").decode()  # CDR strings end in a NUL
    except (struct.error, UnicodeDecodeError) as err:
        raise DecodeError(f"cannot read the header's frame_id ({err})") from None


# ---------------------------------------------------------------------------------------------- images
#: encoding -> (dtype, channels); 8UC3 etc. follow cv_bridge (BGR order for 3/4 channel raw types)
_IMAGE_ENCODINGS: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4), "bgra8": ("u1", 4),
    "rgb16": ("u2", 3), "bgr16": ("u2", 3), "rgba16": ("u2", 4), "bgra16": ("u2", 4),
    "mono8": ("u1", 1), "mono16": ("u2", 1),
    "8UC1": ("u1", 1), "8UC3": ("u1", 3), "8UC4": ("u1", 4),
    "16UC1": ("u2", 1), "32FC1": ("f4", 1), "64FC1": ("f8", 1),
    "bayer_rggb8": ("u1", 1), "bayer_bggr8": ("u1", 1), "bayer_gbrg8": ("u1", 1), "bayer_grbg8": ("u1", 1),
    "yuv422": ("u1", 2), "uyvy": ("u1", 2), "yuv422_yuy2": ("u1", 2), "yuyv": ("u1", 2),
}

_BAYER_TO_RGB = {
    "bayer_rggb8": cv2.COLOR_BayerBG2RGB,  # OpenCV names Bayer patterns by the second row
    "bayer_bggr8": cv2.COLOR_BayerRG2RGB,
    "bayer_gbrg8": cv2.COLOR_BayerGR2RGB,
    "bayer_grbg8": cv2.COLOR_BayerGB2RGB,
}

SUPPORTED_IMAGE_ENCODINGS: tuple[str, ...] = tuple(_IMAGE_ENCODINGS)


def decode_image(msg: Any) -> np.ndarray:
    """Decode a ``sensor_msgs/Image``.

    Returns RGB ``uint8 [H,W,3]`` for colour encodings (16-bit colour is scaled to 8 bits), or the
    single channel ``[H,W]`` in its own dtype (uint8, uint16 or float32) for mono/depth encodings.
    Respects ``step`` (row padding) and ``is_bigendian``.
    """
    enc = str(msg.encoding)
    if enc not in _IMAGE_ENCODINGS:
        raise DecodeError(f"unsupported image encoding {enc!r}")
    kind, ch = _IMAGE_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise DecodeError(f"empty image {w}x{h}")
    native = np.dtype(kind)
    dtype = native.newbyteorder(">" if msg.is_bigendian else "<") if native.itemsize > 1 else native
    row_bytes = w * ch * dtype.itemsize
    if step < row_bytes:
        raise DecodeError(f"step {step} is smaller than width*channels*bytes = {row_bytes} ({enc}, {w}x{h})")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if data.size < step * (h - 1) + row_bytes:
        raise DecodeError(f"image data has {data.size} bytes, {enc} {w}x{h} with step {step} needs {step * (h - 1) + row_bytes}")
    if data.size >= step * h:
        rows = data[: step * h].reshape(h, step)[:, :row_bytes]  # a view: no copy of the frame
    else:  # the last row's padding may be missing
        rows = np.ascontiguousarray(np.lib.stride_tricks.as_strided(data, shape=(h, row_bytes), strides=(step, 1)))
    pixels = rows.view(dtype)
    pixels = pixels.reshape(h, w, ch) if ch > 1 else pixels.reshape(h, w)
    pixels = pixels.astype(native, copy=False)
    try:
        if enc in _BAYER_TO_RGB:
            return cv2.cvtColor(pixels, _BAYER_TO_RGB[enc])
        if ch == 2:
            code = cv2.COLOR_YUV2RGB_UYVY if enc in ("yuv422", "uyvy") else cv2.COLOR_YUV2RGB_YUY2
            return cv2.cvtColor(pixels, code)
    except cv2.error as err:
        raise DecodeError(f"cannot convert {enc} {w}x{h}: {err.msg if hasattr(err, 'msg') else err}") from None
    if ch == 1:
        if pixels.dtype.kind == "f":
            with np.errstate(over="ignore"):
                return pixels.astype(np.float32, copy=False)
        return pixels
    if pixels.dtype.itemsize == 2:
        pixels = (pixels >> 8).astype(np.uint8)
    bgr_order = enc.startswith(("bgr", "8UC"))
    rgb = pixels[:, :, 2::-1] if bgr_order else pixels[:, :, :3]
    return np.ascontiguousarray(rgb)


def decode_compressed_image(msg: Any) -> np.ndarray:
    """Decode a ``sensor_msgs/CompressedImage`` (JPEG/PNG...) with OpenCV: RGB uint8 or mono [H,W]."""
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if data.size == 0:
        raise DecodeError("compressed image has no data")
    if "compresseddepth" in str(msg.format).lower():
        return decode_compressed_depth(msg)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DecodeError(f"OpenCV cannot decode compressed image (format {str(msg.format)!r})")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        else:
            img = img[:, :, 0]
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
    return img


#: compressed_depth_image_transport's ConfigHeader: int32 format (0 = inverse depth), float32
#: depthQuantA, float32 depthQuantB; the PNG (or RVL) payload follows
_DEPTH_HEADER = struct.Struct("<iff")


def decode_compressed_depth(msg: Any) -> np.ndarray:
    """Decode image_transport's ``compressedDepth`` (format ``"16UC1; compressedDepth png"`` or
    ``"32FC1; compressedDepth"``): a 12-byte header, then a 16-bit PNG.

    16UC1 images are the depth in millimetres as stored (uint16 ``[H,W]``). 32FC1 images are stored as
    quantised inverse depth ``q = A / d + B`` and come back as float32 metres ``d = A / (q - B)``; a
    zero (no return) stays 0.
    """
    fmt = str(msg.format)
    enc = fmt.split(";")[0].strip()
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if data.size <= _DEPTH_HEADER.size:
        raise DecodeError(f"compressedDepth image of {data.size} bytes has no payload after its 12-byte header")
    if "rvl" in fmt.lower():
        raise DecodeError(f"compressedDepth RVL codec is not supported (format {fmt!r}); record with png")
    _kind, quant_a, quant_b = _DEPTH_HEADER.unpack_from(data[:_DEPTH_HEADER.size].tobytes())
    img = cv2.imdecode(data[_DEPTH_HEADER.size:], cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 2 or img.dtype != np.uint16:
        raise DecodeError(f"compressedDepth payload is not a 16-bit single-channel PNG (format {fmt!r})")
    if enc in ("16UC1", "mono16"):
        return img
    if enc != "32FC1":
        raise DecodeError(f"compressedDepth with unsupported encoding {enc!r} (expected 16UC1 or 32FC1)")
    q = img.astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(q > 0, np.float32(quant_a) / (q - np.float32(quant_b)), 0.0).astype(np.float32)
    return np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)


# ---------------------------------------------------------------------------------------------- points
_POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_INTENSITY_NAMES = ("intensity", "reflectivity", "i", "remission")


def pointcloud2_dtype(msg: Any) -> tuple[np.dtype, bool]:
    """Structured dtype of one point (x, y, z and, if present, intensity) and whether it has intensity."""
    point_step = int(msg.point_step)
    endian = ">" if msg.is_bigendian else "<"
    by_name = {str(f.name): f for f in msg.fields}
    missing = [c for c in ("x", "y", "z") if c not in by_name]
    if missing:
        raise DecodeError(f"PointCloud2 has no field(s) {missing} (fields: {sorted(by_name)})")
    chosen = [("x", by_name["x"]), ("y", by_name["y"]), ("z", by_name["z"])]
    inten = next((by_name[n] for n in _INTENSITY_NAMES if n in by_name), None)
    if inten is not None:
        chosen.append(("intensity", inten))
    names, formats, offsets = [], [], []
    for name, f in chosen:
        code = _POINTFIELD_DTYPES.get(int(f.datatype))
        if code is None:
            raise DecodeError(f"PointCloud2 field {f.name!r} has unknown datatype {f.datatype}")
        size = np.dtype(code).itemsize
        if int(f.offset) < 0 or int(f.offset) + size > point_step:
            raise DecodeError(
                f"PointCloud2 field {f.name!r} (offset {f.offset}, {size} bytes) exceeds point_step {point_step}"
            )
        names.append(name)
        formats.append(endian + code)
        offsets.append(int(f.offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step}), inten is not None


def decode_pointcloud2(msg: Any, crop: tuple | None = None) -> np.ndarray:
    """:func:`decode_pointcloud2_counted` without the count and transform."""
    return decode_pointcloud2_counted(msg, crop)[0]


def decode_pointcloud2_counted(msg: Any, crop: tuple | None = None,
                               transform: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Decode a ``sensor_msgs/PointCloud2`` of any field layout into float32 ``[N,4]`` x, y, z, intensity.

    Handles any ``point_step`` (e.g. Livox PointXYZRTL's packed 18 bytes), row padding
    (``row_step > width*point_step``), big-endian data and integer fields. Points at exactly (0,0,0)
    (Livox marks lost returns that way) and points with any non-finite value are dropped; a missing
    intensity field reads as 0. With ``crop = (x_range, y_range, z_range_or_None)`` only points
    inside that box are returned (lower bounds inclusive, upper exclusive): one copy of the four
    fields, one validity/crop mask, one gather. ``transform`` (4x4, sensor to base frame) moves the
    points into the robot's frame before the crop. Returns the points and the number of valid points
    before the crop (how much of the scan the crop kept).
    """
    h, w = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    if h * w == 0:
        return np.zeros((0, 4), np.float32), 0
    if point_step <= 0:
        raise DecodeError(f"PointCloud2 point_step {point_step} must be positive")
    dtype, has_intensity = pointcloud2_dtype(msg)
    if row_step < w * point_step:
        raise DecodeError(f"PointCloud2 row_step {row_step} < width*point_step = {w * point_step}")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    needed = row_step * (h - 1) + w * point_step
    if data.size < needed:
        raise DecodeError(f"PointCloud2 data has {data.size} bytes, {w}x{h} points need {needed}")
    if h > 1 and row_step != w * point_step:
        rows = np.lib.stride_tricks.as_strided(data, shape=(h, w * point_step), strides=(row_step, 1))
        data = np.ascontiguousarray(rows).reshape(-1)
    rec = np.frombuffer(data, dtype=dtype, count=h * w)
    # copy the four fields into one contiguous float32 block first (one strided pass each); masks on
    # contiguous columns and a 16-byte-row gather are then much cheaper than working on the strided
    # record. Casting first also turns float64 values beyond float32's range into inf (dropped below).
    out = np.empty((h * w, 4), np.float32)
    with np.errstate(over="ignore", invalid="ignore"):
        out[:, 0] = rec["x"]
        out[:, 1] = rec["y"]
        out[:, 2] = rec["z"]
        out[:, 3] = rec["intensity"] if has_intensity else 0.0
    return _transform_and_crop(out, has_intensity, crop, transform)


def _transform_and_crop(out: np.ndarray, check_intensity: bool, crop: tuple | None,
                        transform: np.ndarray | None) -> tuple[np.ndarray, int]:
    """Valid points of a contiguous float32 ``[N,4]`` block, moved by ``transform`` and cropped."""
    valid = _valid_mask(out[:, 0], out[:, 1], out[:, 2], out[:, 3] if check_intensity else None, None)
    n_valid = int(np.count_nonzero(valid))
    if crop is None and transform is None:
        return out.view(np.complex128).reshape(-1)[valid].view(np.float32).reshape(-1, 4), n_valid
    if transform is not None:
        # the (0,0,0) lost-return marker lives in the sensor frame: validity is decided before moving
        out = out.view(np.complex128).reshape(-1)[valid].view(np.float32).reshape(-1, 4)
        m = np.asarray(transform, np.float64)
        out[:, :3] = (out[:, :3] @ m[:3, :3].T.astype(np.float32)) + m[:3, 3].astype(np.float32)
        valid = np.ones(len(out), bool)
    if crop is not None:
        (x0, x1), (y0, y1), zr = crop
        x, y, z = out[:, 0], out[:, 1], out[:, 2]
        valid &= (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        if zr is not None:
            valid &= (z >= zr[0]) & (z < zr[1])
    return out.view(np.complex128).reshape(-1)[valid].view(np.float32).reshape(-1, 4), n_valid


def transform_and_crop(points: np.ndarray, crop: tuple | None, transform: np.ndarray | None) -> tuple[np.ndarray, int]:
    """Already-filtered ``[N,4]`` points (e.g. Livox CustomMsg) moved by ``transform`` and cropped;
    also returns ``N`` (the count before the crop)."""
    pts = np.ascontiguousarray(points, np.float32)
    return _transform_and_crop(pts, False, crop, transform)


def _valid_mask(x: np.ndarray, y: np.ndarray, z: np.ndarray, inten: np.ndarray | None,
                crop: tuple | None) -> np.ndarray:
    if crop is not None:
        (x0, x1), (y0, y1), zr = crop
        # comparisons with NaN are False, so the box also drops non-finite x/y
        keep = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        keep &= np.isfinite(z) if zr is None else (z >= zr[0]) & (z < zr[1])
    else:
        keep = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    keep &= (x != 0) | (y != 0) | (z != 0)
    if inten is not None and inten.dtype.kind == "f":
        keep &= np.isfinite(inten)
    return keep


def filter_points(points: np.ndarray) -> np.ndarray:
    """Drop non-finite points and the all-zero points that stand for lost returns."""
    keep = _valid_mask(points[:, 0], points[:, 1], points[:, 2], points[:, 3], None)
    return points if keep.all() else points[keep]


def decode_livox_custom(msg: Any) -> np.ndarray:
    """Decode a ``livox_ros_driver/CustomMsg`` into float32 ``[N,4]`` (intensity = reflectivity)."""
    pts = msg.points
    n = len(pts)
    if n == 0:
        return np.zeros((0, 4), np.float32)
    out = np.fromiter(
        (v for p in pts for v in (p.x, p.y, p.z, p.reflectivity)), dtype=np.float32, count=4 * n
    ).reshape(n, 4)
    return filter_points(out)


_LIVOX_FIELDS = {"names": ["x", "y", "z", "reflectivity"], "formats": ["<f4", "<f4", "<f4", "u1"],
                 "offsets": [4, 8, 12, 16]}


def decode_livox_custom_raw(raw: bytes | memoryview, ros_version: int) -> np.ndarray:
    """Decode serialised ``livox_ros_driver(2)/CustomMsg`` bytes straight into float32 ``[N,4]``.

    Deserialising a CustomMsg builds one Python object per point (tens of thousands per scan); this
    reads the packed array with a structured dtype instead. ROS1 packs each ``CustomPoint`` in 19
    bytes; CDR aligns every element's leading uint32 to 4 bytes, giving a 20-byte stride.
    """
    buf = memoryview(raw).cast("B")
    try:
        if ros_version == 1:
            (flen,) = struct.unpack_from("<I", buf, 12)
            pos = 16 + flen + 8 + 4 + 1 + 3
            (count,) = struct.unpack_from("<I", buf, pos)
            start, stride, endian = pos + 4, 19, "<"
        else:
            endian = "<" if buf[1] & 1 else ">"
            body = buf[4:]
            (flen,) = struct.unpack_from(endian + "I", body, 8)
            pos = 12 + flen
            pos = (pos + 7) // 8 * 8 + 8      # timebase: uint64, 8-aligned
            pos = (pos + 3) // 4 * 4 + 4      # point_num
            pos += 1 + 3                      # lidar_id, rsvd[3]
            pos = (pos + 3) // 4 * 4
            (count,) = struct.unpack_from(endian + "I", body, pos)
            start, stride = 4 + pos + 4, 20
    except (struct.error, IndexError):
        raise DecodeError(f"CustomMsg of {len(buf)} bytes is truncated") from None
    if count == 0:
        return np.zeros((0, 4), np.float32)
    need = start + (count - 1) * stride + 19
    if len(buf) < need:
        raise DecodeError(f"CustomMsg has {len(buf)} bytes, {count} points need {need}")
    data = bytes(buf[start:need]) + b"\0" * (stride - 19)
    fields = dict(_LIVOX_FIELDS, itemsize=stride)
    if endian == ">":
        fields["formats"] = [">f4", ">f4", ">f4", "u1"]
    rec = np.frombuffer(data, dtype=np.dtype(fields), count=count)
    out = np.empty((count, 4), np.float32)
    out[:, 0], out[:, 1], out[:, 2], out[:, 3] = rec["x"], rec["y"], rec["z"], rec["reflectivity"]
    return filter_points(out)


def crop_points(points: np.ndarray, x_range: tuple[float, float], y_range: tuple[float, float],
                z_range: tuple[float, float] | None = None) -> np.ndarray:
    """Keep points inside the (PointPillars) range; bounds are inclusive at the lower, exclusive at the upper end."""
    x, y = points[:, 0], points[:, 1]
    keep = (x >= x_range[0]) & (x < x_range[1]) & (y >= y_range[0]) & (y < y_range[1])
    if z_range is not None:
        z = points[:, 2]
        keep &= (z >= z_range[0]) & (z < z_range[1])
    return points[keep]


# ---------------------------------------------------------------------------------------------- imu/odom
def _vec(v: Any) -> tuple[float, float, float]:
    return float(v.x), float(v.y), float(v.z)


def decode_imu(msg: Any) -> np.ndarray:
    """``sensor_msgs/Imu`` -> float64 ``[6]``: linear acceleration (m/s^2) then angular velocity (rad/s)."""
    out = np.array(_vec(msg.linear_acceleration) + _vec(msg.angular_velocity), dtype=np.float64)
    if not np.isfinite(out).all():
        raise DecodeError("Imu has non-finite acceleration or angular velocity")
    return out


def decode_odometry(msg: Any) -> np.ndarray:
    """``nav_msgs/Odometry`` -> float64 ``[13]``: position xyz, orientation xyzw (normalised), linear
    velocity xyz, angular velocity xyz (twist in the child frame)."""
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    t = msg.twist.twist
    out = np.array(
        (p.x, p.y, p.z, q.x, q.y, q.z, q.w) + _vec(t.linear) + _vec(t.angular), dtype=np.float64
    )
    return _check_odometry(out)


def _after_header(buf: memoryview, ros_version: int) -> tuple[str, memoryview, int, int]:
    """(endian, body, stamp_ns, offset just after the header's frame_id) of a serialised message."""
    if ros_version == 1:
        sec, nsec, flen = struct.unpack_from("<III", buf, 4)
        return "<", buf, sec * 1_000_000_000 + nsec, 16 + flen
    endian = "<" if buf[1] & 1 else ">"
    body = buf[4:]
    sec, nsec, flen = struct.unpack_from(endian + "iII", body, 0)
    return endian, body, sec * 1_000_000_000 + nsec, 12 + flen


def _align8(pos: int, ros_version: int) -> int:
    return pos if ros_version == 1 else (pos + 7) // 8 * 8


def decode_imu_raw(raw: bytes | memoryview, ros_version: int) -> tuple[int, np.ndarray]:
    """``sensor_msgs/Imu`` straight from serialised bytes: ``(header stamp ns, [6])`` as :func:`decode_imu`.

    Decoding thousands of IMU messages through generic deserialisation dominates small-message
    cost; the layout is fixed after the header's frame_id, so ``struct`` reads it directly.
    """
    buf = memoryview(raw).cast("B")
    try:
        endian, body, stamp, pos = _after_header(buf, ros_version)
        p = _align8(pos, ros_version)
        ang = struct.unpack_from(endian + "3d", body, p + 104)
        lin = struct.unpack_from(endian + "3d", body, p + 200)
    except (struct.error, IndexError):
        raise DecodeError(f"Imu message of {len(buf)} bytes is truncated") from None
    out = np.array(lin + ang, dtype=np.float64)
    if not np.isfinite(out).all():
        raise DecodeError("Imu has non-finite acceleration or angular velocity")
    return stamp, out


def decode_odometry_raw(raw: bytes | memoryview, ros_version: int) -> tuple[int, np.ndarray]:
    """``nav_msgs/Odometry`` straight from serialised bytes: ``(header stamp ns, [13])`` as :func:`decode_odometry`."""
    buf = memoryview(raw).cast("B")
    try:
        endian, body, stamp, pos = _after_header(buf, ros_version)
        if ros_version != 1:
            pos = (pos + 3) // 4 * 4
        (clen,) = struct.unpack_from(endian + "I", body, pos)
        q = _align8(pos + 4 + clen, ros_version)
        pose = struct.unpack_from(endian + "7d", body, q)
        twist = struct.unpack_from(endian + "6d", body, q + 56 + 288)
    except (struct.error, IndexError):
        raise DecodeError(f"Odometry message of {len(buf)} bytes is truncated") from None
    return stamp, _check_odometry(np.array(pose + twist, dtype=np.float64))


def _check_odometry(out: np.ndarray) -> np.ndarray:
    if not np.isfinite(out).all():
        raise DecodeError("Odometry has non-finite pose or twist")
    q = out[3:7]
    scale = float(np.abs(q).max())
    if scale < 1e-9:
        raise DecodeError("Odometry orientation quaternion has zero norm")
    q = q / scale  # scale first so huge components cannot overflow the norm
    out[3:7] = q / np.linalg.norm(q)
    return out


def quaternion_yaw(q_xyzw: np.ndarray) -> np.ndarray:
    """Yaw (rotation about +z) of quaternions ``[..., 4]`` in x, y, z, w order."""
    x, y, z, w = q_xyzw[..., 0], q_xyzw[..., 1], q_xyzw[..., 2], q_xyzw[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
