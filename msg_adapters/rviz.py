"""RViz ``visualization_msgs/MarkerArray`` of the robot targets and the stent wires.

Every MarkerArray built here starts with a ``DELETEALL`` marker (empty namespace, id 0:
RViz removes every marker it drew from that topic, then adds the ones that follow, in the
same message, so nothing flickers). That is sent always, not only when the set of
markers changes: stale markers can never stay (a new design with other holes, fewer
stent wires, a hole set change), a late joiner of the transient-local topic gets a clean
set, and the node keeps no state to decide it. Then ``targets_to_marker_array`` draws, in
namespace

- ``centerline``: the centreline (LINE_STRIP, id 0);
- ``target_paths``: one LINE_STRIP per target path, id = target index;
- ``target_centers``: one SPHERE per fenestration/scallop centre, id = target index;
- ``target_normals``: one ARROW per outward normal (10 mm), id = target index;

and ``polylines_to_marker_array`` one LINE_STRIP per polyline (stent wires). Every
marker has the given stamp and frame, scale and a visible colour; ids are stable from
frame to frame (RViz replaces markers in place). Points are in metres.

``targets_to_marker_array_bytes`` and ``polylines_to_marker_array_bytes`` give the CDR
bytes of the same messages without a ``Point`` per point (:mod:`msg_adapters.cdr_template`):
the array is built once per layout (frame id, number of targets or polylines, namespace,
width) by the same code with sentinel stamps and points, serialised, and each call writes
the stamp and the points where the sentinels were. An empty polyline (a zero-length
points sequence changes the alignment of what follows) falls back to rclpy.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from geometry_msgs.msg import Point, Vector3
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.cdr_template import (
    FIXED,
    POINT_SENTINEL,
    SEQUENCE,
    SplicedTemplate,
    TemplateCache,
    TemplateError,
    sentinel_stamp,
    serialize,
    stamp_bytes,
)
from msg_adapters.errors import MeshConversionError
from msg_adapters.frames import XRAY_SOURCE_FRAME
from msg_adapters.header import StampLike, make_header, make_stamp
from msg_adapters.units import mm_to_m
from stent_instantiation.shape.targets import Target

#: Length of the drawn normals (mm).
NORMAL_LENGTH_MM = 10.0
_COLORS = {
    "centerline": (0.2, 0.6, 1.0, 1.0),
    "target_paths": (1.0, 0.6, 0.1, 1.0),
    "target_centers": (1.0, 0.2, 0.2, 1.0),
    "target_normals": (1.0, 1.0, 0.2, 1.0),
    "stent_wires": (0.8, 0.8, 0.8, 1.0),
}


def _metres(points_mm: np.ndarray, what: str) -> np.ndarray:
    """Checked finite ``(K, 3)`` points (mm) in metres."""
    p = np.asarray(points_mm, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise MeshConversionError(f"{what}: expected finite (K, 3) points, got shape {p.shape}")
    return mm_to_m(p)


def _point_list(points_m: np.ndarray) -> list[Point]:
    return [Point(x=x, y=y, z=z) for x, y, z in points_m.tolist()]


def _marker(
    stamp: StampLike, frame_id: str, ns: str, marker_id: int, kind: int, width_m: float
) -> Marker:
    r, g, b, a = _COLORS.get(ns, (1.0, 1.0, 1.0, 1.0))
    m = Marker(header=make_header(stamp, frame_id), ns=ns, id=marker_id, type=kind)
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale = Vector3(x=width_m, y=width_m, z=width_m)
    m.color = ColorRGBA(r=r, g=g, b=b, a=a)
    return m


def delete_all_marker(stamp: StampLike, frame_id: str = XRAY_SOURCE_FRAME) -> Marker:
    """A ``DELETEALL`` marker (empty namespace: every marker of the topic), id 0."""
    m = Marker(header=make_header(stamp, frame_id), ns="", id=0, type=Marker.CUBE)
    m.action = Marker.DELETEALL
    m.pose.orientation.w = 1.0
    return m


def _array(stamp: StampLike, frame_id: str, delete_all: bool) -> MarkerArray:
    out = MarkerArray()
    if delete_all:
        out.markers.append(delete_all_marker(stamp, frame_id))
    return out


def _targets_m(
    targets: Sequence[Target], centerline_mm: np.ndarray
) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """The checked centreline, paths, centres ``(1, 3)`` and normal arrows ``(2, 3)``, m."""
    line = _metres(centerline_mm, "centerline_mm")
    paths, centres, arrows = [], [], []
    for k, target in enumerate(targets):
        paths.append(_metres(target.path_mm, f"targets[{k}].path_mm"))
        centres.append(mm_to_m(np.asarray(target.center_mm, float))[None])
        tip = np.asarray(target.center_mm, float) + NORMAL_LENGTH_MM * np.asarray(target.normal)
        arrows.append(_metres(np.array([target.center_mm, tip]), f"targets[{k}].normal"))
    return line, paths, centres, arrows


def _targets_msg(
    stamp: StampLike,
    frame_id: str,
    delete_all: bool,
    line_m: np.ndarray,
    paths_m: Sequence[np.ndarray],
    centres_m: Sequence[np.ndarray],
    arrows_m: Sequence[np.ndarray],
) -> MarkerArray:
    """The targets' MarkerArray from points in metres (:func:`targets_to_marker_array`)."""
    out = _array(stamp, frame_id, delete_all)
    line = _marker(stamp, frame_id, "centerline", 0, Marker.LINE_STRIP, 0.0008)
    line.points = _point_list(line_m)
    out.markers.append(line)
    for k, (path_m, centre_m, arrow_m) in enumerate(zip(paths_m, centres_m, arrows_m, strict=True)):
        path = _marker(stamp, frame_id, "target_paths", k, Marker.LINE_STRIP, 0.0006)
        path.points = _point_list(path_m)
        out.markers.append(path)
        centre = _marker(stamp, frame_id, "target_centers", k, Marker.SPHERE, 0.002)
        cx, cy, cz = centre_m[0].tolist()
        centre.pose.position = Point(x=cx, y=cy, z=cz)
        out.markers.append(centre)
        arrow = _marker(stamp, frame_id, "target_normals", k, Marker.ARROW, 0.0)
        arrow.scale = Vector3(x=0.0006, y=0.0012, z=0.0)  # shaft and head diameters
        arrow.points = _point_list(arrow_m)
        out.markers.append(arrow)
    return out


