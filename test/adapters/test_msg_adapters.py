"""msg_adapters: core arrays ↔ ROS messages (round trips, conventions, bad messages).

No node and no rclpy context: only message classes and ``rclpy.serialization`` (which
proves the messages are well-formed CDR for DDS).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Image, PointCloud2, PointField
from shape_msgs.msg import Mesh
from std_msgs.msg import Header
from visualization_msgs.msg import Marker

import msg_adapters as ma
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm
from stent_instantiation.pose.status import SegmentStatus

STAMP = Time(sec=1_700_000_000, nanosec=123_456_789)


def _cdr_round_trip(msg: object) -> object:
    return deserialize_message(serialize_message(msg), type(msg))


def _stamp_equal(header: Header, stamp: Time = STAMP) -> bool:
    return header.stamp.sec == stamp.sec and header.stamp.nanosec == stamp.nanosec


# --------------------------------------------------------------------------- header


def test_make_header_accepts_time_tuple_and_seconds_and_never_shares() -> None:
    header = ma.make_header(STAMP, ma.XRAY_SOURCE_FRAME)
    assert header.frame_id == "xray_source" and _stamp_equal(header)
    assert header.stamp is not STAMP
    assert ma.make_header(STAMP, "a") is not ma.make_header(STAMP, "a")
    assert ma.make_stamp((3, 999_999_999)) == Time(sec=3, nanosec=999_999_999)
    assert ma.make_stamp(12.25) == Time(sec=12, nanosec=250_000_000)
    assert ma.make_stamp(-0.25) == Time(sec=-1, nanosec=750_000_000)
    assert ma.make_stamp(1.9999999999) == Time(sec=2, nanosec=0)
    assert ma.make_stamp(7) == Time(sec=7, nanosec=0)
    assert ma.stamp_to_seconds((2, 500_000_000)) == 2.5
    assert ma.CARM_ISOCENTER_FRAME == "carm_isocenter"


@pytest.mark.parametrize(
    ("stamp", "match"),
    [
        ((1, 1_000_000_000), "nanosec"),
        ((1, 2, 3), "tuple"),
        ((1.0, 2), "tuple"),
        (float("nan"), "not finite"),
        (2.0**40, "int32"),
        (True, "expected"),
        ("now", "expected"),
    ],
)
def test_make_stamp_rejects_bad_stamps(stamp: object, match: str) -> None:
    with pytest.raises(ma.HeaderConversionError, match=match):
        ma.make_stamp(stamp)  # type: ignore[arg-type]


def test_errors_are_value_errors_of_the_package() -> None:
    for cls in (ma.ImageConversionError, ma.PointCloudConversionError, ma.MeshConversionError):
        assert issubclass(cls, ma.MessageConversionError)
        assert issubclass(cls, StentInstantiationError) and issubclass(cls, ValueError)
    with pytest.raises(ma.HeaderConversionError, match="frame_id"):
        ma.make_header(STAMP, 5)  # type: ignore[arg-type]


def test_adapters_do_not_import_rclpy() -> None:
    code = (
        "import sys, msg_adapters; sys.exit(int(any(m.startswith('rclpy') for m in sys.modules)))"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


# --------------------------------------------------------------------------- image


def _random_image(encoding: str, rng: np.random.Generator, shape=(7, 5)) -> np.ndarray:
    dtype = ma.ENCODING_DTYPES[encoding]
    if dtype.kind == "f":
        return rng.normal(size=shape).astype(dtype)
    return rng.integers(0, np.iinfo(dtype).max, size=shape, endpoint=True).astype(dtype)


@pytest.mark.parametrize("encoding", ["mono8", "mono16", "16UC1", "32FC1"])
def test_image_round_trip_each_encoding(encoding: str) -> None:
    rng = np.random.default_rng(1)
    array = _random_image(encoding, rng)
    msg = ma.image_to_msg(array, encoding, STAMP, "xray_source")
    bpp = array.dtype.itemsize
    assert (msg.height, msg.width, msg.step) == (7, 5, 5 * bpp)
    assert msg.encoding == encoding and msg.is_bigendian == 0
    assert (
        len(msg.data) == 7 * 5 * bpp
        and msg.data.tobytes() == array.astype("<" + array.dtype.str[1:]).tobytes()
    )
    assert _stamp_equal(msg.header) and msg.header.frame_id == "xray_source"
    back = ma.msg_to_image(msg)
    assert back.dtype == array.dtype and back.dtype.isnative
    np.testing.assert_array_equal(back, array)
    # The result owns its data (writing it does not touch the message).
    back[0, 0] = 0
    np.testing.assert_array_equal(ma.msg_to_image(msg), array)
    # Well-formed for DDS.
    np.testing.assert_array_equal(ma.msg_to_image(_cdr_round_trip(msg)), array)


@pytest.mark.parametrize("encoding", ["mono16", "16UC1", "32FC1", "mono8"])
def test_image_big_endian_input_with_padded_step(encoding: str) -> None:
    rng = np.random.default_rng(2)
    array = _random_image(encoding, rng, shape=(4, 6))
    dtype = ma.ENCODING_DTYPES[encoding]
    big = array.astype(dtype.newbyteorder(">"))
    pad = 3  # odd padding: rows are not aligned to the element size
    step = 6 * dtype.itemsize + pad
    rows = np.full((4, step), 0xAB, dtype=np.uint8)  # garbage in the padding
    rows[:, : 6 * dtype.itemsize] = big.view(np.uint8).reshape(4, -1)
    msg = Image(height=4, width=6, encoding=encoding, is_bigendian=1, step=step)
    msg.data = rows.tobytes()
    back = ma.msg_to_image(msg)
    assert back.dtype == dtype and back.dtype.isnative
    np.testing.assert_array_equal(back, array)


def test_image_write_with_padding_round_trips() -> None:
    array = np.arange(12, dtype=np.uint16).reshape(3, 4) * 1000
    msg = ma.image_to_msg(array, "mono16", STAMP, step=10)
    assert msg.step == 10 and len(msg.data) == 30
    assert bytes(msg.data[8:10]) == b"\0\0"  # zero padding
    np.testing.assert_array_equal(ma.msg_to_image(msg), array)
    # A non-native (big-endian) input array is written little-endian.
    msg_be = ma.image_to_msg(array.astype(">u2"), "16UC1", STAMP)
    assert msg_be.is_bigendian == 0 and bytes(msg_be.data[2:4]) == (1000).to_bytes(2, "little")


def test_image_write_fills_data_with_the_array_bytes() -> None:
    """``data`` holds the array's little-endian bytes (written with ``tobytes``)."""
    array = np.random.default_rng(9).integers(0, 65535, size=(512, 512), dtype=np.uint16)
    msg = ma.image_to_msg(array, "mono16", STAMP)
    assert len(msg.data) == 512 * 512 * 2
    assert bytes(msg.data) == array.astype("<u2").tobytes()


