"""The NumPy-written CDR bytes (``*_bytes`` adapters) against rclpy's serialisation.

Each fast form must deserialise to the message the object-building adapter gives (after
rclpy's own serialise/deserialise round trip, which rounds float32 colours), with the
same length as ``serialize_message`` of it: several sizes, empty paths, frame ids of
every length modulo 8 (CDR alignment) and a non-ASCII one. The Path bytes are also read
back by a small CDR reader written here from the CDR rules, independent of rclpy.
Padding bytes are not compared: rclpy leaves them unspecified.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message
from shape_msgs.msg import Mesh
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.cdr_template import (
    SEQUENCE,
    SplicedTemplate,
    TemplateError,
    sentinel_point,
    sentinel_stamp,
)
from msg_adapters.errors import MeshConversionError, PathConversionError
from msg_adapters.mesh import (
    MeshSerializer,
    mesh_to_marker,
    mesh_to_marker_bytes,
    mesh_to_shape_msg,
)
from msg_adapters.path import polyline_to_path, polyline_to_path_bytes, tangent_quaternions
from msg_adapters.rviz import (
    polylines_to_marker_array,
    polylines_to_marker_array_bytes,
    targets_to_marker_array,
    targets_to_marker_array_bytes,
)
from stent_instantiation.shape.targets import Target

FRAME_IDS = ["", "a", "ab", "abc", "abcd", "abcde", "xray_source", "carm_isocenter", "bögen"]
STAMP = (1_700_000_123, 456_789_012)


def round_trip(msg, kind):
    return deserialize_message(serialize_message(msg), kind)


def polyline(rng: np.random.Generator, k: int) -> np.ndarray:
    """A wiggly ``(k, 3)`` polyline (mm) with one repeated point when long enough."""
    p = np.cumsum(rng.normal(size=(k, 3)) * 3.0, axis=0) + [10.0, -20.0, 700.0]
    if k > 4:
        p[3] = p[2]
    return p


class CdrReader:
    """Little-endian CDR read by its rules: each primitive aligned to its size from byte 4."""

    def __init__(self, data: bytes) -> None:
        assert data[:4] == b"\x00\x01\x00\x00"
        self.data, self.pos = data, 4

    def _take(self, fmt: str, size: int):
        self.pos += (-(self.pos - 4)) % size
        (value,) = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += size
        return value

    def u32(self) -> int:
        return self._take("<I", 4)

    def i32(self) -> int:
        return self._take("<i", 4)

    def f64(self) -> float:
        return self._take("<d", 8)

    def string(self) -> str:
        n = self.u32()
        raw = self.data[self.pos : self.pos + n]
        self.pos += n
        assert raw[-1:] == b"\x00"
        return raw[:-1].decode()


def read_path(data: bytes) -> tuple[tuple[int, int], str, list[tuple], np.ndarray]:
    """``(stamp, frame_id, per-pose (stamp, frame_id), (K, 7) position + quaternion)``."""
    r = CdrReader(data)
    stamp, frame = (r.i32(), r.u32()), r.string()
    headers, values = [], []
    for _ in range(r.u32()):
        headers.append(((r.i32(), r.u32()), r.string()))
        values.append([r.f64() for _ in range(7)])
    assert r.pos == len(data)
    return stamp, frame, headers, np.array(values).reshape(-1, 7)


@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_path_bytes_equal_the_serialised_path(frame_id: str) -> None:
    rng = np.random.default_rng(len(frame_id))
    for k in (0, 1, 2, 3, 8, 114):
        points = polyline(rng, k)
        slow = polyline_to_path(points, STAMP, frame_id)
        fast = polyline_to_path_bytes(points, STAMP, frame_id)
        assert isinstance(fast, bytes)
        assert len(fast) == len(serialize_message(slow))
        assert deserialize_message(fast, Path) == slow
        # Independently of rclpy: the values are the mm -> m positions and the tangents.
        stamp, frame, headers, values = read_path(fast)
        assert stamp == STAMP and frame == frame_id
        assert headers == [(STAMP, frame_id)] * k
        np.testing.assert_array_equal(values[:, :3], points.reshape(-1, 3) / 1000.0)
        np.testing.assert_array_equal(values[:, 3:], tangent_quaternions(points))


def test_path_bytes_take_each_call_its_own_stamp_and_points() -> None:
    """The cached template is not changed by a call: alternate frames and stamps."""
    rng = np.random.default_rng(5)
    a, b = polyline(rng, 20), polyline(rng, 7)
    first = polyline_to_path_bytes(a, (1, 2), "f1")
    polyline_to_path_bytes(b, (3, 4), "f2")
    polyline_to_path_bytes(b, (5, 6), "f1")
    again = polyline_to_path_bytes(a, (1, 2), "f1")
    assert deserialize_message(again, Path) == polyline_to_path(a, (1, 2), "f1")
    assert deserialize_message(first, Path) == deserialize_message(again, Path)


def test_path_bytes_refuse_what_the_path_refuses() -> None:
    with pytest.raises(PathConversionError, match="expected shape"):
        polyline_to_path_bytes(np.zeros((4, 2)), STAMP)
    bad = np.zeros((3, 3))
    bad[1, 2] = np.nan
    with pytest.raises(PathConversionError, match=r"points_mm\[1\]"):
        polyline_to_path_bytes(bad, STAMP)
    with pytest.raises(ValueError):
        polyline_to_path_bytes(np.zeros((2, 3)), (0, 10**9))
    with pytest.raises(ValueError):
        polyline_to_path(np.zeros((2, 3)), (0, 10**9))


def targets(rng: np.random.Generator, n: int) -> list[Target]:
    out = []
    for k in range(n):
        normal = rng.normal(size=3)
        path = polyline(rng, int(rng.integers(1, 30)))
        out.append(
            Target(f"hole{k}", "fenestration", path[-1], normal / np.linalg.norm(normal), path)
        )
    return out


@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_marker_array_bytes_equal_the_serialised_arrays(frame_id: str) -> None:
    rng = np.random.default_rng(100 + len(frame_id))
    for n in (0, 1, 3):
        for delete_all in (True, False):
            tg, line = targets(rng, n), polyline(rng, int(rng.integers(1, 120)))
            slow = targets_to_marker_array(tg, line, STAMP, frame_id, delete_all=delete_all)
            fast = targets_to_marker_array_bytes(tg, line, STAMP, frame_id, delete_all=delete_all)
            assert len(fast) == len(serialize_message(slow))
            assert deserialize_message(fast, MarkerArray) == round_trip(slow, MarkerArray)
            wires = [polyline(rng, int(rng.integers(1, 95))) for _ in range(n + 2)]
            slow = polylines_to_marker_array(wires, STAMP, frame_id, delete_all=delete_all)
            fast = polylines_to_marker_array_bytes(wires, STAMP, frame_id, delete_all=delete_all)
            assert len(fast) == len(serialize_message(slow))
            assert deserialize_message(fast, MarkerArray) == round_trip(slow, MarkerArray)


def test_marker_array_bytes_with_an_empty_polyline_and_other_widths() -> None:
    """An empty LINE_STRIP (rclpy's fallback) and a namespace / width of their own."""
    rng = np.random.default_rng(8)
    wires = [polyline(rng, 5), np.zeros((0, 3)), polyline(rng, 9)]
    fast = polylines_to_marker_array_bytes(wires, STAMP, "w", "other", 1.5)
    slow = polylines_to_marker_array(wires, STAMP, "w", "other", 1.5)
    assert deserialize_message(fast, MarkerArray) == round_trip(slow, MarkerArray)
    got = deserialize_message(fast, MarkerArray)
    assert [len(m.points) for m in got.markers] == [0, 5, 0, 9]
    assert got.markers[1].scale.x == pytest.approx(0.0015)


def test_marker_array_bytes_refuse_bad_points() -> None:
    rng = np.random.default_rng(9)
    tg = targets(rng, 2)
    tg[1] = Target("x", "scallop", tg[1].center_mm, np.array([np.nan, 0, 1.0]), tg[1].path_mm)
    with pytest.raises(MeshConversionError, match=r"targets\[1\].normal"):
        targets_to_marker_array_bytes(tg, polyline(rng, 4), STAMP)
    with pytest.raises(MeshConversionError, match=r"stent_wires\[0\]"):
        polylines_to_marker_array_bytes([np.zeros((3, 2))], STAMP)


def graft_like(n_rings: int, n_around: int) -> tuple[np.ndarray, np.ndarray]:
    """A tube's vertices (mm) and CCW faces: ``2 n_around (n_rings - 1)`` faces."""
    theta = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    z = np.arange(n_rings) * 4.0
    v = np.stack(
        [
            12 * np.cos(theta)[None].repeat(n_rings, 0),
            12 * np.sin(theta)[None].repeat(n_rings, 0),
            z[:, None].repeat(n_around, 1),
        ],
        axis=-1,
    ).reshape(-1, 3)
    faces = []
    for i in range(n_rings - 1):
        for j in range(n_around):
            a, b = i * n_around + j, i * n_around + (j + 1) % n_around
            faces += [[a, b, b + n_around], [a, b + n_around, a + n_around]]
    return v + [3.0, -4.0, 650.0], np.array(faces, dtype=np.int64).reshape(-1, 3)


@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_mesh_serializer_equals_the_serialised_marker_and_mesh(frame_id: str) -> None:
    rng = np.random.default_rng(200 + len(frame_id))
    for n_rings, n_around in ((2, 3), (3, 5), (12, 60)):
        vertices, faces = graft_like(n_rings, n_around)
        faces = faces[: len(faces) - (len(faces) % 2 == 0)] if n_around == 5 else faces  # odd F
        writer = MeshSerializer(faces, ns="g", marker_id=3)
        for _ in range(2):  # the same writer, new vertices each frame
            moved = vertices + rng.normal(size=vertices.shape)
            slow = mesh_to_marker(moved, faces, STAMP, frame_id, ns="g", marker_id=3)
            fast = writer.marker_bytes(moved, STAMP, frame_id)
            assert len(fast) == len(serialize_message(slow))
            assert deserialize_message(fast, Marker) == round_trip(slow, Marker)
            shape = writer.shape_msg_bytes(moved)
            assert len(shape) == len(serialize_message(mesh_to_shape_msg(moved, faces)))
            assert deserialize_message(shape, Mesh) == mesh_to_shape_msg(moved, faces)
    once = mesh_to_marker_bytes(moved, faces, STAMP, frame_id, ns="g", marker_id=3)
    assert deserialize_message(once, Marker) == deserialize_message(fast, Marker)


def test_mesh_serializer_checks_the_faces_once_and_the_vertices_each_frame() -> None:
    vertices, faces = graft_like(3, 4)
    with pytest.raises(MeshConversionError, match="integer"):
        MeshSerializer(faces.astype(float))
    with pytest.raises(MeshConversionError, match="indices must lie"):
        MeshSerializer(faces - 1)
    with pytest.raises(MeshConversionError, match="alpha"):
        MeshSerializer(faces, color=(1.0, 1.0, 1.0, 0.0))
    writer = MeshSerializer(faces)
    with pytest.raises(MeshConversionError, match=r"indices must lie in \[0, 10\]"):
        writer.marker_bytes(vertices[:11], STAMP)
    with pytest.raises(MeshConversionError, match="non-finite"):
        writer.shape_msg_bytes(np.where(vertices == vertices[0], np.inf, vertices))
    empty = MeshSerializer(np.zeros((0, 3), dtype=int))
    got = deserialize_message(empty.marker_bytes(vertices, STAMP), Marker)
    assert got.type == Marker.TRIANGLE_LIST and len(got.points) == 0


def test_template_refuses_a_layout_it_was_not_told() -> None:
    """Sentinel counts must match the slots and stamps declared; no empty sequences."""

    def marker(k: int) -> Marker:
        m = Marker()
        m.header.stamp = sentinel_stamp()
        m.points = [sentinel_point() for _ in range(k)]
        return m

    with pytest.raises(TemplateError, match="stamps"):
        SplicedTemplate(marker, [(SEQUENCE, 1)], stamps=2)
    with pytest.raises(TemplateError):
        SplicedTemplate(marker, [(SEQUENCE, 1), (SEQUENCE, 1)], stamps=1)
    template = SplicedTemplate(marker, [(SEQUENCE, 1)], stamps=1)
    with pytest.raises(ValueError, match="empty"):
        template.fill(bytes(8), [np.zeros((0, 3))])
    data = template.fill(struct.pack("<iI", 7, 8), [np.arange(12.0).reshape(4, 3)])
    got = deserialize_message(data, Marker)
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (7, 8)
    assert [(p.x, p.y, p.z) for p in got.points] == [(0, 1, 2), (3, 4, 5), (6, 7, 8), (9, 10, 11)]