def targets_to_marker_array(
    targets: Sequence[Target],
    centerline_mm: np.ndarray,
    stamp: StampLike,
    frame_id: str = XRAY_SOURCE_FRAME,
    *,
    delete_all: bool = True,
) -> MarkerArray:
    """The targets and the centreline for RViz (module docstring).

    ``delete_all``: start with a ``DELETEALL`` marker (the default; module docstring).
    """
    make_stamp(stamp)  # a bad stamp is reported before bad points
    line, paths, centres, arrows = _targets_m(targets, centerline_mm)
    return _targets_msg(stamp, frame_id, delete_all, line, paths, centres, arrows)


def _polylines_msg(
    polylines_m: Sequence[np.ndarray],
    stamp: StampLike,
    frame_id: str,
    ns: str,
    width_mm: float,
    delete_all: bool,
) -> MarkerArray:
    out = _array(stamp, frame_id, delete_all)
    for k, poly_m in enumerate(polylines_m):
        m = _marker(stamp, frame_id, ns, k, Marker.LINE_STRIP, width_mm / 1000.0)
        m.points = _point_list(poly_m)
        out.markers.append(m)
    return out


def polylines_to_marker_array(
    polylines_mm: Sequence[np.ndarray],
    stamp: StampLike,
    frame_id: str = XRAY_SOURCE_FRAME,
    ns: str = "stent_wires",
    width_mm: float = 0.5,
    *,
    delete_all: bool = True,
) -> MarkerArray:
    """One LINE_STRIP per ``(K, 3)`` polyline (mm), ids 0.. in order, after a DELETEALL."""
    make_stamp(stamp)  # a bad stamp is reported before bad points
    polylines_m = [_metres(poly, f"{ns}[{k}]") for k, poly in enumerate(polylines_mm)]
    return _polylines_msg(polylines_m, stamp, frame_id, ns, width_mm, delete_all)