def _image_msg(**kwargs: object) -> Image:
    fields = {"height": 2, "width": 3, "encoding": "mono16", "step": 6, "is_bigendian": 0}
    fields.update(kwargs)
    data = fields.pop("data", bytes(12))
    msg = Image(**fields)
    msg.data = data
    return msg


@pytest.mark.parametrize(
    ("msg", "match"),
    [
        (_image_msg(encoding="rgb8"), "encoding: 'rgb8' is not supported"),
        (_image_msg(encoding="bayer_rggb8"), "bayer_rggb8"),
        (_image_msg(step=5, data=bytes(10)), r"step: 5 is smaller than width \* bytes_per_pixel"),
        (_image_msg(data=bytes(11)), "data: length 11 is too short; expected height \\* step"),
        (_image_msg(data=bytes(14)), "data: length 14 is too long"),
        (_image_msg(height=0, data=b""), "height=0"),
        (_image_msg(width=0, step=0, data=b""), "width=0"),
    ],
)
def test_bad_image_messages_raise_clear_errors(msg: Image, match: str) -> None:
    with pytest.raises(ma.ImageConversionError, match=match):
        ma.msg_to_image(msg)


@pytest.mark.parametrize(
    ("array", "encoding", "kwargs", "match"),
    [
        (np.zeros((2, 2), np.float64), "32FC1", {}, "dtype float64 does not match encoding 32FC1"),
        (np.zeros((2, 2), np.uint16), "mono8", {}, "dtype uint16 does not match encoding mono8"),
        (np.zeros((2, 2), np.int16), "16UC1", {}, "dtype int16"),
        (np.zeros((2, 2), np.uint8), "bgr8", {}, "encoding: 'bgr8'"),
        (np.zeros((2, 2, 3), np.uint8), "mono8", {}, "2D"),
        (np.zeros((0, 2), np.uint8), "mono8", {}, "height=0"),
        (np.zeros((2, 4), np.uint16), "mono16", {"step": 7}, "step: 7 is smaller"),
    ],
)
def test_bad_image_arrays_raise_clear_errors(
    array: np.ndarray, encoding: str, kwargs: dict, match: str
) -> None:
    with pytest.raises(ma.ImageConversionError, match=match):
        ma.image_to_msg(array, encoding, STAMP, **kwargs)


# --------------------------------------------------------------------------- poses


