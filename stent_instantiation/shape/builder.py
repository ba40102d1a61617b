"""Whole-graft shape from per-segment poses (reference paper §II-C).

Given each stent segment's pose (``p_cam = R p_segment + t``, from RPnP) and status,
:class:`ShapeBuilder` produces the deployed graft in the camera (X-ray source) frame:

1. **Failed segments** are interpolated from their neighbours (rotation by slerp,
   centre along the line joining theirs at the design's fraction; an end segment
   continues its neighbour straight) and flagged ``interpolated``.
2. **Continuity constraints on the circle centres** (§II-C1): marker drift and
   non-rigid segments shift RPnP positions, mostly along the viewing ray. The centres of
   the two circles bounding each graft gap should be joined along the gap's mean axis
   (no lateral shear across fabric), so the segment positions get the smallest
   corrections ``d_i``, cheap along the viewing ray (where RPnP is least certain) and
   dear across it, that remove the lateral mismatch:
   ``min sum_i d_i^T W_i d_i + lam sum_g |P_g (c_b + d_{g+1} - c_a - d_g)|^2`` with
   ``W_i = I - (1 - kappa) u_i u_i^T`` (``u_i`` the ray to segment i) and ``P_g`` the
   projector across the gap's mean axis. A linear least-squares problem; zero
   correction when the poses are exact.
3. **Graft-gap interpolation** (§II-C2, :mod:`stent_instantiation.shape.graft_gap`) for the
   circles between segments; segment circles, stents and markers move rigidly with their
   segment; the margins below the first and above the last segment with those segments.
4. **Targets** (:mod:`stent_instantiation.shape.targets`): hole centres, outward normals, the
   centreline and one path per hole.

The mesh is the design's reference mesh (1 mm x 1 deg graft, stents, markers) with its
vertices moved, so its topology and labels are those of
:func:`~stent_instantiation.geometry.mesh.build_mesh`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.design import Design
from stent_instantiation.geometry.mesh import MarkerSolid, StentGraftMesh, StentWire, build_mesh
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.shape.graft_gap import gap_frames_batch
from stent_instantiation.shape.targets import (
    Target,
    centerline_end_height,
    hole_center_design,
    resample_polyline,
    straight_path,
    surface_point_and_normal,
)
from stent_instantiation.stopwatch import Stopwatch


class ShapeError(StentInstantiationError):
    """The shape cannot be instantiated (e.g. no segment has a usable pose)."""


@dataclass(frozen=True)
class ShapeConfig:
    """Shape-stage options.

    Attributes:
        continuity: apply the continuity constraints on the circle centres.
        continuity_weight: ``lam``, weight of the lateral mismatch across a gap relative
            to moving a segment across the viewing ray (1/mm² both).
        depth_weight: ``kappa``, cost of moving a segment along its viewing ray relative
            to across it (RPnP depth is ~1/kappa^0.5 times less certain).
        ambiguous_weight: scale of ``W_i`` for ambiguous segments (they move more).
    """

    continuity: bool = True
    continuity_weight: float = 4.0
    depth_weight: float = 0.01
    ambiguous_weight: float = 0.2


@dataclass(frozen=True)
class SegmentPose:
    """A segment's pose in the camera frame after the shape stage.

    Attributes:
        index: segment index.
        R: ``(3, 3)`` rotation, segment frame -> camera frame.
        t: ``(3,)`` translation (mm): the segment centre in the camera frame.
        status: ok / ambiguous / failed / interpolated.
        correction_mm: ``(3,)`` continuity correction applied to ``t``.
        radial_scale: the segment's radial scale (1: as designed).
    """

    index: int
    R: np.ndarray
    t: np.ndarray
    status: SegmentStatus
    correction_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radial_scale: float = 1.0


@dataclass(frozen=True)
class Shape:
    """The instantiated graft (camera frame, mm).

    Attributes:
        segments: per-segment poses (continuity-corrected, failed ones interpolated).
        markers_mm: ``(n, m, 3)`` the design markers placed with their segment's pose.
        centerline_mm: ``(K, 3)`` centreline path, every 1 mm from the distal end.
        targets: one per fenestration and scallop.
        timings_ms: time of each step (``mesh`` once :attr:`mesh` has been read).
        mesh: the deployed mesh (graft with holes, stents, markers), placed when first
            read: a frame whose mesh is not published (the ``graft_mesh`` node sends one
            every ``mesh_period_s``) does not pay for moving its vertices.
    """

    segments: tuple[SegmentPose, ...]
    markers_mm: np.ndarray
    centerline_mm: np.ndarray
    targets: tuple[Target, ...]
    timings_ms: dict[str, float]
    place_mesh: Callable[[], StentGraftMesh] = field(repr=False, compare=False)

    @cached_property
    def mesh(self) -> StentGraftMesh:
        """The deployed mesh (placed on first access, then kept)."""
        watch = Stopwatch()
        mesh = self.place_mesh()
        watch.lap("mesh")
        self.timings_ms.update(watch.ms)
        return mesh


class ShapeBuilder:
    """Builds :class:`Shape` for one design; precomputes everything pose-independent.

    Args:
        design: the stent graft design.
        reference_mesh: its reference mesh (default: built at 1 mm x 1 deg).
        config: options.
    """

    def __init__(
        self,
        design: Design,
        reference_mesh: StentGraftMesh | None = None,
        config: ShapeConfig | None = None,
    ) -> None:
        self.design = design
        self.config = config or ShapeConfig()
        self.reference_mesh = reference_mesh or build_mesh(design)
        segs = design.segments
        self._centers_z = np.array([s.center_height_mm for s in segs])
        self._half = np.array([s.height_mm / 2.0 for s in segs])
        # The gap circles of every point map, evaluated together once per build.
        self._circles = _GapCircles()
        self._graft = _PointMap(design, self.reference_mesh.graft.vertices, self._circles)
        z_end = centerline_end_height(design)
        n_axis = int(np.ceil(z_end)) + 1
        axis = np.column_stack([np.zeros(n_axis), np.zeros(n_axis), np.linspace(0, z_end, n_axis)])
        self._axis = _PointMap(design, axis, self._circles)
        hole_pts = []
        for hole in design.holes:
            z, theta = hole_center_design(design, hole)
            hole_pts.append(surface_point_and_normal(design, z, theta))
        self._holes = np.array(hole_pts).reshape(-1, 2, 3)
        self._hole_map = (
            _PointMap(design, self._holes[:, 0], self._circles) if len(self._holes) else None
        )
        # Local points stored transposed (3, n): R @ P is a fast small-by-wide product,
        # much faster than the (n, 3) @ R.T of the same numbers.
        self._stent_local = [
            (
                np.ascontiguousarray((s.vertices - self._axis_offset(s.segment)).T),
                np.ascontiguousarray((s.path - self._axis_offset(s.segment)).T),
            )
            for s in self.reference_mesh.stents
        ]
        # Marker solids may have different vertex counts (shape-coded designs: a union of
        # boxes per shape), so their vertices are kept flat with the segment of each.
        markers = self.reference_mesh.markers
        local = [m.vertices - [0, 0, self._centers_z[m.segment]] for m in markers]
        ends = np.cumsum([len(v) for v in local]).tolist()
        self._marker_slices = [slice(a, b) for a, b in zip([0, *ends[:-1]], ends, strict=True)]
        self._marker_local = np.concatenate(local) if local else np.zeros((0, 3))
        self._marker_vseg = np.repeat([m.segment for m in markers], [len(v) for v in local]).astype(
            int
        )
        # Each vertex's marker centre (the mean of its solid's corners), for the scale shift.
        self._marker_centre = np.array(
            [m.center - [0, 0, self._centers_z[m.segment]] for m in markers]
        ).reshape(-1, 3)
        self._marker_seg = np.array([m.segment for m in markers], dtype=int)
        self._marker_vcentre = np.repeat(
            np.array([v.mean(axis=0) for v in local]).reshape(-1, 3),
            [len(v) for v in local],
            axis=0,
        )
        self._markers_design_local = np.stack(
            [design.segment_markers_local(i) for i in range(len(segs))]
        )

    def _axis_offset(self, segment: int) -> np.ndarray:
        return np.array([0.0, 0.0, self._centers_z[segment]])

    # ------------------------------------------------------------------ public
    def build(
        self,
        R: np.ndarray,
        t: np.ndarray,
        status: list[SegmentStatus] | tuple[SegmentStatus, ...],
        radial_scale: np.ndarray | None = None,
    ) -> Shape:
        """The shape from segment poses ``R (n, 3, 3)``, ``t (n, 3)`` (camera, mm).

        ``radial_scale`` ``(n,)``: each segment's radial scale
        (:mod:`stent_instantiation.pose.radial_scale`; None: 1, as designed). A segment's
        points are placed as ``R diag(s, s, 1) p + t``; a gap circle's radius scale is
        interpolated linearly between its two segments, like its centre. ``timings_ms``
        of the result: the steps ``interpolate`` (with the input checks),
        ``continuity`` and ``targets`` (``mesh`` is added when :attr:`Shape.mesh` is
        first read).

        Raises:
            ShapeError: wrong shapes, or no segment with a usable pose.
        """
        watch = Stopwatch()
        R, t, scale, status, usable = self._checked(R, t, status, radial_scale)
        n = len(status)
        R, t, status = self._interpolate_failed(R.copy(), t.copy(), status, usable)
        watch.lap("interpolate")

        correction = np.zeros((n, 3))
        if self.config.continuity and n > 1:
            correction = self._continuity(R, t, status, usable)
        t = t + correction
        watch.lap("continuity")

        frames = _Frames(self.design, R, t, scale)
        markers_mm = (
            np.einsum("nij,nmj->nmi", frames.RS, self._markers_design_local) + t[:, None, :]
        )
        centerline, targets = self._targets(frames)
        watch.lap("targets")
        segments = tuple(
            SegmentPose(i, R[i], t[i], status[i], correction[i], float(scale[i])) for i in range(n)
        )
        return Shape(
            segments, markers_mm, centerline, targets, watch.ms, lambda: self._placed_mesh(frames)
        )

    # ------------------------------------------------------------------ steps
    def _checked(
        self,
        R: np.ndarray,
        t: np.ndarray,
        status: list[SegmentStatus] | tuple[SegmentStatus, ...],
        radial_scale: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[SegmentStatus], np.ndarray]:
        """The inputs of :meth:`build` checked and converted.

        Returns ``R (n, 3, 3)``, ``t (n, 3)`` float, the radial scales ``(n,)`` (ones for
        None), the statuses as :class:`SegmentStatus` and ``usable (n,)`` bool (ok or
        ambiguous, with a finite pose).

        Raises:
            ShapeError: wrong shapes, a non-finite or non-positive radial scale, or no
                usable segment.
        """
        n = len(self.design.segments)
        R = np.asarray(R, dtype=float)
        t = np.asarray(t, dtype=float)
        if R.shape != (n, 3, 3) or t.shape != (n, 3) or len(status) != n:
            raise ShapeError(
                f"poses must be R ({n}, 3, 3), t ({n}, 3) and {n} statuses for design "
                f"{self.design.name!r}, got R {R.shape}, t {t.shape}, {len(status)} statuses"
            )
        scale = np.ones(n) if radial_scale is None else np.asarray(radial_scale, dtype=float)
        if scale.shape != (n,) or not np.all(np.isfinite(scale) & (scale > 0)):
            raise ShapeError(
                f"radial_scale must be {n} finite positive values for design "
                f"{self.design.name!r}, got {np.asarray(radial_scale).tolist()!r}"
            )
        status = [SegmentStatus(s) for s in status]
        usable = np.array([s in (SegmentStatus.OK, SegmentStatus.AMBIGUOUS) for s in status])
        usable &= np.all(np.isfinite(R), axis=(1, 2)) & np.all(np.isfinite(t), axis=1)
        if not usable.any():
            raise ShapeError("no stent segment has a usable pose: cannot instantiate the graft")
        return R, t, scale, status, usable

    def _placed_mesh(self, frames: _Frames) -> StentGraftMesh:
        """The reference mesh moved to the poses of ``frames``.

        The deployed mesh: graft through the gap circles; stents and marker boxes rigidly
        with their segment, box centres with its radial scale.
        """
        R, t, scale, RS = frames.R, frames.t, frames.scale, frames.RS
        graft_v = self._graft.apply(frames)
        stents = tuple(
            StentWire(
                s.segment,
                _rigid(RS[s.segment], t[s.segment], local_path),
                s.moved,
                _rigid(RS[s.segment], t[s.segment], local_v),
                s.faces,
            )
            for s, (local_v, local_path) in zip(
                self.reference_mesh.stents, self._stent_local, strict=True
            )
        )
        # Marker solids keep their shape; their centres move with the radial scale.
        seg = self._marker_vseg
        sm = scale[seg]
        shift = self._marker_vcentre * np.column_stack([sm - 1.0, sm - 1.0, np.zeros_like(sm)])
        flat = np.einsum("vj,vij->vi", self._marker_local + shift, R[seg]) + t[seg]
        solids = [flat[k] for k in self._marker_slices]  # views, as np.split gives
        ms = scale[self._marker_seg]
        c = self._marker_centre * np.column_stack([ms, ms, np.ones_like(ms)])
        centres = np.einsum("mj,mij->mi", c, R[self._marker_seg]) + t[self._marker_seg]
        markers = tuple(
            MarkerSolid(m.segment, m.type, centres[k], solids[k], m.faces)
            for k, m in enumerate(self.reference_mesh.markers)
        )
        mesh = StentGraftMesh(
            self.reference_mesh.design_name,
            replace(self.reference_mesh.graft, vertices=graft_v),
            stents,
            markers,
            self.reference_mesh.resolution,
        )
        return mesh

    def _targets(self, frames: _Frames) -> tuple[np.ndarray, tuple[Target, ...]]:
        """The centreline ``(K, 3)`` (every 1 mm) and one target per hole, placed by ``frames``.

        A target's path runs straight from the centreline's proximal end to the hole
        centre; its normal is the hole's outward normal, unit length.
        """
        centerline = resample_polyline(self._axis.apply(frames))
        targets = []
        if self._hole_map is not None:
            centers, rot = self._hole_map.apply(frames, with_rotation=True)
            normals = np.einsum("kij,kj->ki", rot, self._holes[:, 1])
            for k, hole in enumerate(self.design.holes):
                targets.append(
                    Target(
                        hole.name,
                        hole.kind,
                        centers[k],
                        normals[k] / np.linalg.norm(normals[k]),
                        straight_path(centerline[-1], centers[k]),
                    )
                )
        return centerline, tuple(targets)

    def _interpolate_failed(
        self,
        R: np.ndarray,
        t: np.ndarray,
        status: list[SegmentStatus],
        usable: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, list[SegmentStatus]]:
        good = np.flatnonzero(usable)
        zc = self._centers_z
        for i in np.flatnonzero(~usable):
            below = good[good < i]
            above = good[good > i]
            if len(below) and len(above):
                j, k = below[-1], above[0]
                w = (zc[i] - zc[j]) / (zc[k] - zc[j])
                R[i] = Slerp([0.0, 1.0], Rotation.from_matrix(R[[j, k]]))([w]).as_matrix()[0]
                t[i] = (1.0 - w) * t[j] + w * t[k]
            else:
                j = below[-1] if len(below) else above[0]
                R[i] = R[j]
                t[i] = t[j] + R[j][:, 2] * (zc[i] - zc[j])
            status[i] = SegmentStatus.INTERPOLATED
        return R, t, status

    def _continuity(
        self,
        R: np.ndarray,
        t: np.ndarray,
        status: list[SegmentStatus],
        usable: np.ndarray,
    ) -> np.ndarray:
        # Norms as sqrt(x . x) and outer products as broadcasts: the values of
        # np.linalg.norm and np.outer, without their per-call overhead.
        cfg = self.config
        n = len(t)
        eye = np.eye(3)
        A = np.zeros((3 * n, 3 * n))
        b = np.zeros(3 * n)
        for i in range(n):
            u = t[i] / np.sqrt(t[i].dot(t[i]))
            W = eye - (1.0 - cfg.depth_weight) * (u[:, None] * u[None, :])
            if status[i] == SegmentStatus.AMBIGUOUS:
                W *= cfg.ambiguous_weight
            elif status[i] == SegmentStatus.INTERPOLATED:
                W *= 1e-3  # follows its neighbours
            A[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] += W
        lam = cfg.continuity_weight
        for g in range(n - 1):
            axis = R[g][:, 2] + R[g + 1][:, 2]
            axis /= np.sqrt(axis.dot(axis))
            P = eye - axis[:, None] * axis[None, :]
            c_a = R[g] @ [0.0, 0.0, self._half[g]] + t[g]
            c_b = R[g + 1] @ [0.0, 0.0, -self._half[g + 1]] + t[g + 1]
            r = c_b - c_a
            # residual P (r + d_{g+1} - d_g): J = [-P, P] on (d_g, d_{g+1}).
            ia, ib = slice(3 * g, 3 * g + 3), slice(3 * g + 3, 3 * g + 6)
            lam_P = lam * P
            A[ia, ia] += lam_P
            A[ib, ib] += lam_P
            A[ia, ib] -= lam_P
            A[ib, ia] -= lam_P
            Pr = lam_P @ r
            b[ia] += Pr
            b[ib] -= Pr
        return np.linalg.solve(A, b).reshape(n, 3)


def _rigid(R: np.ndarray, t: np.ndarray, local_t: np.ndarray) -> np.ndarray:
    """``(n, 3)`` points ``R p + t`` from transposed local points ``local_t (3, n)``."""
    return (R @ local_t + t[:, None]).T


class _GapCircles:
    """The gap circles ``(gap, fraction)`` a builder's point maps need, in one table.

    Each :class:`_PointMap` adds its circles (:meth:`add` gives their first row);
    :meth:`_Frames.circles` evaluates the whole table in one
    :func:`~stent_instantiation.shape.graft_gap.gap_frames_batch` call per build.
    """

    def __init__(self) -> None:
        self.gap = np.zeros(0, dtype=int)  # (C,) the gap of each circle
        self.fraction = np.zeros(0)  # (C,) its fraction across the gap

    def add(self, gap: np.ndarray, fraction: np.ndarray) -> int:
        """Append circles; returns the row of the first."""
        start = len(self.gap)
        self.gap = np.concatenate([self.gap, gap])
        self.fraction = np.concatenate([self.fraction, fraction])
        return start


class _Frames:
    """Per-segment poses and radial scales plus the data to evaluate gap circles."""

    def __init__(
        self, design: Design, R: np.ndarray, t: np.ndarray, scale: np.ndarray | None = None
    ) -> None:
        self.R = R
        self.t = t
        self.scale = np.ones(len(R)) if scale is None else scale
        # R diag(s, s, 1): places a segment's local points with its radial scale.
        self.RS = R * np.stack([self.scale, self.scale, np.ones(len(R))], axis=1)[:, None, :]
        half = np.array([s.height_mm / 2.0 for s in design.segments])
        self.top = np.einsum("nij,j->ni", R, [0.0, 0.0, 1.0]) * half[:, None] + t
        self.bottom = t - R[:, :, 2] * half[:, None]
        self._circles: tuple[_GapCircles, int, np.ndarray, np.ndarray] | None = None

    def circles(self, table: _GapCircles) -> tuple[np.ndarray, np.ndarray]:
        """Rotations ``(C, 3, 3)`` and centres ``(C, 3)`` (mm) of the table's circles.

        Gap ``g`` joins segments ``g`` and ``g + 1``. Evaluated once per table (the
        builder's maps share one).
        """
        cached = self._circles
        if cached is None or cached[0] is not table or cached[1] != len(table.gap):
            R, c = gap_frames_batch(
                self.R[:-1], self.top[:-1], self.R[1:], self.bottom[1:], table.gap, table.fraction
            )
            cached = self._circles = (table, len(table.gap), R, c)
        return cached[2], cached[3]


class _PointMap:
    """Maps fixed design points (graft frame) through segment poses and gap circles.

    The gap circles (each gap's distinct fractions, as
    :func:`~stent_instantiation.shape.graft_gap.gap_frames` gets them) go into a
    :class:`_GapCircles` table, shared by the builder's maps and evaluated once per build
    with the same elementwise operations as a ``gap_frames`` call per gap.
    """

    def __init__(
        self, design: Design, points: np.ndarray, circles: _GapCircles | None = None
    ) -> None:
        pts = np.asarray(points, dtype=float)
        self.n_points = len(pts)
        self.circles = circles if circles is not None else _GapCircles()
        owner, frac = design.locate_heights(pts[:, 2])
        centers = np.array([s.center_height_mm for s in design.segments])
        self.segment_groups = []
        for i in range(len(design.segments)):
            idx = np.flatnonzero(owner == i)
            if len(idx):
                local_t = np.ascontiguousarray((pts[idx] - [0.0, 0.0, centers[i]]).T)
                self.segment_groups.append((i, idx, local_t))
        gaps, fracs, idxs, inverses = [], [], [], []
        for g in range(len(design.segments) - 1):
            idx = np.flatnonzero(owner == -(g + 1))
            if len(idx):
                fr, inverse = np.unique(frac[idx], return_inverse=True)
                inverses.append(inverse + sum(len(f) for f in fracs))
                gaps.append(np.full(len(fr), g))
                fracs.append(fr)
                idxs.append(idx)
        self.has_gaps = bool(idxs)
        if self.has_gaps:
            self.gap = np.concatenate(gaps)  # (C,) the gap of each of this map's circles
            self.fraction = np.concatenate(fracs)  # (C,) its fraction across the gap
            self.gap_idx = np.concatenate(idxs)  # (P,) the points on gap circles
            self.gap_inverse = np.concatenate(inverses)  # (P,) each one's circle
            # (P,) each one's row of the shared table
            self.gap_rows = self.gap_inverse + self.circles.add(self.gap, self.fraction)
            self.gap_x = pts[self.gap_idx, 0][:, None]
            self.gap_y = pts[self.gap_idx, 1][:, None]

    def apply(
        self, frames: _Frames, with_rotation: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        out = np.empty((self.n_points, 3))
        rot = np.empty((self.n_points, 3, 3)) if with_rotation else None
        for i, idx, local_t in self.segment_groups:
            out[idx] = _rigid(frames.RS[i], frames.t[i], local_t)
            if rot is not None:
                rot[idx] = frames.R[i]
        if self.has_gaps:
            Rf, cf = frames.circles(self.circles)
            rows, fr, g = self.gap_rows, self.fraction, self.gap
            # Ring points are (x, y, 0): only the first two columns of each rotation act;
            # the radius scale is interpolated across the gap like the centre.
            sf = ((1.0 - fr) * frames.scale[g] + fr * frames.scale[g + 1])[self.gap_inverse]
            Rp = Rf[rows]
            ring = Rp[:, :, 0] * self.gap_x + Rp[:, :, 1] * self.gap_y
            out[self.gap_idx] = cf[rows] + ring * sf[:, None]
            if rot is not None:
                rot[self.gap_idx] = Rp
        if rot is not None:
            return out, rot
        return out
