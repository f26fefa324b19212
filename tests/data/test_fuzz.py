"""Hypothesis fuzzing of the decoders: decoded or a clear DecodeError, never NaN or a crash."""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mammoth.data.bags import decoders as dec

FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
_SIZES = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 8: 8}


@st.composite
def pointclouds(draw):
    """Random PointCloud2 layouts: field order, datatypes, padding, endianness, row_step, bad sizes."""
    names = draw(st.permutations(["x", "y", "z", draw(st.sampled_from(["intensity", "reflectivity", "i", "t"]))]))
    if draw(st.booleans()):
        names = names + ["ring"]
    fields, offset = [], 0
    for name in names:
        dtype = draw(st.sampled_from([7, 8] if name in "xyz" else list(_SIZES)))
        offset += draw(st.integers(0, 3))  # padding between fields
        fields.append(NS(name=name, offset=offset, datatype=dtype, count=1))
        offset += _SIZES[dtype]
    point_step = offset + draw(st.integers(0, 6))
    if draw(st.integers(0, 9)) == 0:
        point_step = draw(st.integers(0, offset))  # inconsistent on purpose
    width, height = draw(st.integers(0, 40)), draw(st.integers(1, 3))
    row_step = width * point_step + draw(st.integers(0, 8))
    if draw(st.integers(0, 9)) == 0:
        row_step = draw(st.integers(0, max(0, row_step)))
    size = row_step * height - draw(st.sampled_from([0, 0, 0, 1, 7]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    data = rng.integers(0, 256, max(0, size), dtype=np.uint8)
    msg = NS(height=height, width=width, fields=fields, is_bigendian=draw(st.booleans()), point_step=point_step,
             row_step=row_step, data=data, is_dense=False)
    return msg


@FUZZ
@given(pointclouds(), st.booleans())
def test_pointcloud2_decodes_or_fails_clearly(msg, crop) -> None:
    box = ((0.0, 25.6), (-17.92, 17.92), None) if crop else None
    try:
        pts = dec.decode_pointcloud2(msg, crop=box)
    except dec.DecodeError as err:
        assert str(err)
        return
    assert pts.dtype == np.float32 and pts.ndim == 2 and pts.shape[1] == 4
    assert np.isfinite(pts).all()
    assert not ((pts[:, :3] == 0).all(axis=1)).any()
    if crop:
        assert ((pts[:, 0] >= 0) & (pts[:, 0] < 25.6)).all()


@FUZZ
@given(
    st.sampled_from(list(dec.SUPPORTED_IMAGE_ENCODINGS) + ["32SC4", "weird", ""]),
    st.integers(0, 12), st.integers(0, 12), st.integers(-4, 8), st.integers(-8, 8), st.booleans(),
    st.integers(0, 2**32 - 1),
)
def test_image_decodes_or_fails_clearly(encoding, w, h, step_extra, size_extra, bigendian, seed) -> None:
    bpp = 4 if encoding in ("32FC1",) else 8 if encoding == "64FC1" else 2 if "16" in encoding else 1
    chans = 3 if "rgb" in encoding or "bgr" in encoding or encoding == "8UC3" else 4 if "a" in encoding[-3:] else 1
    step = max(0, w * chans * bpp + step_extra)
    data = np.random.default_rng(seed).integers(0, 256, max(0, step * h + size_extra), dtype=np.uint8)
    msg = NS(encoding=encoding, width=w, height=h, step=step, is_bigendian=bigendian, data=data)
    try:
        img = dec.decode_image(msg)
    except dec.DecodeError as err:
        assert str(err)
        return
    assert img.shape[0] == h and img.shape[1] == w
    if img.dtype.kind == "f":
        return  # float depth may carry NaN; depth_to_u8 maps it to 0 (checked below)
    assert img.dtype in (np.uint8, np.uint16)


@FUZZ
@given(st.binary(min_size=0, max_size=64))
def test_compressed_garbage_fails_clearly(blob) -> None:
    msg = NS(format="jpeg", data=np.frombuffer(blob, np.uint8))
    try:
        img = dec.decode_compressed_image(msg)
    except dec.DecodeError as err:
        assert "compressed" in str(err)
        return
    assert img.size > 0


_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e3, 1e3))


def _v(x, y, z):
    return NS(x=x, y=y, z=z)


@FUZZ
@given(st.lists(_float, min_size=6, max_size=6))
def test_imu_nan_is_rejected(vals) -> None:
    msg = NS(linear_acceleration=_v(*vals[:3]), angular_velocity=_v(*vals[3:]))
    try:
        out = dec.decode_imu(msg)
    except dec.DecodeError as err:
        assert "non-finite" in str(err)
        assert not np.isfinite(vals).all()
        return
    assert np.isfinite(out).all()


@FUZZ
@given(st.lists(_float, min_size=13, max_size=13))
def test_odometry_nan_or_zero_quaternion_is_rejected(vals) -> None:
    msg = NS(pose=NS(pose=NS(position=_v(*vals[:3]), orientation=NS(x=vals[3], y=vals[4], z=vals[5], w=vals[6]))),
             twist=NS(twist=NS(linear=_v(*vals[7:10]), angular=_v(*vals[10:]))))
    try:
        out = dec.decode_odometry(msg)
    except dec.DecodeError as err:
        assert "Odometry" in str(err)
        return
    assert np.isfinite(out).all() and abs(np.linalg.norm(out[3:7]) - 1) < 1e-6


def test_depth_nan_maps_to_zero() -> None:
    from mammoth.data.preprocess import depth_to_u8

    img = np.array([[np.nan, np.inf], [10.0, 40.0]], np.float32)
    np.testing.assert_array_equal(depth_to_u8(img, "32FC1", 20.0), [[0, 0], [128, 255]])


@FUZZ
@given(st.binary(min_size=0, max_size=600), st.sampled_from([1, 2]),
       st.sampled_from(["imu", "odom", "livox"]))
def test_raw_decoders_never_return_non_finite(blob, version, kind) -> None:
    fn = {"imu": dec.decode_imu_raw, "odom": dec.decode_odometry_raw,
          "livox": lambda b, v: (0, dec.decode_livox_custom_raw(b, v))}[kind]
    try:
        _stamp, out = fn(blob, version)
    except dec.DecodeError as err:
        assert str(err)
        return
    assert np.isfinite(out).all()


@FUZZ
@given(st.lists(_float, min_size=6, max_size=6), st.sampled_from(["ros1", "mcap"]), st.text(max_size=9))
def test_raw_imu_nan_from_real_bags(vals, fmt, frame_id) -> None:
    import tempfile
    from pathlib import Path

    from mammoth.data.bags.reader import open_bag
    from mammoth.data.bags.writer import BagWriter

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / ("a.bag" if fmt == "ros1" else "a.mcap")
        with BagWriter(path, fmt) as w:  # type: ignore[arg-type]
            w.write_imu("/imu", 5, vals[:3], vals[3:], frame_id=frame_id)
        with open_bag(path) as reader:
            raw = next(r for _c, _t, r in reader.messages())
    try:
        _stamp, out = dec.decode_imu_raw(raw, 1 if fmt == "ros1" else 2)
    except dec.DecodeError as err:
        assert "non-finite" in str(err) and not np.isfinite(vals).all()
        return
    np.testing.assert_array_equal(out, vals)