def _random_poses(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    R = Rotation.random(n, random_state=seed).as_matrix()
    # Include the hard cases: half turns about each axis and the identity.
    R[: min(n, 4)] = [
        np.diag([1.0, -1.0, -1.0]),
        np.diag([-1.0, 1.0, -1.0]),
        np.diag([-1.0, -1.0, 1.0]),
        np.eye(3),
    ][:n]
    t = np.random.default_rng(seed).normal(scale=300.0, size=(n, 3))
    return R, t


def test_pose_array_round_trip_random_rotations() -> None:
    R, t = _random_poses(64, seed=3)
    msg = ma.poses_to_msg(R, t, STAMP, ma.XRAY_SOURCE_FRAME)
    assert isinstance(msg, PoseArray) and len(msg.poses) == 64
    assert _stamp_equal(msg.header) and msg.header.frame_id == "xray_source"
    for i, pose in enumerate(msg.poses):
        # mm -> m is exactly a division by 1000.
        assert [pose.position.x, pose.position.y, pose.position.z] == (t[i] / 1000.0).tolist()
        q = np.array(
            [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
        )
        assert q[3] >= 0.0 and abs(np.linalg.norm(q) - 1.0) < 1e-15
    back = ma.msg_to_poses(_cdr_round_trip(msg))
    assert back.valid.all()
    np.testing.assert_allclose(back.R, R, atol=1e-12, rtol=0)
    np.testing.assert_allclose(back.t_mm, t, rtol=4.5e-16, atol=0)
    # Quaternions agree with an independent implementation (up to sign).
    q_ref = Rotation.from_matrix(R).as_quat()
    q_ref[q_ref[:, 3] < 0] *= -1
    q = ma.rotation_to_quaternion(R)
    np.testing.assert_allclose(np.abs(q), np.abs(q_ref), atol=1e-12)
    np.testing.assert_allclose(ma.quaternion_to_rotation(q), R, atol=1e-12)


def test_failed_segments_keep_their_index_as_nan() -> None:
    R, t = _random_poses(5, seed=4)
    R[1] = np.nan  # the core's failed pose
    t[1] = np.nan
    valid = np.array([True, True, True, False, True])  # failed by the caller's flag
    msg = ma.poses_to_msg(R, t, STAMP, valid=valid)
    assert len(msg.poses) == 5
    for i in (1, 3):
        p, o = msg.poses[i].position, msg.poses[i].orientation
        assert np.isnan([p.x, p.y, p.z, o.x, o.y, o.z, o.w]).all()
    back = ma.msg_to_poses(msg)
    np.testing.assert_array_equal(back.valid, [True, False, True, False, True])
    assert np.isnan(back.R[[1, 3]]).all() and np.isnan(back.t_mm[[1, 3]]).all()
    np.testing.assert_allclose(back.R[[0, 2, 4]], R[[0, 2, 4]], atol=1e-12)
    np.testing.assert_allclose(back.t_mm[[0, 2, 4]], t[[0, 2, 4]], rtol=1e-15)


def test_failed_segments_zero_sentinel_is_nan_free() -> None:
    R, t = _random_poses(3, seed=5)
    R[2] = np.nan
    msg = ma.poses_to_msg(R, t, STAMP, failed="zero")
    p, o = msg.poses[2].position, msg.poses[2].orientation
    assert [p.x, p.y, p.z, o.x, o.y, o.z, o.w] == [0.0] * 7
    back = ma.msg_to_poses(_cdr_round_trip(msg))
    np.testing.assert_array_equal(back.valid, [True, True, False])
    assert np.isnan(back.t_mm[2]).all()


def test_pose_and_bad_poses() -> None:
    R, t = _random_poses(6, seed=6)
    pose = ma.pose_to_msg(R[5], t[5])
    R_back, t_back = ma.msg_to_pose(pose)
    np.testing.assert_allclose(R_back, R[5], atol=1e-12)
    np.testing.assert_allclose(t_back, t[5], rtol=1e-15)
    empty = ma.poses_to_msg(np.zeros((0, 3, 3)), np.zeros((0, 3)), STAMP)
    assert len(empty.poses) == 0 and ma.msg_to_poses(empty).R.shape == (0, 3, 3)
    bad = R.copy()
    bad[4] = np.diag([1.0, 1.0, -1.0])  # a reflection
    with pytest.raises(ma.PoseConversionError, match=r"R\[4\]: not a proper rotation"):
        ma.poses_to_msg(bad, t, STAMP)
    with pytest.raises(ma.PoseConversionError, match="failed"):
        ma.poses_to_msg(R, t, STAMP, failed="skip")  # type: ignore[arg-type]
    with pytest.raises(ma.PoseConversionError, match="t_mm"):
        ma.poses_to_msg(R, t[:3], STAMP)
    with pytest.raises(ma.PoseConversionError, match="norm"):
        ma.quaternion_to_rotation(np.zeros(4))


# --------------------------------------------------------------------------- markers_2d


def _detections(n: int = 6) -> ma.MarkerDetections:
    rng = np.random.default_rng(7)
    return ma.MarkerDetections(
        uv=rng.uniform(0, 512, size=(n, 2)),
        segment=rng.integers(-1, 4, size=n),
        type=rng.integers(-1, 5, size=n),
        score=rng.uniform(size=n),
    )


def test_point_cloud_round_trip() -> None:
    det = _detections()
    msg = ma.markers_to_cloud(det, STAMP, ma.XRAY_SOURCE_FRAME)
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 6, 20, 120)
    assert not msg.is_bigendian and msg.is_dense and len(msg.data) == 120
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("u", 0, PointField.FLOAT32, 1),
        ("v", 4, PointField.FLOAT32, 1),
        ("segment", 8, PointField.INT32, 1),
        ("type", 12, PointField.INT32, 1),
        ("score", 16, PointField.FLOAT32, 1),
    ]
    back = ma.cloud_to_markers(_cdr_round_trip(msg))
    assert back.uv.dtype == np.float64 and back.segment.dtype == np.int64
    np.testing.assert_array_equal(back.uv, det.uv.astype(np.float32))
    np.testing.assert_array_equal(back.segment, det.segment)
    np.testing.assert_array_equal(back.type, det.type)
    np.testing.assert_array_equal(back.score, det.score.astype(np.float32))
    empty = ma.cloud_to_markers(ma.markers_to_cloud(ma.MarkerDetections(np.zeros((0, 2))), STAMP))
    assert len(empty) == 0 and empty.uv.shape == (0, 2)


