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
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from geometry_msgs.msg import Point, Vector3
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.errors import MeshConversionError
from msg_adapters.frames import XRAY_SOURCE_FRAME
from msg_adapters.header import StampLike, make_header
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


def _points(points_mm: np.ndarray, what: str) -> list[Point]:
    p = np.asarray(points_mm, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise MeshConversionError(f"{what}: expected finite (K, 3) points, got shape {p.shape}")
    return [Point(x=x, y=y, z=z) for x, y, z in mm_to_m(p).tolist()]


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
    out = _array(stamp, frame_id, delete_all)
    line = _marker(stamp, frame_id, "centerline", 0, Marker.LINE_STRIP, 0.0008)
    line.points = _points(centerline_mm, "centerline_mm")
    out.markers.append(line)
    for k, target in enumerate(targets):
        path = _marker(stamp, frame_id, "target_paths", k, Marker.LINE_STRIP, 0.0006)
        path.points = _points(target.path_mm, f"targets[{k}].path_mm")
        out.markers.append(path)
        centre = _marker(stamp, frame_id, "target_centers", k, Marker.SPHERE, 0.002)
        cx, cy, cz = mm_to_m(np.asarray(target.center_mm, float)).tolist()
        centre.pose.position = Point(x=cx, y=cy, z=cz)
        out.markers.append(centre)
        arrow = _marker(stamp, frame_id, "target_normals", k, Marker.ARROW, 0.0)
        arrow.scale = Vector3(x=0.0006, y=0.0012, z=0.0)  # shaft and head diameters
        tip = np.asarray(target.center_mm, float) + NORMAL_LENGTH_MM * np.asarray(target.normal)
        arrow.points = _points(np.array([target.center_mm, tip]), f"targets[{k}].normal")
        out.markers.append(arrow)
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
    out = _array(stamp, frame_id, delete_all)
    for k, poly in enumerate(polylines_mm):
        m = _marker(stamp, frame_id, ns, k, Marker.LINE_STRIP, width_mm / 1000.0)
        m.points = _points(poly, f"{ns}[{k}]")
        out.markers.append(m)
    return out