# ---------------------------------------------------------------------- serialised
def _with_sentinels(msg: MarkerArray) -> MarkerArray:
    for m in msg.markers:
        m.header.stamp = sentinel_stamp()
    return msg


def _sentinels(k: int) -> np.ndarray:
    return np.tile(np.array(POINT_SENTINEL), (k, 1))


def _targets_template(key: tuple[str, int, bool]) -> SplicedTemplate:
    frame_id, n, delete_all = key

    def build(k: int) -> MarkerArray:
        seq, one = _sentinels(k), _sentinels(1)
        msg = _targets_msg((0, 0), frame_id, delete_all, seq, [seq] * n, [one] * n, [seq] * n)
        return _with_sentinels(msg)

    slots = [(SEQUENCE, 1)] + [(SEQUENCE, 1), (FIXED, 1), (SEQUENCE, 1)] * n
    return SplicedTemplate(build, slots, stamps=int(delete_all) + 1 + 3 * n)


def _polylines_template(key: tuple[str, int, str, float, bool]) -> SplicedTemplate:
    frame_id, n, ns, width_mm, delete_all = key

    def build(k: int) -> MarkerArray:
        msg = _polylines_msg([_sentinels(k)] * n, (0, 0), frame_id, ns, width_mm, delete_all)
        return _with_sentinels(msg)

    return SplicedTemplate(build, [(SEQUENCE, 1)] * n, stamps=int(delete_all) + n)


_TARGET_TEMPLATES = TemplateCache(_targets_template)
_POLYLINE_TEMPLATES = TemplateCache(_polylines_template)


def targets_to_marker_array_bytes(
    targets: Sequence[Target],
    centerline_mm: np.ndarray,
    stamp: StampLike,
    frame_id: str = XRAY_SOURCE_FRAME,
    *,
    delete_all: bool = True,
) -> bytes:
    """The CDR bytes of :func:`targets_to_marker_array` (module docstring), for ``publish``.

    Deserialises to a message equal field by field to :func:`targets_to_marker_array`'s.

    Raises:
        MeshConversionError: as :func:`targets_to_marker_array`.
    """
    time = stamp_bytes(make_stamp(stamp))
    line, paths, centres, arrows = _targets_m(targets, centerline_mm)
    if isinstance(frame_id, str) and len(line) and all(len(p) for p in paths):
        try:
            tpl = _TARGET_TEMPLATES.get((frame_id, len(paths), bool(delete_all)))
        except TemplateError:  # not little-endian CDR: rclpy serialises
            tpl = None
        if tpl is not None:
            slots = [line]
            for path, centre, arrow in zip(paths, centres, arrows, strict=True):
                slots += [path, centre, arrow]
            return tpl.fill(time, slots)
    return serialize(_targets_msg(stamp, frame_id, delete_all, line, paths, centres, arrows))


def polylines_to_marker_array_bytes(
    polylines_mm: Sequence[np.ndarray],
    stamp: StampLike,
    frame_id: str = XRAY_SOURCE_FRAME,
    ns: str = "stent_wires",
    width_mm: float = 0.5,
    *,
    delete_all: bool = True,
) -> bytes:
    """The CDR bytes of :func:`polylines_to_marker_array` (module docstring).

    Raises:
        MeshConversionError: as :func:`polylines_to_marker_array`.
    """
    time = stamp_bytes(make_stamp(stamp))
    polylines_m = [_metres(poly, f"{ns}[{k}]") for k, poly in enumerate(polylines_mm)]
    if isinstance(frame_id, str) and isinstance(ns, str) and all(len(p) for p in polylines_m):
        key = (frame_id, len(polylines_m), ns, float(width_mm), bool(delete_all))
        try:
            tpl = _POLYLINE_TEMPLATES.get(key)
        except TemplateError:
            tpl = None
        if tpl is not None:
            return tpl.fill(time, polylines_m)
    return serialize(_polylines_msg(polylines_m, stamp, frame_id, ns, width_mm, delete_all))