@pytest.mark.parametrize("big_endian", [False, True])
def test_point_cloud_other_field_order_offsets_and_padding(big_endian: bool) -> None:
    """A cloud as another tool might send it: other order, float64 u, padding, 2 rows."""
    det = _detections(6)
    e = ">" if big_endian else "<"
    dtype = np.dtype(
        {
            "names": ["score", "intensity", "type", "u", "segment", "v"],
            "formats": [e + "f4", e + "f4", e + "i2", e + "f8", e + "u1", e + "f4"],
            "offsets": [0, 4, 10, 16, 26, 28],
            "itemsize": 40,  # trailing padding
        }
    )
    points = np.zeros(6, dtype)
    points["score"], points["type"], points["u"] = det.score, det.type, det.uv[:, 0]
    points["segment"] = np.maximum(det.segment, 0)
    points["v"] = det.uv[:, 1]
    points["intensity"] = 99.0
    row_step = 3 * 40 + 8  # row padding
    data = np.full((2, row_step), 0xEE, np.uint8)
    data[:, : 3 * 40] = points.view(np.uint8).reshape(2, 3 * 40)
    types = {"f4": PointField.FLOAT32, "f8": PointField.FLOAT64, "i2": PointField.INT16}
    types["u1"] = PointField.UINT8
    fields = [
        PointField(
            name=name,
            offset=dtype.fields[name][1],
            datatype=types[dtype.fields[name][0].str[1:]],
            count=1,
        )
        for name in dtype.names
    ]
    msg = PointCloud2(
        height=2, width=3, fields=fields, is_bigendian=big_endian, point_step=40, row_step=row_step
    )
    msg.data = data.tobytes()
    back = ma.cloud_to_markers(_cdr_round_trip(msg))
    np.testing.assert_array_equal(back.uv[:, 0], det.uv[:, 0])  # float64 kept exactly
    np.testing.assert_array_equal(back.uv[:, 1], det.uv[:, 1].astype(np.float32))
    np.testing.assert_array_equal(back.segment, np.maximum(det.segment, 0))
    np.testing.assert_array_equal(back.type, det.type)
    np.testing.assert_array_equal(back.score, det.score.astype(np.float32))


def test_point_cloud_missing_and_mistyped_fields() -> None:
    msg = ma.markers_to_cloud(_detections(), STAMP)
    without_type = PointCloud2(
        height=1,
        width=msg.width,
        fields=[f for f in msg.fields if f.name != "type"],
        point_step=msg.point_step,
        row_step=msg.row_step,
    )
    without_type.data = msg.data
    with pytest.raises(ma.PointCloudConversionError, match=r"fields: missing \['type'\]"):
        ma.cloud_to_markers(without_type)
    # Optional fields may be absent when not required.
    loose = ma.cloud_to_markers(without_type, required=("u", "v"))
    assert (loose.type == ma.UNKNOWN).all()
    wrong = _cdr_round_trip(msg)
    wrong.fields[2].datatype = PointField.FLOAT32  # segment as float
    with pytest.raises(
        ma.PointCloudConversionError, match=r"fields\['segment'\]\.datatype: 7 \(FLOAT32\)"
    ):
        ma.cloud_to_markers(wrong)
    short = _cdr_round_trip(msg)
    short.data = msg.data[:-1]
    with pytest.raises(ma.PointCloudConversionError, match="data: length 119"):
        ma.cloud_to_markers(short)
    outside = _cdr_round_trip(msg)
    outside.fields[4].offset = 18
    with pytest.raises(ma.PointCloudConversionError, match="exceeds point_step"):
        ma.cloud_to_markers(outside)
    with pytest.raises(ma.PointCloudConversionError, match="uv"):
        ma.MarkerDetections(uv=np.zeros((3, 3)))


