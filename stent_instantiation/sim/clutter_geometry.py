"""Where the clutter of one C-arm view goes: projection, keep-out test and random curves.

:class:`ViewGeometry` is the projection of one view in its X-ray source frame (mm; z
along the beam, the isocenter at ``z = source_to_isocenter_mm``) and the keep-out test
(no object within ``keep_out_mm``, at the isocenter's scale, of a stent marker);
:func:`random_curve` and :func:`entering_curve` make the smooth random centrelines of
wires, sheaths, leads and vessels (an anchor pixel on the image lifted to a depth).

May import: ``geometry.carm``, numpy and scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from stent_instantiation.geometry.carm import CArm

#: Margin beyond the image border within which curves are kept, px.
MARGIN_PX = 12.0
#: Attempts to place one object clear of the keep-out points before giving it up.
TRIES = 12


@dataclass(frozen=True, eq=False)
class ViewGeometry:
    """Projection of one C-arm view and the keep-out test of the clutter.

    Attributes:
        width, height: image size, px.
        f_px: ``(2,)`` focal lengths, px.
        pp_px: ``(2,)`` principal point, px.
        sod_mm: source to isocenter distance, mm.
        R_ci: ``(3, 3)`` rotation isocenter (patient LPS) -> X-ray source frame; its
            columns are the patient's x (left), y (posterior), z (head) axes.
        keep_uv: ``(k, 2)`` pixels no object may come near.
        keep_px: the keep-out radius at the isocenter's scale, px.
    """

    width: int
    height: int
    f_px: np.ndarray
    pp_px: np.ndarray
    sod_mm: float
    R_ci: np.ndarray
    keep_uv: np.ndarray
    keep_px: float

    @classmethod
    def of(cls, view: CArm, keep_out_uv: np.ndarray | None, keep_out_mm: float) -> ViewGeometry:
        """The geometry of ``view`` with keep-out pixels ``(k, 2)`` (None: none)."""
        keep = np.zeros((0, 2)) if keep_out_uv is None else np.asarray(keep_out_uv, float)
        if keep.ndim != 2 or keep.shape[1] != 2 or not np.all(np.isfinite(keep)):
            raise ValueError(f"keep_out_uv must be a finite (k, 2) array, got {keep.shape}")
        f = np.asarray(view.f_px, float)
        R, _ = view.camera_from_isocenter()
        sod = float(view.source_to_isocenter_mm)
        return cls(
            view.width,
            view.height,
            f,
            np.asarray(view.principal_point_px, float),
            sod,
            R,
            keep,
            float(keep_out_mm) * float(f.mean()) / sod,
        )

    def lift(self, uv: np.ndarray, z_mm: np.ndarray | float) -> np.ndarray:
        """``(n, 3)`` source-frame points at depth ``z_mm`` seen at pixels ``uv (n, 2)``."""
        uv = np.atleast_2d(np.asarray(uv, float))
        z = np.broadcast_to(np.asarray(z_mm, float), (uv.shape[0],))
        xy = (uv - self.pp_px) / self.f_px * z[:, None]
        return np.column_stack([xy, z])

    def project(self, points: np.ndarray) -> np.ndarray:
        """``(n, 2)`` pixels of source-frame points ``(n, 3)`` (z > 0)."""
        p = np.atleast_2d(points)
        return p[:, :2] / p[:, 2:3] * self.f_px + self.pp_px

    def px_per_mm(self, z_mm: np.ndarray | float) -> np.ndarray:
        """Image scale (px per mm, mean of both axes) at depth ``z_mm``."""
        return float(self.f_px.mean()) / np.asarray(z_mm, float)

    def inside(self, uv: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """``(n,)`` bool: pixel ``uv`` lies on the image grown by ``margin_px``."""
        u, v = uv[:, 0], uv[:, 1]
        m = margin_px
        return (
            (u >= -0.5 - m)
            & (u <= self.width - 0.5 + m)
            & (v >= -0.5 - m)
            & (v <= self.height - 0.5 + m)
        )

    def anchor(self, rng: np.random.Generator, border: float = 0.1) -> np.ndarray:
        """A random pixel ``(2,)`` at least ``border`` of the image size from its edges."""
        lo = border * np.array([self.width, self.height])
        return rng.uniform(lo, np.array([self.width, self.height]) - lo)

    def image_axis(self, patient_axis: int) -> np.ndarray:
        """``(2,)`` unit image direction of a patient axis (0 x, 1 y, 2 z) near the centre."""
        d = self.R_ci[:2, patient_axis]
        n = float(np.linalg.norm(d))
        return d / n if n > 1e-6 else np.array([0.0, 1.0])

    def clear(self, points: np.ndarray, radius_mm: float, closed: bool = False) -> bool:
        """No keep-out pixel within ``keep_px`` + the projected radius of a polyline.

        ``points``: ``(n, 3)`` source-frame vertices (one point: a blob of ``radius_mm``).
        """
        if self.keep_uv.shape[0] == 0:
            return True
        uv = self.project(points)
        rad = float(np.max(radius_mm * self.px_per_mm(points[:, 2])))
        if closed and uv.shape[0] > 2:
            uv = np.vstack([uv, uv[:1]])
        return bool(np.all(_point_polyline_distance(self.keep_uv, uv) >= self.keep_px + rad))

    def visible_runs(self, points: np.ndarray, min_points: int = 3) -> list[np.ndarray]:
        """The runs of a polyline ``(n, 3)`` whose vertices lie within the image margin."""
        ok = self.inside(self.project(points), MARGIN_PX)
        runs, start = [], None
        for i, flag in enumerate(np.append(ok, False)):
            if flag and start is None:
                start = i
            elif not flag and start is not None:
                if i - start >= min_points:
                    runs.append(points[start:i])
                start = None
        return runs


def _point_polyline_distance(q: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``(k,)`` distance (px) of points ``q (k, 2)`` to the polyline ``uv (n, 2)``."""
    if uv.shape[0] == 1:
        return np.linalg.norm(q - uv[0], axis=1)
    a, b = uv[:-1], uv[1:]
    ab = b - a
    den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    t = np.clip(np.einsum("kij,ij->ki", q[:, None, :] - a[None], ab) / den, 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(q[:, None, :] - nearest, axis=2).min(axis=1)


def smooth_noise(rng: np.random.Generator, n: int, corr_samples: float) -> np.ndarray:
    """``(n,)`` smooth random signal of about unit amplitude, correlated over ``corr_samples``."""
    corr = max(float(corr_samples), 1.0)
    knots = rng.standard_normal(int(n / corr) + 4)
    return CubicSpline(np.arange(knots.size), knots)(np.arange(n) / corr)


@dataclass(frozen=True)
class Arc:
    """A tight turn inserted in a random curve (a loop: ``turn_rad = 2π``; a J tip: π)."""

    start_mm: float
    radius_mm: float
    turn_rad: float
    sign: float = 1.0


def random_curve(
    rng: np.random.Generator,
    start: np.ndarray,
    heading: np.ndarray,
    length_mm: float,
    bend_per_mm: float,
    *,
    step_mm: float = 1.0,
    corr_mm: float = 30.0,
    depth_sd_mm: float = 10.0,
    arcs: tuple[Arc, ...] = (),
    lift_mm: float = 2.0,
) -> np.ndarray:
    """``(n, 3)`` smooth random curve (source frame, mm) from ``start`` along ``heading``.

    The heading (a ``(2,)`` image-plane direction) turns with a smooth random curvature
    of standard deviation ``bend_per_mm`` (1/mm, correlated over ``corr_mm``); each
    :class:`Arc` adds a constant curvature ``sign / radius`` over its turn, and a depth
    step of ``lift_mm`` across it so that a loop passes over itself. Depth drifts by
    ``depth_sd_mm``.
    """
    n = max(int(length_mm / step_mm), 2)
    s = np.arange(n) * step_mm
    kappa = bend_per_mm * smooth_noise(rng, n, corr_mm / step_mm)
    drift = depth_sd_mm * smooth_noise(rng, n, 3.0 * corr_mm / step_mm)
    z = start[2] + drift - drift[0]
    for arc in arcs:
        span = arc.radius_mm * arc.turn_rad
        inside = (s >= arc.start_mm) & (s < arc.start_mm + span)
        kappa = kappa + inside * arc.sign / arc.radius_mm
        ramp = np.clip((s - arc.start_mm) / max(span, 1e-9), 0.0, 1.0)
        z = z + lift_mm * ramp
    phi = math.atan2(heading[1], heading[0]) + np.concatenate([[0.0], np.cumsum(kappa[:-1])]) * (
        step_mm
    )
    x = start[0] + np.concatenate([[0.0], np.cumsum(np.cos(phi[:-1]))]) * step_mm
    y = start[1] + np.concatenate([[0.0], np.cumsum(np.sin(phi[:-1]))]) * step_mm
    return np.column_stack([x, y, z])


def rotate2(v: np.ndarray, angle: float) -> np.ndarray:
    """The ``(2,)`` vector ``v`` turned by ``angle`` (rad, counter-clockwise in (u, v))."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def random_heading(rng: np.random.Generator, geo: ViewGeometry, p_axial: float) -> np.ndarray:
    """A heading: along the patient's head-foot axis (± 25° sd) with ``p_axial``, else any."""
    if rng.random() < p_axial:
        d = geo.image_axis(2) * (1.0 if rng.random() < 0.5 else -1.0)
        return rotate2(d, rng.normal(0.0, math.radians(25.0)))
    a = rng.uniform(0.0, 2.0 * math.pi)
    return np.array([math.cos(a), math.sin(a)])


def entering_curve(
    rng: np.random.Generator,
    geo: ViewGeometry,
    z_mm: float,
    after_mm: float,
    bend_per_mm: float,
    p_axial: float,
    arcs: tuple[Arc, ...] = (),
    lift_mm: float = 2.0,
) -> np.ndarray:
    """A curve from beyond the image border, through near a random anchor, ``after_mm`` on.

    Its end (a tip) may lie on the image.
    """
    anchor = geo.lift(geo.anchor(rng), z_mm)[0]
    direction = random_heading(rng, geo, p_axial)
    before = math.hypot(geo.width, geo.height) / float(geo.px_per_mm(z_mm))
    start = anchor.copy()
    start[:2] -= direction * before
    return random_curve(
        rng, start, direction, before + after_mm, bend_per_mm, arcs=arcs, lift_mm=lift_mm
    )


def arc_length(points: np.ndarray) -> np.ndarray:
    """``(n,)`` cumulative arc length (mm) along a polyline ``(n, 3)``, 0 first."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def split_at(points: np.ndarray, s_cut: float) -> tuple[np.ndarray, np.ndarray]:
    """A polyline cut at arc length ``s_cut`` (both parts hold the cut point)."""
    s = arc_length(points)
    i = int(np.clip(np.searchsorted(s, s_cut), 1, len(s) - 1))
    t = (s_cut - s[i - 1]) / max(s[i] - s[i - 1], 1e-12)
    cut = points[i - 1] + t * (points[i] - points[i - 1])
    return np.vstack([points[:i], cut]), np.vstack([cut, points[i:]])


def slab_depth(rng: np.random.Generator, geo: ViewGeometry, half_mm: float) -> float:
    """A depth (z, mm) drawn uniformly within ``half_mm`` of the isocenter."""
    return geo.sod_mm + rng.uniform(-half_mm, half_mm)
