"""Targets for the catheter robot: fenestration and scallop centres, normals and paths.

As in the reference paper's Fig. 1d: a path along the centreline of the deployed graft,
and from that path's end one straight path toward the centre of each fenestration and
scallop. The centreline runs from the graft's distal end up to the height of the most
proximal target centre (the whole graft when it has no holes); every path is sampled
every 1 mm of arc length, both ends included.

Hole centres on the design surface: a fenestration's centre is its designed centre; a
scallop's is the centroid of its half-ellipse, ``4 b / (3 pi)`` below the proximal edge
(``b`` its depth), at its centre angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stent_instantiation.geometry.design import Design
from stent_instantiation.geometry.holes import EllipticHole

#: Path sampling step (mm).
PATH_STEP_MM = 1.0


@dataclass(frozen=True)
class Target:
    """One fenestration or scallop as a target for the robot (camera frame, mm).

    Attributes:
        name: hole name from the design.
        kind: ``"fenestration"`` or ``"scallop"``.
        center_mm: ``(3,)`` centre on the deployed graft surface.
        normal: ``(3,)`` unit outward surface normal there.
        path_mm: ``(K, 3)`` path from the centreline's end to the centre, every 1 mm.
    """

    name: str
    kind: str
    center_mm: np.ndarray
    normal: np.ndarray
    path_mm: np.ndarray


def hole_center_design(design: Design, hole: EllipticHole) -> tuple[float, float]:
    """``(height_mm, angle_rad)`` of a hole's centre on the design surface."""
    if hole.kind == "scallop":
        return hole.center_height_mm - 4.0 * hole.semi_height_mm / (3.0 * math.pi), (
            hole.center_angle_rad
        )
    return hole.center_height_mm, hole.center_angle_rad


def surface_point_and_normal(design: Design, z_mm: float, theta_rad: float) -> np.ndarray:
    """``(2, 3)``: the design surface point at (z, theta) and its outward unit normal.

    On a graft of radius ``r(z)`` the normal is ``(cos theta, sin theta, -dr/dz)``
    normalised (a taper tilts it).
    """
    r = float(design.graft_radius(z_mm))
    dz = 0.25
    slope = float(design.graft_radius(z_mm + dz) - design.graft_radius(z_mm - dz)) / (2 * dz)
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    normal = np.array([c, s, -slope])
    return np.array([[r * c, r * s, z_mm], normal / np.linalg.norm(normal)])


def resample_polyline(points: np.ndarray, step_mm: float = PATH_STEP_MM) -> np.ndarray:
    """Points every ``step_mm`` of arc length along a polyline ``(n, 3)``, ends included."""
    pts = np.asarray(points, dtype=float)
    if len(pts) < 2:
        return pts.copy()
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0.0:
        return pts[:1].copy()
    n = max(math.floor(total / step_mm + 1e-9), 1)
    q = np.arange(n + 1) * step_mm
    if total - q[-1] > 1e-9:
        q = np.append(q, total)
    q[-1] = total
    return np.column_stack([np.interp(q, s, pts[:, k]) for k in range(3)])


def straight_path(start: np.ndarray, end: np.ndarray, step_mm: float = PATH_STEP_MM) -> np.ndarray:
    """A straight path from ``start`` to ``end`` (mm), every ``step_mm``, ends included."""
    return resample_polyline(np.vstack([start, end]), step_mm)


def centerline_end_height(design: Design) -> float:
    """Design height (mm) where the centreline path ends: the most proximal target."""
    if not design.holes:
        return design.height_mm
    return max(hole_center_design(design, h)[0] for h in design.holes)