# --------------------------------------------------------------------------- mesh


def _tetrahedron_mm() -> tuple[np.ndarray, np.ndarray]:
    vertices = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]])
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])  # CCW from outside
    return vertices + [1.0, 2.0, 3.0], faces


def _normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_triangle_list_round_trip_keeps_winding() -> None:
    vertices, faces = _tetrahedron_mm()
    outward = _normals(vertices, faces)
    centroid = vertices.mean(axis=0)
    assert (np.einsum("ij,ij->i", outward, vertices[faces[:, 0]] - centroid) > 0).all()
    msg = ma.mesh_to_marker(vertices, faces, STAMP, "xray_source", ns="graft", marker_id=3)
    assert msg.type == Marker.TRIANGLE_LIST and msg.action == Marker.ADD
    assert (msg.ns, msg.id, msg.header.frame_id) == ("graft", 3, "xray_source")
    assert _stamp_equal(msg.header)
    assert (msg.scale.x, msg.scale.y, msg.scale.z) == (1.0, 1.0, 1.0)
    assert msg.color.a > 0 and msg.pose.orientation.w == 1.0
    assert len(msg.points) == 12
    assert msg.points[1].y == vertices[2, 1] / 1000.0  # metres, face order kept
    back_vertices, back_faces = ma.marker_to_triangles(_cdr_round_trip(msg))
    assert back_vertices.shape == (12, 3)
    np.testing.assert_array_equal(back_faces, np.arange(12).reshape(4, 3))
    np.testing.assert_allclose(back_vertices, vertices[faces].reshape(-1, 3), rtol=1e-15)
    np.testing.assert_allclose(_normals(back_vertices, back_faces), outward, atol=1e-12)
    red = ma.mesh_to_marker(vertices, faces, STAMP, color=(1.0, 0.0, 0.0, 0.5))
    assert (red.color.r, red.color.g, red.color.a) == (1.0, 0.0, 0.5)


def test_marker_pose_and_scale_are_applied_on_read() -> None:
    msg = ma.mesh_to_marker(*_tetrahedron_mm(), STAMP)
    msg.scale.x = 2.0
    msg.pose.position.z = 0.5  # m
    msg.pose.orientation.z, msg.pose.orientation.w = np.sin(np.pi / 4), np.cos(np.pi / 4)
    vertices, _ = ma.marker_to_triangles(msg)
    p = msg.points[1]
    expected = np.array([-p.y, 2.0 * p.x, p.z + 0.5]) * 1000.0
    np.testing.assert_allclose(vertices[1], expected, atol=1e-12)


def test_bad_markers_and_meshes() -> None:
    msg = ma.mesh_to_marker(*_tetrahedron_mm(), STAMP)
    seven = _cdr_round_trip(msg)
    seven.points = list(msg.points[:7])
    with pytest.raises(ma.MeshConversionError, match="points: 7 points is not a multiple of 3"):
        ma.marker_to_triangles(seven)
    strip = _cdr_round_trip(msg)
    strip.type = Marker.LINE_STRIP
    with pytest.raises(ma.MeshConversionError, match="type: 4 is not TRIANGLE_LIST"):
        ma.marker_to_triangles(strip)
    vertices, faces = _tetrahedron_mm()
    with pytest.raises(ma.MeshConversionError, match="alpha"):
        ma.mesh_to_marker(vertices, faces, STAMP, color=(1.0, 1.0, 1.0, 0.0))
    with pytest.raises(ma.MeshConversionError, match=r"indices must lie in \[0, 3\]"):
        ma.mesh_to_marker(vertices, faces + 1, STAMP)
    with pytest.raises(ma.MeshConversionError, match="integer"):
        ma.mesh_to_marker(vertices, faces.astype(float), STAMP)


def test_shape_msgs_mesh_round_trip() -> None:
    vertices, faces = _tetrahedron_mm()
    msg = ma.mesh_to_shape_msg(vertices, faces)
    assert isinstance(msg, Mesh) and len(msg.vertices) == 4 and len(msg.triangles) == 4
    assert msg.vertices[3].z == vertices[3, 2] / 1000.0
    back_vertices, back_faces = ma.shape_msg_to_mesh(_cdr_round_trip(msg))
    np.testing.assert_allclose(back_vertices, vertices, rtol=1e-15)
    np.testing.assert_array_equal(back_faces, faces)


