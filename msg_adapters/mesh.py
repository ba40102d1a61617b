"""Triangle meshes ↔ ``visualization_msgs/Marker`` (TRIANGLE_LIST) and ``shape_msgs/Mesh``.

Core meshes are ``vertices (V, 3)`` float64 in **mm** and ``faces (F, 3)`` integer vertex
indices, counter-clockwise seen from outside (the right-hand normal
``(b - a) × (c - a)`` points outward). Messages carry **metres**.

TRIANGLE_LIST marker (``/stent/graft_mesh``, RViz): ``points = vertices[faces]`` flattened
(3 points per face, in the face's own vertex order, so the winding and therefore the
normal direction are kept), ``scale = (1, 1, 1)``, identity pose, one colour for the mesh
(alpha must be > 0: RViz draws alpha 0 as invisible; default :data:`DEFAULT_MESH_COLOR`,
a visible grey), ``action = ADD``, ``lifetime = 0`` (forever). Reading applies the
marker's ``scale`` and ``pose`` (as RViz does) and returns unwelded triangles.

``shape_msgs/Mesh`` (``stent/graft_mesh_shape``, planners): ``vertices`` (metres) and
one ``MeshTriangle`` per face (shared vertices, no header, no colour): the same vertices
and faces as the Marker, whose ``points`` are ``vertices[faces]``.

Per-frame serialisation (``graft_mesh``: the faces never change, only the vertices do):
:class:`MeshSerializer` checks the faces once and keeps what does not change (the flat
triangle-list index ``faces.ravel()``, the shape_msgs triangle bytes, the Marker's
serialised template per frame id, :mod:`msg_adapters.cdr_template`); each frame it checks
the vertices and writes their bytes. :func:`mesh_to_marker_bytes` and
:func:`mesh_to_shape_msg_bytes` are the one-off forms.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from geometry_msgs.msg import Point, Vector3
from shape_msgs.msg import Mesh, MeshTriangle
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker

from msg_adapters.cdr_template import (
    SEQUENCE,
    SplicedTemplate,
    TemplateCache,
    TemplateError,
    sentinel_point,
    sentinel_stamp,
    serialize,
    stamp_bytes,
)
from msg_adapters.errors import MeshConversionError, PoseConversionError
from msg_adapters.frames import XRAY_SOURCE_FRAME
from msg_adapters.header import StampLike, make_header, make_stamp
from msg_adapters.poses import quaternion_to_rotation
from msg_adapters.units import m_to_mm, mm_to_m

DEFAULT_MESH_COLOR: tuple[float, float, float, float] = (0.75, 0.75, 0.78, 1.0)
"""Default RGBA of a mesh marker: an opaque light grey."""

DEFAULT_MESH_NS = "stent_graft"
"""Default marker namespace."""


def _check_vertices(vertices_mm: np.ndarray) -> np.ndarray:
    """Validated float64 ``(V, 3)`` vertices."""
    vertices = np.asarray(vertices_mm, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshConversionError(f"vertices_mm: expected shape (V, 3), got {vertices.shape}")
    if not np.all(np.isfinite(vertices)):
        raise MeshConversionError("vertices_mm: contains non-finite values")
    return vertices


def _index_range_error(n_vertices: int, low: int, high: int) -> MeshConversionError:
    return MeshConversionError(
        f"faces: indices must lie in [0, {n_vertices - 1}], got [{low}, {high}]"
    )


def _check_mesh(vertices_mm: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validated float64 ``(V, 3)`` vertices and int64 ``(F, 3)`` faces."""
    vertices = _check_vertices(vertices_mm)
    f = np.asarray(faces)
    if f.size == 0:
        f = f.reshape(0, 3).astype(np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise MeshConversionError(
            f"faces: expected an integer (F, 3) array, got {f.dtype} {f.shape}"
        )
    f = f.astype(np.int64)
    if f.size and (f.min() < 0 or f.max() >= len(vertices)):
        raise _index_range_error(len(vertices), int(f.min()), int(f.max()))
    return vertices, f


def _color(color: Sequence[float]) -> ColorRGBA:
    values = [float(c) for c in color]
    if len(values) != 4 or not all(math.isfinite(c) and 0.0 <= c <= 1.0 for c in values):
        raise MeshConversionError(f"color: expected (r, g, b, a) in [0, 1], got {tuple(color)}")
    if values[3] <= 0.0:
        raise MeshConversionError(f"color: alpha {values[3]} must be > 0 (0 is invisible)")
    return ColorRGBA(r=values[0], g=values[1], b=values[2], a=values[3])


def _points(points_m: np.ndarray) -> list[Point]:
    # check_fields=False: the values are Python floats from tolist(); skipping the per-field
    # type assertions makes building large meshes ~1.3x faster.
    return [Point(x=x, y=y, z=z, check_fields=False) for x, y, z in points_m.tolist()]


def mesh_to_marker(
    vertices_mm: np.ndarray,
    faces: np.ndarray,
    stamp: StampLike,
    frame_id: str = XRAY_SOURCE_FRAME,
    *,
    ns: str = DEFAULT_MESH_NS,
    marker_id: int = 0,
    color: Sequence[float] = DEFAULT_MESH_COLOR,
) -> Marker:
    """A ``visualization_msgs/Marker`` TRIANGLE_LIST of a mesh (module docstring).

    Args:
        vertices_mm: ``(V, 3)`` vertex positions, mm.
        faces: ``(F, 3)`` integer vertex indices, counter-clockwise from outside.
        stamp: header stamp (:data:`msg_adapters.header.StampLike`).
        frame_id: header frame id.
        ns: marker namespace.
        marker_id: marker id within ``ns``.
        color: ``(r, g, b, a)`` in ``[0, 1]``, ``a > 0``.

    Returns:
        The marker, ``3 F`` points in metres.

    Raises:
        MeshConversionError: bad shapes, non-finite vertices, face indices out of range,
            an invalid or invisible colour.
    """
    vertices, f = _check_mesh(vertices_mm, faces)
    if not isinstance(ns, str) or isinstance(marker_id, bool) or not isinstance(marker_id, int):
        raise MeshConversionError(f"ns/marker_id: expected str and int, got {ns!r}, {marker_id!r}")
    msg = Marker(
        header=make_header(stamp, frame_id),
        ns=ns,
        id=marker_id,
        type=Marker.TRIANGLE_LIST,
        action=Marker.ADD,
        scale=Vector3(x=1.0, y=1.0, z=1.0),
        color=_color(color),
        frame_locked=False,
    )
    msg.pose.orientation.w = 1.0
    msg.points = _points(mm_to_m(vertices[f].reshape(-1, 3)))
    return msg


class MeshSerializer:
    """CDR bytes of one mesh topology's Marker and ``shape_msgs/Mesh``, frame after frame.

    The faces are checked once here (integer ``(F, 3)``, non-negative, at most uint32);
    each call checks the vertices (``(V, 3)``, finite, ``V`` above every face index) and
    writes their bytes into the precomputed layout (module docstring). The bytes
    deserialise to messages equal field by field to :func:`mesh_to_marker` and
    :func:`mesh_to_shape_msg` of the same arrays (the same float64 values).

    Args:
        faces: ``(F, 3)`` integer vertex indices (kept: :attr:`faces`).
        ns, marker_id, color: the Marker's, as :func:`mesh_to_marker`.

    Raises:
        MeshConversionError: bad faces, ``ns`` / ``marker_id`` or colour.
    """

    def __init__(
        self,
        faces: np.ndarray,
        *,
        ns: str = DEFAULT_MESH_NS,
        marker_id: int = 0,
        color: Sequence[float] = DEFAULT_MESH_COLOR,
    ) -> None:
        self.faces = faces
        f = np.asarray(faces)
        if f.size == 0:
            f = f.reshape(0, 3).astype(np.int64)
        if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
            raise MeshConversionError(
                f"faces: expected an integer (F, 3) array, got {f.dtype} {f.shape}"
            )
        f = f.astype(np.int64)
        self._low = int(f.min()) if f.size else 0
        self._high = int(f.max()) if f.size else -1
        if self._low < 0:
            raise _index_range_error(self._high + 1, self._low, self._high)
        if not isinstance(ns, str) or isinstance(marker_id, bool) or not isinstance(marker_id, int):
            raise MeshConversionError(
                f"ns/marker_id: expected str and int, got {ns!r}, {marker_id!r}"
            )
        _color(color)
        self._ns, self._id, self._color = ns, marker_id, tuple(color)
        self._flat = np.ascontiguousarray(f.ravel(), dtype=np.intp)
        self._shape_head = None
        if self._high <= 2**32 - 1:
            self._shape_head = b"".join(
                (
                    b"\x00\x01\x00\x00",
                    len(f).to_bytes(4, "little"),
                    np.ascontiguousarray(f, dtype="<u4").tobytes(),
                )
            )
        self._pad = bytes(4) if len(f) % 2 else b""
        self._templates = TemplateCache(self._template, size=8)

    def _template(self, frame_id: str) -> SplicedTemplate:
        def build(k: int) -> Marker:
            msg = mesh_to_marker(
                np.zeros((3, 3)),
                np.array([[0, 1, 2]]),
                (0, 0),
                frame_id,
                ns=self._ns,
                marker_id=self._id,
                color=self._color,
            )
            msg.header.stamp = sentinel_stamp()
            msg.points = [sentinel_point() for _ in range(k)]
            return msg

        return SplicedTemplate(build, [(SEQUENCE, 1)], stamps=1)

    def _vertices(self, vertices_mm: np.ndarray) -> np.ndarray:
        vertices = _check_vertices(vertices_mm)
        if self._high >= len(vertices):
            raise _index_range_error(len(vertices), self._low, self._high)
        return vertices

    def marker_bytes(
        self, vertices_mm: np.ndarray, stamp: StampLike, frame_id: str = XRAY_SOURCE_FRAME
    ) -> bytes:
        """The serialised TRIANGLE_LIST ``Marker`` of :func:`mesh_to_marker`.

        Raises:
            MeshConversionError: bad vertices, a face index beyond them.
        """
        vertices = self._vertices(vertices_mm)
        time = stamp_bytes(make_stamp(stamp))
        tpl = None
        if len(self._flat) and isinstance(frame_id, str):
            try:
                tpl = self._templates.get(frame_id)
            except TemplateError:  # not little-endian CDR: rclpy serialises
                tpl = None
        if tpl is None:
            return serialize(
                mesh_to_marker(
                    vertices,
                    self._flat.reshape(-1, 3),
                    stamp,
                    frame_id,
                    ns=self._ns,
                    marker_id=self._id,
                    color=self._color,
                )
            )
        # Metres first, then the gather: the same divisions, V instead of 3 F of them.
        points = np.take(mm_to_m(vertices), self._flat, axis=0)
        return tpl.fill(time, [points])

    def shape_msg_bytes(self, vertices_mm: np.ndarray) -> bytes:
        """The serialised ``shape_msgs/Mesh`` of :func:`mesh_to_shape_msg` (module docstring).

        Little-endian CDR: the encapsulation header ``00 01 00 00``, the uint32 triangle
        count, ``3 F`` uint32 indices, the uint32 vertex count, padding to 8 bytes (4
        bytes when ``F`` is odd), then ``3 V`` float64 (metres).

        Raises:
            MeshConversionError: bad vertices, a face index beyond them or beyond uint32.
        """
        vertices = self._vertices(vertices_mm)
        if self._shape_head is None:
            raise MeshConversionError(f"faces: index {self._high} does not fit a uint32")
        points = np.ascontiguousarray(mm_to_m(vertices), dtype="<f8")
        parts = [self._shape_head, len(points).to_bytes(4, "little")]
        if len(points):
            parts.append(self._pad)  # the float64 array starts at a multiple of 8
        parts.append(points.tobytes())
        return b"".join(parts)


def mesh_to_marker_bytes(
    vertices_mm: np.ndarray,
    faces: np.ndarray,
    stamp: StampLike,
    frame_id: str = XRAY_SOURCE_FRAME,
    *,
    ns: str = DEFAULT_MESH_NS,
    marker_id: int = 0,
    color: Sequence[float] = DEFAULT_MESH_COLOR,
) -> bytes:
    """The serialised (CDR) ``Marker`` that :func:`mesh_to_marker` would give, made fast.

    Building one rclpy ``Point`` per vertex and serialising them costs ~6 µs per point
    (~60 ms for a 3,500-face graft); here a serialised template gets the points' bytes
    from NumPy (:class:`MeshSerializer`; keep one of those when the faces do not change).
    Publish the bytes with ``Publisher.publish(data)``.

    Raises:
        MeshConversionError: as :func:`mesh_to_marker`.
    """
    vertices, f = _check_mesh(vertices_mm, faces)
    serializer = MeshSerializer(f, ns=ns, marker_id=marker_id, color=color)
    return serializer.marker_bytes(vertices, stamp, frame_id)


def marker_to_triangles(msg: Marker) -> tuple[np.ndarray, np.ndarray]:
    """Unwelded triangles of a TRIANGLE_LIST ``Marker``, in mm.

    The marker's ``scale`` (per axis) and then its ``pose`` are applied to the points, as
    RViz draws them (identity for markers from :func:`mesh_to_marker`).

    Returns:
        ``vertices_mm (3 F, 3)`` (three per face, in the message's order) and
        ``faces (F, 3)`` int64 ``= arange(3 F).reshape(F, 3)``; the winding is kept.

    Raises:
        MeshConversionError: not a TRIANGLE_LIST, a point count not divisible by 3,
            non-finite points.
    """
    if msg.type != Marker.TRIANGLE_LIST:
        raise MeshConversionError(f"type: {msg.type} is not TRIANGLE_LIST ({Marker.TRIANGLE_LIST})")
    count = len(msg.points)
    if count % 3:
        raise MeshConversionError(
            f"points: {count} points is not a multiple of 3 (TRIANGLE_LIST needs 3 per face)"
        )
    points_m = np.array([(p.x, p.y, p.z) for p in msg.points], dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(points_m)):
        raise MeshConversionError("points: contain non-finite values")
    scale = np.array([msg.scale.x, msg.scale.y, msg.scale.z])
    o, p = msg.pose.orientation, msg.pose.position
    try:
        R = quaternion_to_rotation(np.array([o.x, o.y, o.z, o.w]))
    except PoseConversionError as exc:
        raise MeshConversionError(f"pose.orientation: {exc}") from None
    world_m = (points_m * scale) @ R.T + np.array([p.x, p.y, p.z])
    faces = np.arange(count, dtype=np.int64).reshape(-1, 3)
    return m_to_mm(world_m), faces


def mesh_to_shape_msg(vertices_mm: np.ndarray, faces: np.ndarray) -> Mesh:
    """A ``shape_msgs/Mesh`` (vertices in metres, one ``MeshTriangle`` per face).

    Raises:
        MeshConversionError: as :func:`mesh_to_marker`, or an index beyond uint32.
    """
    vertices, f = _check_mesh(vertices_mm, faces)
    if f.size and f.max() > 2**32 - 1:
        raise MeshConversionError(f"faces: index {int(f.max())} does not fit a uint32")
    msg = Mesh()
    msg.vertices = _points(mm_to_m(vertices))
    msg.triangles = [MeshTriangle(vertex_indices=tri) for tri in f.astype(np.uint32)]
    return msg


def mesh_to_shape_msg_bytes(vertices_mm: np.ndarray, faces: np.ndarray) -> bytes:
    """The serialised (CDR) ``shape_msgs/Mesh`` of :func:`mesh_to_shape_msg`, made by NumPy.

    The layout is :meth:`MeshSerializer.shape_msg_bytes`'s; no rclpy ``Point`` per vertex
    is built. It deserialises to exactly the message of :func:`mesh_to_shape_msg`. Publish
    it with ``Publisher.publish(data)``.

    Raises:
        MeshConversionError: as :func:`mesh_to_shape_msg`.
    """
    vertices, f = _check_mesh(vertices_mm, faces)
    if f.size and f.max() > 2**32 - 1:
        raise MeshConversionError(f"faces: index {int(f.max())} does not fit a uint32")
    return MeshSerializer(f).shape_msg_bytes(vertices)


def shape_msg_to_mesh(msg: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """``vertices_mm (V, 3)`` and ``faces (F, 3)`` int64 of a ``shape_msgs/Mesh``.

    Raises:
        MeshConversionError: a triangle index outside the vertex list, non-finite vertices.
    """
    vertices_m = np.array([(p.x, p.y, p.z) for p in msg.vertices], dtype=np.float64)
    faces = np.array([t.vertex_indices for t in msg.triangles], dtype=np.int64)
    vertices, f = _check_mesh(m_to_mm(vertices_m.reshape(-1, 3)), faces.reshape(-1, 3))
    return vertices, f
