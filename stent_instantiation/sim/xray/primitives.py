"""The solids the X-ray renderer traces, and their exact chords (float64 reference).

:class:`Boxes` (marker boxes), :class:`Balls` (spherical markers) and :class:`Tubes`
(wire, catheter: straight cylinder pieces with mitred cut planes) are the analytic
primitives of a scene, in the X-ray source frame of :mod:`stent_instantiation.geometry.carm`,
mm. :func:`box_chords`, :func:`ball_chords` and :func:`tube_chords` give the length (mm)
of any ray's part inside one primitive in float64, ray by ray: the reference the batched
float32 renderer (:mod:`.chord_kernels`) is tested against. :class:`BackgroundLike` is
what the renderer needs of a patient background.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.sim.materials import get_material

#: Largest mitre (bend) angle between two consecutive tube pieces, radians; sharper
#: joints get cuts perpendicular to each piece instead.
_MAX_MITRE_BEND_RAD = math.radians(60.0)


class _Error(StentInstantiationError):
    """Bad input to the X-ray renderer."""


def _array(value: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Float64 copy of ``value`` with ``shape`` (-1 = any), finite, read-only."""
    a = np.array(value, dtype=float)
    if a.ndim != len(shape) or any(s != -1 and s != n for s, n in zip(shape, a.shape, strict=True)):
        want = "(" + ", ".join("m" if s == -1 else str(s) for s in shape) + ")"
        raise _Error(f"{name} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise _Error(f"{name} contains non-finite values")
    a.setflags(write=False)
    return a


def _labels(value: Any, m: int, name: str) -> np.ndarray:
    """Read-only int32 labels ``(m,)`` >= 1 of ``value`` (``None``: ``1 .. m``)."""
    if value is None:
        lab = np.arange(1, m + 1, dtype=np.int32)
    else:
        raw = np.asarray(value)
        if raw.shape != (m,) or not np.issubdtype(raw.dtype, np.integer):
            raise _Error(f"{name} must be ({m},) integers, got {raw.dtype} {raw.shape}")
        lab = raw.astype(np.int32)
        if np.any(lab < 1):
            raise _Error(f"{name} must be >= 1 (0 is the background), got {int(lab.min())}")
    lab.setflags(write=False)
    return lab


@dataclass(frozen=True, eq=False)
class Boxes:
    """Solid rectangular boxes of one material (markers), X-ray source frame, mm.

    Attributes:
        centers: ``(m, 3)`` box centres, mm.
        axes: ``(m, 3, 3)``; row ``i`` of ``axes[j]`` is the unit vector of box ``j``'s
            ``i``-th axis (orthonormal rows). For a pose ``R`` whose columns are the
            box axes, ``axes = R.T``.
        half_extents: ``(m, 3)`` half edge lengths along the three axes, mm (> 0); a
            3 × 1 × 0.5 mm marker has ``(1.5, 0.5, 0.25)``.
        material: a name in :data:`~stent_instantiation.sim.materials.MATERIALS`.
        labels: ``(m,)`` int labels >= 1 for :attr:`RenderResult.label_mask`;
            default ``1 .. m``.
    """

    centers: np.ndarray
    axes: np.ndarray
    half_extents: np.ndarray
    material: str = "gold"
    labels: np.ndarray | None = None

    def __post_init__(self) -> None:
        c = _array(self.centers, (-1, 3), "Boxes.centers")
        m = c.shape[0]
        ax = _array(self.axes, (m, 3, 3), "Boxes.axes")
        h = _array(self.half_extents, (m, 3), "Boxes.half_extents")
        if np.any(h <= 0):
            raise _Error("Boxes.half_extents must be > 0")
        err = np.abs(ax @ ax.transpose(0, 2, 1) - np.eye(3)).max(initial=0.0)
        if err > 1e-6:
            raise _Error(f"Boxes.axes rows must be orthonormal (max error {err:.2e})")
        lab = _labels(self.labels, m, "Boxes.labels")
        get_material(self.material)
        # Every corner in front of the source.
        zmin = c[:, 2] - np.abs(ax[:, :, 2] * h).sum(axis=1) if m else np.zeros(0)
        if np.any(zmin <= 0):
            raise _Error(
                f"Boxes: box {int(np.argmin(zmin))} reaches z = {zmin.min():g} mm, at or "
                "behind the X-ray source (z must be > 0)"
            )
        object.__setattr__(self, "centers", c)
        object.__setattr__(self, "axes", ax)
        object.__setattr__(self, "half_extents", h)
        object.__setattr__(self, "labels", lab)

    def __len__(self) -> int:
        return self.centers.shape[0]

    @classmethod
    def from_rotations(
        cls,
        centers: np.ndarray,
        rotations: np.ndarray,
        size_mm: np.ndarray | Sequence[float],
        material: str = "gold",
        labels: np.ndarray | None = None,
    ) -> Boxes:
        """Boxes from poses.

        Args:
            centers: ``(m, 3)`` box centres, X-ray source frame, mm.
            rotations: ``(m, 3, 3)``; columns = the box axes in the source frame.
            size_mm: ``(3,)`` or ``(m, 3)`` full edge lengths along those axes, mm.
            material: a material name.
            labels: ``(m,)`` labels >= 1 (default ``1 .. m``).
        """
        R = np.asarray(rotations, dtype=float)
        size = np.broadcast_to(np.asarray(size_mm, dtype=float), (R.shape[0], 3))
        return cls(centers, R.transpose(0, 2, 1), size / 2.0, material, labels)

    def corners(self) -> np.ndarray:
        """``(m, 8, 3)`` corner points, mm."""
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        return self.centers[:, None, :] + np.einsum(
            "ci,mi,mij->mcj", signs, self.half_extents, self.axes
        )


@dataclass(frozen=True, eq=False)
class Balls:
    """Solid balls (spherical markers) of one material, X-ray source frame, mm.

    A ray at distance ``δ`` from a ball's centre crosses it over the chord
    ``2 · sqrt(r² − δ²)`` (0 for ``δ >= r``).

    Attributes:
        centers: ``(m, 3)`` ball centres, mm.
        radius_mm: one radius (float) or ``(m,)`` radii, mm (> 0); stored as ``(m,)``.
        material: a name in :data:`~stent_instantiation.sim.materials.MATERIALS`.
        labels: ``(m,)`` int labels >= 1 for :attr:`RenderResult.label_mask`;
            default ``1 .. m``.
    """

    centers: np.ndarray
    radius_mm: np.ndarray | float
    material: str = "gold"
    labels: np.ndarray | None = None

    def __post_init__(self) -> None:
        c = _array(self.centers, (-1, 3), "Balls.centers")
        m = c.shape[0]
        r = np.array(self.radius_mm, dtype=float)
        if r.shape not in ((), (m,)) or not np.all(np.isfinite(r) & (r > 0)):
            raise _Error(f"Balls.radius_mm must be > 0 (a float or ({m},)), got {self.radius_mm!r}")
        r = np.array(np.broadcast_to(r, (m,)))
        r.setflags(write=False)
        lab = _labels(self.labels, m, "Balls.labels")
        get_material(self.material)
        zmin = c[:, 2] - r
        if np.any(zmin <= 0):
            raise _Error(
                f"Balls: ball {int(np.argmin(zmin))} reaches z = {zmin.min():g} mm, at or "
                "behind the X-ray source (z must be > 0)"
            )
        object.__setattr__(self, "centers", c)
        object.__setattr__(self, "radius_mm", r)
        object.__setattr__(self, "labels", lab)

    def __len__(self) -> int:
        return self.centers.shape[0]

    @property
    def volumes_mm3(self) -> np.ndarray:
        """``(m,)`` volume of every ball, mm³."""
        return 4.0 / 3.0 * math.pi * np.asarray(self.radius_mm) ** 3


@dataclass(frozen=True, eq=False)
class Tubes:
    """Straight solid (or hollow) cylinder pieces of one radius and material, mm.

    Each piece ``i`` is the part of the infinite cylinder of radius ``radius_mm`` around
    the line through ``starts[i]`` and ``ends[i]`` that lies on the inner side of two cut
    planes: through ``starts[i]`` with unit normal ``start_normals[i]`` and through
    ``ends[i]`` with unit normal ``end_normals[i]`` (both oriented along the piece,
    ``n · (end − start) > 0``). Perpendicular cuts (the default) make plain finite
    cylinders; :meth:`from_polyline` cuts consecutive pieces on their common bisector
    ("mitre") plane, so a polyline tube is their exact union: no gap and no double
    counting at the joints.

    Attributes:
        starts, ends: ``(k, 3)`` axis end points, X-ray source frame, mm.
        radius_mm: outer radius, mm (> 0).
        material: a name in :data:`~stent_instantiation.sim.materials.MATERIALS`.
        inner_radius_mm: lumen radius (0 = solid), mm, < ``radius_mm``.
        start_normals, end_normals: ``(k, 3)`` cut plane normals; ``None`` = the piece
            axis (perpendicular cuts).
        labels: ``(k,)`` int labels >= 1 of the pieces for
            :attr:`RenderResult.label_mask` (cylindrical markers), or ``None`` (default:
            wires and catheters, not in the label mask). Labelled pieces are traced like
            marker boxes (``marker_supersample²`` rays per pixel).
    """

    starts: np.ndarray
    ends: np.ndarray
    radius_mm: float
    material: str = "nitinol"
    inner_radius_mm: float = 0.0
    start_normals: np.ndarray | None = None
    end_normals: np.ndarray | None = None
    labels: np.ndarray | None = None

    def __post_init__(self) -> None:
        a = _array(self.starts, (-1, 3), "Tubes.starts")
        k = a.shape[0]
        b = _array(self.ends, (k, 3), "Tubes.ends")
        r = float(self.radius_mm)
        ri = float(self.inner_radius_mm)
        if not (math.isfinite(r) and r > 0):
            raise _Error(f"Tubes.radius_mm must be > 0, got {self.radius_mm!r}")
        if not (math.isfinite(ri) and 0 <= ri < r):
            raise _Error(f"Tubes.inner_radius_mm must be in [0, radius_mm), got {ri!r}")
        get_material(self.material)
        axis = b - a
        length = np.linalg.norm(axis, axis=1)
        if np.any(length <= 1e-9):
            raise _Error(f"Tubes: piece {int(np.argmin(length))} has zero length")
        e = axis / length[:, None]
        normals = []
        for name, n in (("start_normals", self.start_normals), ("end_normals", self.end_normals)):
            if n is None:
                n = e.copy()
                n.setflags(write=False)
            else:
                n = _array(n, (k, 3), f"Tubes.{name}")
                if np.any(np.abs(np.linalg.norm(n, axis=1) - 1) > 1e-6):
                    raise _Error(f"Tubes.{name} must be unit vectors")
                if np.any(np.einsum("ij,ij->i", n, e) < 0.5):
                    raise _Error(f"Tubes.{name} must point along the piece, within 60° of its axis")
            normals.append(n)
        # Conservative z of the nearest point of every piece (ends ± radius ± mitre).
        over = r * np.tan(np.arccos(np.clip(np.einsum("ij,ij->i", normals[0], e), -1, 1)))
        over = np.maximum(
            over, r * np.tan(np.arccos(np.clip(np.einsum("ij,ij->i", normals[1], e), -1, 1)))
        )
        zmin = np.minimum(a[:, 2], b[:, 2]) - r - over if k else np.zeros(0)
        if np.any(zmin <= 0):
            raise _Error(
                f"Tubes: piece {int(np.argmin(zmin))} reaches z = {zmin.min():g} mm, at or "
                "behind the X-ray source (z must be > 0)"
            )
        object.__setattr__(self, "starts", a)
        object.__setattr__(self, "ends", b)
        object.__setattr__(self, "radius_mm", r)
        object.__setattr__(self, "inner_radius_mm", ri)
        object.__setattr__(self, "start_normals", normals[0])
        object.__setattr__(self, "end_normals", normals[1])
        if self.labels is not None:
            object.__setattr__(self, "labels", _labels(self.labels, k, "Tubes.labels"))

    def __len__(self) -> int:
        return self.starts.shape[0]

    @property
    def lengths_mm(self) -> np.ndarray:
        """``(k,)`` axis length of every piece, mm."""
        return np.linalg.norm(self.ends - self.starts, axis=1)

    @classmethod
    def from_polyline(
        cls,
        points: np.ndarray,
        radius_mm: float,
        material: str = "nitinol",
        *,
        closed: bool = True,
        max_piece_mm: float = 1.0,
        tolerance_mm: float = 0.01,
        inner_radius_mm: float = 0.0,
    ) -> Tubes:
        """A wire (or catheter) along a polyline, as mitred straight pieces.

        The polyline is first split so that no segment is longer than ``max_piece_mm``,
        then thinned: consecutive vertices are merged into one piece as long as the
        piece stays within about ``tolerance_mm`` of the polyline (sagitta
        ``ℓ² κ / 8`` of the local curvature ``κ``) and no longer than about
        ``max_piece_mm``. Consecutive pieces are cut on their bisector plane (exact
        union); where the bend exceeds 60° or the mitre would not fit in the pieces, the
        cuts are perpendicular (a small wedge of overlap inside the bend and of gap
        outside it, of equal volume).

        Args:
            points: ``(n, 3)`` polyline vertices, X-ray source frame, mm (``n >= 2``;
                a closed loop may or may not repeat its first point at the end).
            radius_mm: wire radius (a 0.4 mm wire has 0.2), mm.
            material: a material name.
            closed: the last vertex joins the first.
            max_piece_mm: longest piece, mm.
            tolerance_mm: allowed deviation of a piece from the polyline, mm.
            inner_radius_mm: lumen radius for hollow tubes (catheters), mm.
        """
        p = _distinct_vertices(points, closed, max_piece_mm, tolerance_mm)
        p, seg, seg_len = _split_long_segments(p, max_piece_mm)
        verts = p[_thinned_vertices(seg, seg_len, closed, max_piece_mm, tolerance_mm)]
        a, b = verts[:-1], verts[1:]
        if closed and a.shape[0] < 3:
            raise _Error("Tubes.from_polyline: a closed loop needs at least 3 pieces")
        start_n, end_n = _mitre_normals(a, b, radius_mm, closed)
        return cls(a, b, radius_mm, material, inner_radius_mm, start_n, end_n)


def _distinct_vertices(
    points: np.ndarray, closed: bool, max_piece_mm: float, tolerance_mm: float
) -> np.ndarray:
    """The checked polyline ``(n, 3)`` without repeated vertices.

    A closed one comes back wrapped: its first vertex repeated at the end.
    """
    p = np.array(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2 or not np.all(np.isfinite(p)):
        raise _Error(f"Tubes.from_polyline: points must be finite (n >= 2, 3), got {p.shape}")
    if not (max_piece_mm > 0 and tolerance_mm > 0):
        raise _Error("Tubes.from_polyline: max_piece_mm and tolerance_mm must be > 0")
    if closed and np.linalg.norm(p[0] - p[-1]) <= 1e-9:
        p = p[:-1]
    # Drop repeated vertices.
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    p = p[np.concatenate([[True], step > 1e-9])]
    if (closed and p.shape[0] < 3) or p.shape[0] < 2:
        raise _Error("Tubes.from_polyline: too few distinct points")
    if closed:
        p = np.vstack([p, p[:1]])  # explicit wrap vertex
    return p


def _split_long_segments(
    p: np.ndarray, max_piece_mm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every segment of ``p`` longer than ``max_piece_mm`` split into equal parts.

    Returns:
        ``(vertices (n', 3), segments (n' - 1, 3), their lengths (n' - 1,) mm)``.
    """
    seg = np.diff(p, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    n_split = np.maximum(np.ceil(seg_len / max_piece_mm).astype(int), 1)
    if np.any(n_split > 1):
        frac = np.concatenate([np.arange(n) / n for n in n_split])
        idx = np.repeat(np.arange(seg.shape[0]), n_split)
        p = np.vstack([p[idx] + frac[:, None] * seg[idx], p[-1:]])
        seg = np.diff(p, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
    return p, seg, seg_len


def _thinned_vertices(
    seg: np.ndarray, seg_len: np.ndarray, closed: bool, max_piece_mm: float, tolerance_mm: float
) -> np.ndarray:
    """Indices of the polyline vertices that end the pieces (``seg``: its segments).

    A piece is as long as the sagitta ``ℓ² κ / 8`` of the local curvature ``κ`` allows
    (``tolerance_mm``) and at most about ``max_piece_mm``; a sliver of a last piece is
    folded into its neighbour.
    """
    nseg = seg.shape[0]
    u = seg / seg_len[:, None]
    # Turning angle and curvature at every vertex (0 at the ends of an open line).
    cos_turn = np.einsum("ij,ij->i", u[:-1], u[1:])
    turn = np.arccos(np.clip(cos_turn, -1.0, 1.0))
    if closed:
        wrap = math.acos(float(np.clip(np.dot(u[-1], u[0]), -1.0, 1.0)))
        turn_v = np.concatenate([[wrap], turn, [wrap]])
    else:
        turn_v = np.concatenate([[0.0], turn, [0.0]])
    half = np.concatenate([[seg_len[0]], 0.5 * (seg_len[:-1] + seg_len[1:]), [seg_len[-1]]])
    kappa = turn_v / half
    with np.errstate(divide="ignore"):
        allowed_v = np.minimum(max_piece_mm, np.sqrt(8.0 * tolerance_mm / kappa))
    allowed = np.minimum(allowed_v[:-1], allowed_v[1:])
    count = np.concatenate([[0.0], np.cumsum(seg_len / allowed)])
    keep = np.concatenate([[0], np.flatnonzero(np.diff(np.floor(count + 1e-9)) > 0) + 1])
    if keep[-1] != nseg:
        keep = np.concatenate([keep, [nseg]])
    if keep.size > 2 and (count[nseg] - count[keep[-2]]) < 0.3:
        keep = np.delete(keep, -2)  # fold a sliver of a last piece into its neighbour
    return keep


def _mitre_normals(
    a: np.ndarray, b: np.ndarray, radius_mm: float, closed: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Start and end cut normals ``(k, 3)`` of the pieces ``a[i] -> b[i]``.

    The bisector plane at each joint; perpendicular cuts where the bend exceeds 60° or
    the mitre's overhang would not fit in the pieces.
    """
    e = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
    length = np.linalg.norm(b - a, axis=1)
    k = a.shape[0]
    start_n = e.copy()
    end_n = e.copy()
    joints = np.arange(k) if closed else np.arange(1, k)  # joint j: piece j-1 -> j
    prev = (joints - 1) % k
    m = e[prev] + e[joints]
    m_norm = np.linalg.norm(m, axis=1)
    cos_b = np.clip(np.einsum("ij,ij->i", e[prev], e[joints]), -1.0, 1.0)
    bend = np.arccos(cos_b)
    overhang = radius_mm * np.tan(bend / 2.0)
    ok = (
        (bend <= _MAX_MITRE_BEND_RAD)
        & (m_norm > 1e-9)
        & (overhang < 0.45 * np.minimum(length[prev], length[joints]))
    )
    mitre = m[ok] / m_norm[ok][:, None]
    start_n[joints[ok]] = mitre
    end_n[prev[ok]] = mitre
    return start_n, end_n


class BackgroundLike(Protocol):
    """A patient background: water- and bone-equivalent path length maps, mm.

    ``water_mm`` and ``bone_mm`` are ``(H, W)`` arrays: the path length (mm) of each
    pixel's central ray through water-equivalent soft tissue and cortical-bone-equivalent
    material (``stent_instantiation.sim.background.Background`` has this shape).
    """

    water_mm: np.ndarray
    bone_mm: np.ndarray


def pixel_rays(carm: CArm, uv: np.ndarray) -> np.ndarray:
    """Ray directions ``(n, 3)`` = ``(x, y, 1)`` through pixel positions ``uv (n, 2)``.

    ``(x, y)`` are the normalised image coordinates; the ray from the focal spot
    ``t · (x, y, 1)`` reaches depth ``z = t`` mm.
    """
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    xy = (uv - np.asarray(carm.principal_point_px)) / carm.f_px
    return np.column_stack([xy, np.ones(len(xy))])


def _ray_inputs(
    dirs: np.ndarray, index: np.ndarray | None, count: int, origins: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.asarray(dirs, dtype=float).reshape(-1, 3)
    n = d.shape[0]
    if index is None:
        if count != 1:
            raise _Error("index is required when there is more than one primitive")
        idx = np.zeros(n, dtype=np.intp)
    else:
        idx = np.asarray(index).reshape(-1).astype(np.intp)
        if idx.shape != (n,) or np.any(idx < 0) or np.any(idx >= count):
            raise _Error(f"index must be ({n},) integers in [0, {count}), got {idx.shape}")
    o = np.zeros((n, 3)) if origins is None else np.broadcast_to(np.asarray(origins, float), (n, 3))
    return d, idx, o


def box_chords(
    dirs: np.ndarray,
    boxes: Boxes,
    index: np.ndarray | None = None,
    *,
    origins: np.ndarray | None = None,
) -> np.ndarray:
    """Chord length (mm) of each ray through one box (slab method, float64).

    Args:
        dirs: ``(N, 3)`` ray directions (any length; not normalised).
        boxes: the boxes.
        index: ``(N,)`` which box each ray is tested against (``None``: the only one).
        origins: ``(N, 3)`` or ``(3,)`` ray origins, mm; default the X-ray source
            ``(0, 0, 0)``. Rays are half-lines ``origin + t · dir``, ``t >= 0``.

    Returns:
        ``(N,)`` length of the part of each ray inside its box, mm.
    """
    d, idx, o = _ray_inputs(dirs, index, len(boxes), origins)
    R = boxes.axes[idx]
    q = np.einsum("nij,nj->ni", R, o - boxes.centers[idx])
    dl = np.einsum("nij,nj->ni", R, d)
    h = boxes.half_extents[idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-h - q) / dl
        t2 = (h - q) / dl
    lo = np.fmax(np.fmax.reduce(np.fmin(t1, t2), axis=1), 0.0)
    hi = np.fmin.reduce(np.fmax(t1, t2), axis=1)
    return np.maximum(hi - lo, 0.0) * np.linalg.norm(d, axis=1)


def ball_chords(
    dirs: np.ndarray,
    balls: Balls,
    index: np.ndarray | None = None,
    *,
    origins: np.ndarray | None = None,
) -> np.ndarray:
    """Chord length (mm) of each ray through one ball (float64 reference).

    Arguments as for :func:`box_chords`. The ray ``o + t d`` meets the sphere where
    ``|d|² t² + 2 (q·d) t + |q|² − r² = 0`` (``q = o − c``); the chord is the part of
    that root interval with ``t >= 0``, times ``|d|``.

    Returns:
        ``(N,)`` length of the part of each ray inside its ball, mm.
    """
    d, idx, o = _ray_inputs(dirs, index, len(balls), origins)
    q = o - balls.centers[idx]
    r = np.asarray(balls.radius_mm)[idx]
    A = np.einsum("ij,ij->i", d, d)
    B = np.einsum("ij,ij->i", q, d)
    C = np.einsum("ij,ij->i", q, q) - r * r
    lo, hi = _cylinder_interval(A, B, C)
    return np.maximum(hi - np.maximum(lo, 0.0), 0.0) * np.sqrt(A)


def _cylinder_interval(
    A: np.ndarray, B: np.ndarray, C: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Roots of ``A t² + 2 B t + C <= 0`` as an interval (empty: lo > hi)."""
    disc = B * B - A * C
    par = A <= 1e-15 * np.maximum(1.0, np.abs(B))
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        lo = np.where(par, np.where(C <= 0, -np.inf, np.inf), (-B - sq) / A)
        hi = np.where(par, np.where(C <= 0, np.inf, -np.inf), (-B + sq) / A)
    empty = ~par & (disc <= 0)
    return np.where(empty, np.inf, lo), np.where(empty, -np.inf, hi)


def tube_chords(
    dirs: np.ndarray,
    tubes: Tubes,
    index: np.ndarray | None = None,
    *,
    origins: np.ndarray | None = None,
) -> np.ndarray:
    """Chord length (mm) of each ray through one tube piece (float64 reference).

    The piece is the cylinder of :class:`Tubes` between its two cut planes (minus the
    lumen for hollow tubes). Arguments as for :func:`box_chords`.

    Returns:
        ``(N,)`` length of the part of each ray inside its piece's wall, mm.
    """
    d, idx, o = _ray_inputs(dirs, index, len(tubes), origins)
    a = tubes.starts[idx]
    b = tubes.ends[idx]
    c = 0.5 * (a + b)
    e = b - a
    hl = 0.5 * np.linalg.norm(e, axis=1)
    e = e / (2.0 * hl[:, None])
    q = o - c
    de = np.einsum("ij,ij->i", d, e)
    qe = np.einsum("ij,ij->i", q, e)
    A = np.einsum("ij,ij->i", d, d) - de * de
    B = np.einsum("ij,ij->i", q, d) - qe * de
    Q = np.einsum("ij,ij->i", q, q) - qe * qe
    lo, hi = _cylinder_interval(A, B, Q - tubes.radius_mm**2)
    lo = np.maximum(lo, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        for n, sign in ((tubes.start_normals[idx], 1.0), (tubes.end_normals[idx], -1.0)):
            # start: (q + t d + hl e)·n >= 0 ; end: (q + t d − hl e)·n <= 0
            den = sign * np.einsum("ij,ij->i", d, n)
            num = -sign * (np.einsum("ij,ij->i", q, n) + sign * hl * np.einsum("ij,ij->i", e, n))
            t = num / den
            lo = np.where(den > 0, np.maximum(lo, t), lo)
            hi = np.where(den < 0, np.minimum(hi, t), hi)
            violated = (den == 0) & (num > 0)
            hi = np.where(violated, -np.inf, hi)
    out = np.maximum(hi - lo, 0.0)
    if tubes.inner_radius_mm > 0:
        lo_i, hi_i = _cylinder_interval(A, B, Q - tubes.inner_radius_mm**2)
        out = out - np.maximum(np.minimum(hi, hi_i) - np.maximum(lo, lo_i), 0.0)
    return np.maximum(out, 0.0) * np.linalg.norm(d, axis=1)