# --------------------------------------------------------------------------- path


def test_path_along_y_has_a_90_degree_yaw() -> None:
    points = np.array([[0.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 12.0, 0.0]])
    msg = ma.polyline_to_path(points, STAMP, "xray_source")
    assert isinstance(msg, Path) and len(msg.poses) == 3
    h = np.sqrt(0.5)
    for pose in msg.poses:
        o = pose.pose.orientation
        np.testing.assert_allclose([o.x, o.y, o.z, o.w], [0.0, 0.0, h, h], atol=1e-15)
    # Every pose has its own header (and stamp) object with the path's values.
    headers = [pose.header for pose in msg.poses]
    assert len({id(h) for h in headers} | {id(msg.header)}) == 4
    assert len({id(h.stamp) for h in headers} | {id(msg.header.stamp)}) == 4
    assert all(h.frame_id == "xray_source" and _stamp_equal(h) for h in [msg.header, *headers])
    back = ma.path_to_polyline(_cdr_round_trip(msg))
    np.testing.assert_allclose(back, points, rtol=1e-15)


def test_path_orientation_follows_forward_differences() -> None:
    rng = np.random.default_rng(8)
    points = np.cumsum(rng.normal(size=(30, 3)), axis=0) * 10.0
    points[10] = points[9]  # a repeated point reuses the previous tangent
    msg = ma.polyline_to_path(points, STAMP)
    q = np.array(
        [
            [p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
            for p in msg.poses
        ]
    )
    x_axes = ma.quaternion_to_rotation(q)[:, :, 0]
    steps = np.diff(points, axis=0)
    expected = np.concatenate([steps, steps[-1:]])
    expected[9] = steps[8]
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(x_axes, expected, atol=1e-12)
    # Minimal rotation: no roll about the tangent beyond what x -> d needs (q_x = 0).
    np.testing.assert_allclose(q[:, 0], 0.0, atol=1e-15)
    # Backward along x is the half turn about z.
    back = (
        ma.polyline_to_path(np.array([[5.0, 0, 0], [0.0, 0, 0]]), STAMP).poses[0].pose.orientation
    )
    assert [back.x, back.y, back.z, back.w] == [0.0, 0.0, 1.0, 0.0]


def test_single_point_and_empty_paths() -> None:
    one = ma.polyline_to_path(np.array([[1.0, 2.0, 3.0]]), STAMP)
    o = one.poses[0].pose.orientation
    assert [o.x, o.y, o.z, o.w] == [0.0, 0.0, 0.0, 1.0]
    assert one.poses[0].pose.position.z == 0.003
    empty = ma.polyline_to_path(np.zeros((0, 3)), STAMP, ma.CARM_ISOCENTER_FRAME)
    assert len(empty.poses) == 0
    assert empty.header.frame_id == "carm_isocenter" and _stamp_equal(empty.header)
    assert ma.path_to_polyline(_cdr_round_trip(empty)).shape == (0, 3)
    with pytest.raises(ma.PathConversionError, match=r"points_mm\[1\]"):
        ma.polyline_to_path(np.array([[0.0, 0, 0], [np.nan, 0, 0]]), STAMP)
    with pytest.raises(ma.PathConversionError, match=r"\(K, 3\)"):
        ma.polyline_to_path(np.zeros((4, 2)), STAMP)


# --------------------------------------------------------------------------- diagnostics


def test_diagnostics_content() -> None:
    status = ma.diagnostic_status(
        "stent_instantiation: pose",
        "carm_1",
        "warn",
        "2 of 5 segments failed",
        {
            "segments_ok": np.int64(3),
            "rms_px": 0.123456789,
            "latency_ms": 12.0,
            "ratio": float("nan"),
            "ambiguous": True,
            "status": SegmentStatus.AMBIGUOUS,
            "t_mm": np.array([1.5, -2.25, 300.0]),
            "note": "ok",
            "missing": None,
        },
    )
    assert isinstance(status, DiagnosticStatus) and status.level == DiagnosticStatus.WARN
    assert ma.status_level(status) is ma.DiagnosticLevel.WARN
    assert (status.name, status.hardware_id, status.message) == (
        "stent_instantiation: pose",
        "carm_1",
        "2 of 5 segments failed",
    )
    assert ma.status_values(status) == {
        "segments_ok": "3",
        "rms_px": "0.123457",
        "latency_ms": "12",
        "ratio": "nan",
        "ambiguous": "True",
        "status": "ambiguous",
        "t_mm": "[1.5, -2.25, 300]",
        "note": "ok",
        "missing": "None",
    }
    assert [kv.key for kv in status.values][:2] == ["segments_ok", "rms_px"]  # order kept
    levels = [ma.DiagnosticLevel.OK, 2, "STALE", b"\x01"]
    statuses = [ma.diagnostic_status("n", "", lv, "") for lv in levels]
    assert [s.level for s in statuses] == [b"\x00", b"\x02", b"\x03", b"\x01"]
    array = ma.diagnostic_array(STAMP, [status, *statuses])
    assert isinstance(array, DiagnosticArray) and len(array.status) == 5
    assert _stamp_equal(array.header) and array.header.frame_id == ""
    assert ma.status_values(_cdr_round_trip(array).status[0])["rms_px"] == "0.123457"
    with pytest.raises(ma.DiagnosticsConversionError, match="level: 'fatal'"):
        ma.diagnostic_status("n", "", "fatal", "")
    with pytest.raises(ma.DiagnosticsConversionError, match="level: 4"):
        ma.diagnostic_status("n", "", 4, "")
    with pytest.raises(ma.DiagnosticsConversionError, match="key 3"):
        ma.diagnostic_status("n", "", "OK", "", {3: 1})  # type: ignore[dict-item]


@pytest.mark.parametrize(
    "frame_id, ns", [("xray_source", "stent_graft"), ("a", "bc"), ("", "x" * 7)]
)
def test_serialised_mesh_marker_equals_the_message_path(frame_id: str, ns: str) -> None:
    """The NumPy-spliced CDR bytes deserialise to exactly the Marker of mesh_to_marker,
    whatever the string lengths before the points (they move the alignment)."""
    rng = np.random.default_rng(3)
    vertices = rng.normal(0, 50, (40, 3))
    faces = rng.integers(0, 40, (25, 3))
    data = ma.mesh_to_marker_bytes(vertices, faces, (12, 345), frame_id, ns=ns, marker_id=7)
    assert isinstance(data, bytes)
    fast = deserialize_message(data, Marker)
    slow = ma.mesh_to_marker(vertices, faces, (12, 345), frame_id, ns=ns, marker_id=7)
    # Compared after the wire (the colour is float32 there).
    assert fast == deserialize_message(serialize_message(slow), Marker)
    assert len(fast.points) == 75
    with pytest.raises(ma.MeshConversionError):
        ma.mesh_to_marker_bytes(vertices, faces + 100, (0, 0))


# --------------------------------------------------------------------------- frames


def test_frame_map_to_the_isocenter_and_back_keeps_nan_poses() -> None:
    carm = load_carm(resolve_carm(DEFAULT_CARM)).with_angles(30.0, -15.0)
    R_ci, _ = carm.camera_from_isocenter()
    iso = ma.FrameMap.for_frame(ma.CARM_ISOCENTER_FRAME, carm)
    rng = np.random.default_rng(1)
    p_iso = rng.normal(0, 50, (6, 3))
    np.testing.assert_allclose(iso.points(carm.isocenter_to_camera(p_iso)), p_iso, atol=1e-9)
    d = rng.normal(size=(4, 3))
    np.testing.assert_allclose(iso.points(d @ R_ci.T, direction=True), d, atol=1e-12)
    # Poses: a point moved by a camera-frame pose, then mapped, is the point moved by the
    # mapped pose; back to the camera frame is the identity; a NaN pose stays NaN.
    R = Rotation.random(3, random_state=2).as_matrix()
    t = rng.normal(0, 50, (3, 3)) + [0, 0, 800]
    R[1], t[1] = np.nan, np.nan
    R_i, t_i = iso.poses(R, t)
    p = rng.normal(0, 10, 3)
    for k in (0, 2):
        np.testing.assert_allclose(R_i[k] @ p + t_i[k], iso.points((R[k] @ p + t[k])[None])[0])
    R_c, t_c = iso.poses_to_source(R_i, t_i)
    np.testing.assert_allclose(R_c[[0, 2]], R[[0, 2]], atol=1e-12)
    np.testing.assert_allclose(t_c[[0, 2]], t[[0, 2]], atol=1e-9)
    assert np.isnan(R_i[1]).all() and np.isnan(t_c[1]).all()
    # The X-ray source frame is the identity: the arrays come back as given.
    src = ma.FrameMap.for_frame(ma.XRAY_SOURCE_FRAME, carm)
    assert src.is_identity and not iso.is_identity
    assert src.poses(R, t)[0] is R and src.poses_to_source(R, t)[1] is t
    assert src.points(t) is t
    with pytest.raises(ValueError, match="map"):
        ma.FrameMap.for_frame("map", carm)


# --------------------------------------------------------------------------- RViz-safe outputs


def test_omitted_failed_segments_leave_no_nan_and_map_back_by_pose_index() -> None:
    R, t = _random_poses(5, seed=8)
    R[1] = np.nan  # the core's failed pose
    valid = np.array([True, True, True, False, True])
    msg = ma.poses_to_msg(R, t, STAMP, valid=valid, failed="omit")
    assert len(msg.poses) == 3
    flat = [(p.position.x, p.position.z, p.orientation.x, p.orientation.w) for p in msg.poses]
    assert np.isfinite(np.asarray(flat)).all()
    index = ma.pose_indices(valid & np.isfinite(R).all(axis=(1, 2)), "omit")
    np.testing.assert_array_equal(index, [0, -1, 1, -1, 2])
    np.testing.assert_array_equal(ma.pose_indices(valid, "nan"), np.arange(5))
    back = ma.msg_to_poses(_cdr_round_trip(msg), pose_index=index)
    np.testing.assert_array_equal(back.valid, [True, False, True, False, True])
    np.testing.assert_allclose(back.R[[0, 2, 4]], R[[0, 2, 4]], atol=1e-12)
    np.testing.assert_allclose(back.t_mm[[0, 2, 4]], t[[0, 2, 4]], rtol=1e-15)
    assert np.isnan(back.t_mm[[1, 3]]).all()
    # Read without the map, the three entries are just three poses.
    assert ma.msg_to_poses(msg).valid.tolist() == [True, True, True]
    with pytest.raises(ma.PoseConversionError, match=r"pose_index\[4\]: 3 is outside"):
        ma.msg_to_poses(msg, pose_index=[0, -1, 1, -1, 3])
    with pytest.raises(ma.PoseConversionError, match="used twice"):
        ma.msg_to_poses(msg, pose_index=[0, 0, 1, -1, 2])
    with pytest.raises(ma.PoseConversionError, match="failed"):
        ma.pose_indices(valid, "skip")  # type: ignore[arg-type]


def test_marker_arrays_start_with_delete_all() -> None:
    from stent_instantiation.shape.targets import Target

    line = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 10.0], [0.0, 0.0, 20.0]])
    target = Target("renal_left", "fenestration", line[-1], np.array([1.0, 0, 0]), line)
    arrays = [
        ma.targets_to_marker_array([target], line, STAMP, "cath1_xray"),
        ma.polylines_to_marker_array([line, line + 1.0], STAMP, "cath1_xray"),
    ]
    for array in arrays:
        first = array.markers[0]
        assert first.action == Marker.DELETEALL and first.ns == "" and first.id == 0
        assert first.header.frame_id == "cath1_xray" and _stamp_equal(first.header)
        assert all(m.action == Marker.ADD for m in array.markers[1:])
        _cdr_round_trip(array)
    assert len(arrays[0].markers) == 1 + 1 + 3 and len(arrays[1].markers) == 3
    plain = ma.polylines_to_marker_array([line], STAMP, delete_all=False)
    assert [m.action for m in plain.markers] == [Marker.ADD]


@pytest.mark.parametrize("n_faces", [0, 1, 2, 7])
def test_serialised_shape_mesh_equals_the_message(n_faces: int) -> None:
    """The NumPy CDR of shape_msgs/Mesh deserialises to mesh_to_shape_msg's message, for an
    odd and an even triangle count (the padding before the float64 vertices)."""
    rng = np.random.default_rng(n_faces)
    vertices = rng.normal(0, 50, (9, 3))
    faces = rng.integers(0, 9, (n_faces, 3))
    fast = deserialize_message(ma.mesh_to_shape_msg_bytes(vertices, faces), Mesh)
    assert fast == _cdr_round_trip(ma.mesh_to_shape_msg(vertices, faces))
    back_vertices, back_faces = ma.shape_msg_to_mesh(fast)
    np.testing.assert_allclose(back_vertices, vertices, rtol=1e-15)
    np.testing.assert_array_equal(back_faces, faces.reshape(-1, 3))
    with pytest.raises(ma.MeshConversionError, match="faces"):
        ma.mesh_to_shape_msg_bytes(vertices, faces + 100 if n_faces else [[0, 1, 99]])


def test_frame_map_with_configured_frame_ids() -> None:
    carm = load_carm(resolve_carm(DEFAULT_CARM)).with_angles(20.0, 10.0)
    m = ma.FrameMap.for_frame("patient", carm, source_frame="cath1_xray", isocenter_frame="patient")
    assert m.frame_id == "patient" and not m.is_identity
    ref = ma.FrameMap.isocenter(carm)
    p = np.array([[1.0, 2.0, 800.0]])
    np.testing.assert_array_equal(m.points(p), ref.points(p))
    src = ma.FrameMap.for_frame("cath1_xray", carm, source_frame="cath1_xray")
    assert src.is_identity and src.frame_id == "cath1_xray"
    with pytest.raises(ValueError, match="'xray_source'"):
        ma.FrameMap.for_frame("xray_source", carm, source_frame="cath1_xray")
