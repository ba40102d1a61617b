"""X-ray image formation for the fluoroscopy simulator: Beer–Lambert with analytic chords.

One frame is formed as (docs/xray-physics.md has the physics, constants and sources)::

    expected primary quanta  P(u, v) = N0 · Σ_E w_E · B_E(u, v) · <exp(−Σ_m μ_m(E) L_m)>
    expected scatter quanta  S       = SPR · G_σs * P          (only with a patient background)
    detected quanta          counts  ~ Poisson(P + S)          (rng=None: the expectation)
    detector signal          I       = G_σd * counts + electronic noise
    attenuation              A       = −ln(max(I, min_quanta) / N0)
    stored image             value   = round(clip(A · log_scale, 0, 2^bits − 1))   (uint16)

``B_E`` is the patient background's transmission (water- and bone-equivalent path lengths
and an optional iodine map, evaluated at pixel centres: they are smooth), ``<·>`` is the
mean over the pixel's supersample rays (and over the sub-exposure shifts under motion),
``L_m`` the analytic chord length of each ray through the solids of material ``m``
(marker boxes, wire and catheter tubes), ``μ_m(E)`` from :mod:`.materials`.

Geometry is in the X-ray source (camera) frame of :mod:`stent_instantiation.geometry.carm`, mm:
origin at the focal spot, z toward the detector, pixel ``(u, v)`` = (column, row) with
``(0, 0)`` the centre of the top-left pixel. A ray through image point ``(u, v)`` has the
direction ``((u − cu) / fx, (v − cv) / fy, 1)``.

Speed: every primitive (a box, or one straight piece of a tube) is evaluated only in a
small pixel window around its projection. Windows of the same padded size form a batch;
within a batch every quantity the chord needs (slab numerators and denominators, the
cylinder quadratic's coefficients, ``|d|²``) is a polynomial of degree <= 2 in the sample's
pixel offset, so one float32 product (``np.einsum``) of per-primitive coefficients with a
fixed monomial table evaluates them all, and the chords follow in a few dozen vector
operations. Pixels a marker box can reach get ``marker_supersample²`` rays, other object
pixels ``supersample²``. Chord lengths of all primitives are summed per supersample ray
(so overlaps are exact) before the exponential.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.sim.materials import Spectrum, get_material, mu_per_mm

__all__ = [
    "BackgroundLike",
    "Boxes",
    "RenderResult",
    "Tubes",
    "XrayParams",
    "box_chords",
    "motion_shifts_from_velocity",
    "pixel_rays",
    "render",
    "supersample_offsets",
    "tube_chords",
]

#: Largest mitre (bend) angle between two consecutive tube pieces, radians; sharper
#: joints get cuts perpendicular to each piece instead.
_MAX_MITRE_BEND_RAD = math.radians(60.0)
#: Padded window sizes (pixels per side); larger primitives are split into tiles of 32.
_SIZES = np.array([1, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20, 24, 32])
_TILE = 32
#: Samples per batch (memory bound: ~10 float32 quantities per sample).
_BATCH_SAMPLES = 1 << 17
_BIG = np.float32(1e30)


class _Error(StentInstantiationError):
    """Bad input to the X-ray renderer."""


# =========================================================================== primitives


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
        if self.labels is None:
            lab = np.arange(1, m + 1, dtype=np.int32)
        else:
            raw = np.asarray(self.labels)
            if raw.shape != (m,) or not np.issubdtype(raw.dtype, np.integer):
                raise _Error(f"Boxes.labels must be ({m},) integers, got {raw.dtype} {raw.shape}")
            lab = raw.astype(np.int32)
            if np.any(lab < 1):
                raise _Error("Boxes.labels must be >= 1 (0 is the background)")
        lab.setflags(write=False)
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
        """Boxes from poses: ``rotations (m, 3, 3)`` (columns = box axes in the source
        frame), ``size_mm (3,)`` or ``(m, 3)`` full edge lengths along those axes, mm."""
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
    """

    starts: np.ndarray
    ends: np.ndarray
    radius_mm: float
    material: str = "nitinol"
    inner_radius_mm: float = 0.0
    start_normals: np.ndarray | None = None
    end_normals: np.ndarray | None = None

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
        # Split long segments.
        seg = np.diff(p, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        n_split = np.maximum(np.ceil(seg_len / max_piece_mm).astype(int), 1)
        if np.any(n_split > 1):
            frac = np.concatenate([np.arange(n) / n for n in n_split])
            idx = np.repeat(np.arange(seg.shape[0]), n_split)
            p = np.vstack([p[idx] + frac[:, None] * seg[idx], p[-1:]])
            seg = np.diff(p, axis=0)
            seg_len = np.linalg.norm(seg, axis=1)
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
        verts = p[keep]
        a, b = verts[:-1], verts[1:]
        if closed and a.shape[0] < 3:
            raise _Error("Tubes.from_polyline: a closed loop needs at least 3 pieces")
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
        return cls(a, b, radius_mm, material, inner_radius_mm, start_n, end_n)


class BackgroundLike(Protocol):
    """A patient background: water- and bone-equivalent path length maps, mm.

    ``water_mm`` and ``bone_mm`` are ``(H, W)`` arrays: the path length (mm) of each
    pixel's central ray through water-equivalent soft tissue and cortical-bone-equivalent
    material (``stent_instantiation.sim.background.Background`` has this shape).
    """

    water_mm: np.ndarray
    bone_mm: np.ndarray


# =========================================================================== rays, chords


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


# =========================================================================== parameters


def supersample_offsets(supersample: int, pattern: str = "lattice") -> np.ndarray:
    """``(s², 2)`` sample offsets ``(du, dv)`` from the pixel centre, pixels.

    ``pattern="grid"``: the regular ``s × s`` grid at ``(i + 0.5) / s − 0.5``.
    ``pattern="lattice"`` (default): the same number of points as a rank-1 lattice
    ``((k + 0.5) / n, ((g k mod n) + 0.5) / n) − 0.5`` with ``n = s²`` and the generator
    ``g`` coprime to ``n`` that maximises the smallest (toroidal) distance between
    points. Every one of the ``n`` columns and rows of the pixel's ``n × n`` sub-grid
    then holds exactly one sample, so an edge parallel to the pixel grid is resolved to
    ``1 / n`` px instead of ``1 / s``. Centroids of a 3 × 1 × 0.5 mm marker at random
    sub-pixel positions and angles: 16 lattice samples 0.019 px rms (0.05 max), a 4 × 4
    grid 0.026 (0.07), 64 lattice samples (the marker default) ~0.008 (~0.03).
    """
    return _offsets_cached(int(supersample), str(pattern))


_OFFSETS: dict[tuple[int, str], np.ndarray] = {}


def _offsets_cached(s: int, pattern: str) -> np.ndarray:
    key = (s, pattern)
    if key in _OFFSETS:
        return _OFFSETS[key]
    if s < 1:
        raise _Error(f"supersample must be >= 1, got {s}")
    n = s * s
    if pattern == "grid":
        g = (np.arange(s) + 0.5) / s - 0.5
        du, dv = np.meshgrid(g, g)
        out = np.column_stack([du.ravel(), dv.ravel()])
    elif pattern == "lattice":
        k = np.arange(n)
        best_gen, best_d = 1, -1.0
        for gen in range(1, max(n, 2)):
            if math.gcd(gen, n) != 1:
                continue
            pts = np.column_stack([k, (k * gen) % n]) / n
            diff = pts[:, None, :] - pts[None, :, :]
            diff -= np.round(diff)
            dist = np.hypot(diff[..., 0], diff[..., 1])
            np.fill_diagonal(dist, np.inf)
            dmin = float(dist.min()) if n > 1 else 1.0
            if dmin > best_d + 1e-12:
                best_gen, best_d = gen, dmin
        out = np.column_stack([(k + 0.5) / n - 0.5, ((k * best_gen) % n + 0.5) / n - 0.5])
    else:
        raise _Error(f"supersample_pattern must be 'lattice' or 'grid', got {pattern!r}")
    out.setflags(write=False)
    _OFFSETS[key] = out
    return out


def motion_shifts_from_velocity(
    velocity_px_per_s: np.ndarray | Sequence[float], exposure_s: float, n_sub: int = 8
) -> np.ndarray:
    """Sub-exposure image shifts ``(n_sub, 2)`` (px) of a constant image-plane velocity.

    ``shift_k = v · T · ((k + 0.5) / n_sub − 0.5)``: centred on the exposure midpoint, so
    the midpoint position (used for the label mask and the ground truth) is unshifted.

    Args:
        velocity_px_per_s: ``(2,)`` image velocity ``(du/dt, dv/dt)``, px/s.
        exposure_s: exposure (pulse) duration, s (fluoroscopy pulses: ~5–20 ms).
        n_sub: number of sub-exposures (>= 1).
    """
    v = np.asarray(velocity_px_per_s, dtype=float).reshape(2)
    if not (np.all(np.isfinite(v)) and exposure_s >= 0 and n_sub >= 1):
        raise _Error("motion_shifts_from_velocity: finite velocity, exposure_s >= 0, n_sub >= 1")
    f = (np.arange(n_sub) + 0.5) / n_sub - 0.5
    return f[:, None] * (v * exposure_s)[None, :]


@dataclass(frozen=True)
class XrayParams:
    """Acquisition and detector parameters of :func:`render`.

    Attributes:
        photons_per_pixel: N0, expected detected quanta per pixel of the unattenuated
            beam (flat field, no patient), all energies together. Dose scales with it.
        aec_quanta: if set, automatic exposure control: N0 is chosen per frame so that
            the mean expected primary quanta over the central half of the image (in each
            direction) equals this value; the N0 used is ``RenderResult.n0``. With a
            ~200 mm water patient a fixed N0 of 400 leaves only ~5 quanta behind the
            patient, so a realistic low-dose frame is e.g. ``aec_quanta=400``.
        spectrum: energy bins and weights (:meth:`Spectrum.default`: 3 bins, 80 kVp).
        scatter_fraction: scatter-to-primary ratio (SPR) of a uniform patient; the
            scatter image is ``SPR · G_σ * primary``. Added only when a background
            (patient) is given. Default 0.5: abdomen with an anti-scatter grid.
        scatter_sigma_px: standard deviation of the scatter kernel, px.
        detector_blur_sigma_px: Gaussian standard deviation of the scintillator/pixel
            blur, px (applied to the quanta, after the noise).
        electronic_noise_sigma: additive Gaussian read noise, quanta (after the blur).
        bits: bit depth of the stored image, 8..16.
        log_scale: grey levels per unit attenuation; ``None`` = ``2 ** (bits − 4)``
            (attenuation 0..16 spans the full range: 4096 per unit at 16 bits).
        supersample: ``s``; each pixel is the mean of ``s²`` rays where objects are.
        marker_supersample: ``s`` in the pixels that a box (marker) can reach, for every
            object there (default 8: 64 rays; sub-pixel marker centres to ~0.01 px rms).
        supersample_pattern: ``"lattice"`` (default) or ``"grid"``
            (see :func:`supersample_offsets`).
        gaussian_above_quanta: pixels whose expected quanta exceed this value get the
            Gaussian approximation ``λ + √λ · z`` of Poisson noise (same mean and
            variance, ~4× faster); below it, exact Poisson. ``None``: always Poisson.
        iodine_mg_per_ml: iodine concentration of the contrast-filled blood in the
            ``iodine_mm`` map, mg I per mL.
        motion_includes_background: motion shifts move the patient background too
            (table or whole-patient motion); ``False``: only the objects and the iodine
            map move (respiratory motion of the aorta over a still spine).
        motion_full_sampling: under motion, trace every supersample ray at every
            sub-exposure shift (cost × S); ``False`` (default): each supersample ray
            gets one shift (cost of a static frame; see :func:`render`).
        min_quanta: floor of the detector signal before the logarithm, quanta.
    """

    photons_per_pixel: float = 400.0
    aec_quanta: float | None = None
    spectrum: Spectrum = field(default_factory=Spectrum.default)
    scatter_fraction: float = 0.5
    scatter_sigma_px: float = 40.0
    detector_blur_sigma_px: float = 0.6
    electronic_noise_sigma: float = 0.0
    bits: int = 16
    log_scale: float | None = None
    supersample: int = 4
    marker_supersample: int = 8
    supersample_pattern: str = "lattice"
    gaussian_above_quanta: float | None = 50.0
    iodine_mg_per_ml: float = 20.0
    motion_includes_background: bool = True
    motion_full_sampling: bool = False
    min_quanta: float = 0.5

    def __post_init__(self) -> None:
        def check(name: str, ok: bool) -> None:
            if not ok:
                raise _Error(f"XrayParams.{name}: invalid value {getattr(self, name)!r}")

        check("photons_per_pixel", _pos(self.photons_per_pixel))
        check("aec_quanta", self.aec_quanta is None or _pos(self.aec_quanta))
        check("spectrum", isinstance(self.spectrum, Spectrum))
        check("scatter_fraction", _nonneg(self.scatter_fraction))
        check("scatter_sigma_px", _nonneg(self.scatter_sigma_px))
        check("detector_blur_sigma_px", _nonneg(self.detector_blur_sigma_px))
        check("electronic_noise_sigma", _nonneg(self.electronic_noise_sigma))
        check("bits", isinstance(self.bits, int) and 8 <= self.bits <= 16)
        check("log_scale", self.log_scale is None or _pos(self.log_scale))
        check("supersample", isinstance(self.supersample, int) and 1 <= self.supersample <= 16)
        check(
            "marker_supersample",
            isinstance(self.marker_supersample, int) and 1 <= self.marker_supersample <= 16,
        )
        check("supersample_pattern", self.supersample_pattern in ("lattice", "grid"))
        check(
            "gaussian_above_quanta",
            self.gaussian_above_quanta is None or _nonneg(self.gaussian_above_quanta),
        )
        check("iodine_mg_per_ml", _nonneg(self.iodine_mg_per_ml))
        check("min_quanta", _pos(self.min_quanta))

    @property
    def scale(self) -> float:
        """Grey levels per unit attenuation (``log_scale`` or ``2 ** (bits − 4)``)."""
        return float(self.log_scale) if self.log_scale is not None else float(2 ** (self.bits - 4))


def _pos(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def _nonneg(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x >= 0


@dataclass(frozen=True, eq=False)
class RenderResult:
    """One rendered frame; all arrays ``(H, W)`` in pixel ``(row v, column u)`` order.

    Attributes:
        image: uint16 stored image, ``round(clip(A · log_scale, 0, 2^bits − 1))`` of the
            (noisy, if an rng was given) attenuation ``A = −ln(max(I, min_quanta) / n0)``;
            brighter = more attenuation.
        attenuation: float64 noise-free attenuation ``−ln(I / n0)`` after scatter and
            detector blur.
        label_mask: int32; at each pixel the label of the box with the largest
            pixel-averaged chord, where that chord is > 0 (any supersample ray hits);
            0 elsewhere. Under motion: at the exposure-midpoint position.
        marker_chord_mm: float32 pixel-averaged chord (mm) of that box (0 elsewhere).
        primary: float32 expected primary quanta (before noise and blur).
        scatter: float32 expected scatter quanta.
        counts: float32 detected quanta with quantum noise, before the detector blur
            (``None`` without rng).
        path_mm: per material, float32 pixel-averaged path length (mm) through the
            objects of that material (averaged over the exposure under motion).
        n0: flat-field quanta per pixel used (``photons_per_pixel`` or the AEC value).
        log_scale: grey levels per unit attenuation used for ``image``.
        timings_ms: wall time of each stage, ms.
    """

    image: np.ndarray
    attenuation: np.ndarray
    label_mask: np.ndarray
    marker_chord_mm: np.ndarray
    primary: np.ndarray
    scatter: np.ndarray
    counts: np.ndarray | None
    path_mm: Mapping[str, np.ndarray]
    n0: float
    log_scale: float
    timings_ms: Mapping[str, float]


# =========================================================================== batching


@dataclass
class _Set:
    """One primitive set prepared for rendering (float64, per primitive)."""

    kind: str  # "box" or "tube"
    material: str
    center: np.ndarray  # (m, 3)
    bbox: np.ndarray  # (m, 4) umin, umax, vmin, vmax (pixels, static)
    axes: np.ndarray | None = None  # box (m, 3, 3)
    half: np.ndarray | None = None  # box (m, 3)
    labels: np.ndarray | None = None  # box (m,)
    e: np.ndarray | None = None  # tube axis (m, 3)
    hl: np.ndarray | None = None  # tube half length (m,)
    ns: np.ndarray | None = None  # tube start normal (m, 3)
    ne: np.ndarray | None = None  # tube end normal (m, 3)
    r: np.ndarray | None = None  # tube outer radius (m,)
    ri: np.ndarray | None = None  # tube inner radius (m,)


def _project(carm: CArm, p: np.ndarray) -> np.ndarray:
    """Pixels ``(..., 2)`` of points ``(..., 3)`` with z > 0 (no checks)."""
    fx, fy = carm.f_px
    cu, cv = carm.principal_point_px
    return np.stack([fx * p[..., 0] / p[..., 2] + cu, fy * p[..., 1] / p[..., 2] + cv], axis=-1)


def _prepare_boxes(carm: CArm, b: Boxes) -> _Set:
    uv = _project(carm, b.corners())
    bbox = np.column_stack(
        [uv[..., 0].min(1), uv[..., 0].max(1), uv[..., 1].min(1), uv[..., 1].max(1)]
    )
    return _Set(
        "box", b.material, b.centers, bbox, axes=b.axes, half=b.half_extents, labels=b.labels
    )


def _prepare_tubes(carm: CArm, t: Tubes) -> _Set:
    a, b = t.starts, t.ends
    c = 0.5 * (a + b)
    hl = 0.5 * np.linalg.norm(b - a, axis=1)
    e = (b - a) / (2.0 * hl[:, None])
    r = t.radius_mm
    ends = []
    for n, sign, p in ((t.start_normals, -1.0, a), (t.end_normals, 1.0, b)):
        cos = np.clip(np.einsum("ij,ij->i", n, e), 1e-6, 1.0)
        over = r * np.sqrt(1.0 - cos * cos) / cos
        ends.append(p + sign * over[:, None] * e)
    pts = np.stack(ends, axis=1)  # (m, 2, 3)
    uv = _project(carm, pts)
    dist = np.linalg.norm(pts, axis=2)
    alpha = np.arcsin(np.minimum(r / dist, 1.0))
    phi = np.arccos(np.clip(pts[..., 2] / dist, -1.0, 1.0))
    pad = float(max(carm.f_px)) * alpha / np.cos(np.minimum(phi + alpha, 1.5)) ** 2
    pad = pad.max(axis=1) * 1.001 + 1e-3
    bbox = np.column_stack(
        [
            uv[..., 0].min(1) - pad,
            uv[..., 0].max(1) + pad,
            uv[..., 1].min(1) - pad,
            uv[..., 1].max(1) + pad,
        ]
    )
    return _Set(
        "tube",
        t.material,
        c,
        bbox,
        e=e,
        hl=hl,
        ns=t.start_normals,
        ne=t.end_normals,
        r=np.full(len(t), r),
        ri=np.full(len(t), t.inner_radius_mm),
    )


def _merge_sets(sets: Sequence[_Set]) -> list[_Set]:
    """Concatenate sets of the same kind and material (fewer, larger batches)."""
    by_key: dict[tuple[str, str], list[_Set]] = {}
    for st in sets:
        by_key.setdefault((st.kind, st.material), []).append(st)
    out = []
    for (kind, material), items in by_key.items():
        if len(items) == 1:
            out.append(items[0])
            continue
        cat: dict[str, Any] = {}
        for name in ("center", "bbox", "axes", "half", "labels", "e", "hl", "ns", "ne", "r", "ri"):
            vals = [getattr(st, name) for st in items]
            cat[name] = None if vals[0] is None else np.concatenate(vals)
        out.append(_Set(kind, material, **cat))
    return out


@dataclass
class _Group:
    """Windows of one set with one padded size ``(wu, wv)``: ``n`` instances."""

    prim: np.ndarray  # (n,) primitive index in the set
    u0: np.ndarray  # (n,) window's first column
    v0: np.ndarray  # (n,) window's first row
    wu: int
    wv: int
    quad: np.ndarray  # (n, nq, 6) float32 coefficients of the quadratic quantities
    aff: np.ndarray  # (n, na, 3) float32 coefficients of the affine quantities
    cidx: np.ndarray | None = None  # (n, wu * wv) compact pixel index (trash = nt)


def _windows(carm: CArm, st: _Set, shift_lo: np.ndarray, shift_hi: np.ndarray) -> list[_Group]:
    """Pixel windows (padded to :data:`_SIZES`, tiled above 32 px) for every primitive,
    grouped by padded size, with each window's polynomial coefficients."""
    width, height = carm.width, carm.height
    umin = st.bbox[:, 0] + shift_lo[0]
    umax = st.bbox[:, 1] + shift_hi[0]
    vmin = st.bbox[:, 2] + shift_lo[1]
    vmax = st.bbox[:, 3] + shift_hi[1]
    # Pixel i holds samples in (i - 0.5, i + 0.5).
    i0 = np.maximum(np.ceil(umin - 0.5), 0)
    i1 = np.minimum(np.floor(umax + 0.5), width - 1)
    j0 = np.maximum(np.ceil(vmin - 0.5), 0)
    j1 = np.minimum(np.floor(vmax + 0.5), height - 1)
    ok = (i0 <= i1) & (j0 <= j1)
    prim = np.flatnonzero(ok)
    i0, i1, j0, j1 = (x[ok].astype(np.int64) for x in (i0, i1, j0, j1))
    wu = i1 - i0 + 1
    wv = j1 - j0 + 1
    big = (wu > _TILE) | (wv > _TILE)
    if np.any(big):
        extra: list[tuple[int, int, int, int, int]] = []
        for k in np.flatnonzero(big):
            for uu in range(int(i0[k]), int(i1[k]) + 1, _TILE):
                for vv in range(int(j0[k]), int(j1[k]) + 1, _TILE):
                    extra.append(
                        (
                            int(prim[k]),
                            uu,
                            vv,
                            min(_TILE, int(i1[k]) - uu + 1),
                            min(_TILE, int(j1[k]) - vv + 1),
                        )
                    )
        ex = np.array(extra, dtype=np.int64).reshape(-1, 5)
        keep = ~big
        prim = np.concatenate([prim[keep], ex[:, 0]])
        i0 = np.concatenate([i0[keep], ex[:, 1]])
        j0 = np.concatenate([j0[keep], ex[:, 2]])
        wu = np.concatenate([wu[keep], ex[:, 3]])
        wv = np.concatenate([wv[keep], ex[:, 4]])
    if prim.size == 0:
        return []
    wu_c = _SIZES[np.searchsorted(_SIZES, wu)]
    wv_c = _SIZES[np.searchsorted(_SIZES, wv)]
    # Coefficients of all windows at once, about each window's reference pixel.
    fx, fy = (float(f) for f in carm.f_px)
    cu, cv = carm.principal_point_px
    xr = (i0 + (wu_c - 1) // 2 - cu) / fx
    yr = (j0 + (wv_c - 1) // 2 - cv) / fy
    P = _Poly(xr, yr, st.center[prim], fx, fy)
    if st.kind == "box":
        assert st.axes is not None and st.half is not None
        quad, aff = _box_coefficients(P, st.axes[prim], st.half[prim])
    else:
        assert st.e is not None and st.hl is not None and st.ns is not None
        assert st.ne is not None and st.r is not None
        quad, aff = _tube_coefficients(
            P, st.e[prim], st.hl[prim], st.ns[prim], st.ne[prim], st.r[prim]
        )
    quad = quad.astype(np.float32)
    aff = aff[:, :, :3].astype(np.float32)
    key = wu_c * 1000 + wv_c
    order = np.argsort(key, kind="stable")
    cuts = np.flatnonzero(np.diff(key[order])) + 1
    return [
        _Group(
            prim[sel],
            i0[sel],
            j0[sel],
            int(wu_c[sel[0]]),
            int(wv_c[sel[0]]),
            quad[sel],
            aff[sel],
        )
        for sel in np.split(order, cuts)
    ]


def _group_pixels(g: _Group, width: int, height: int) -> np.ndarray:
    """``(n, wu * wv)`` flat pixel index of every window pixel; ``H * W`` if off-image."""
    pu = np.tile(np.arange(g.wu), g.wv)
    pv = np.repeat(np.arange(g.wv), g.wu)
    u = g.u0[:, None] + pu[None, :]
    v = g.v0[:, None] + pv[None, :]
    idx = v * width + u
    idx[(u >= width) | (v >= height)] = width * height
    return idx


_TEMPLATES: dict[tuple[int, int, bytes], np.ndarray] = {}
_TEMPLATE_CACHE_BYTES = 32 << 20


def _template(wu: int, wv: int, sub: np.ndarray) -> np.ndarray:
    """Monomials ``(6, K)`` float32 ``[1, p, q, p², pq, q²]`` of the sample offsets.

    ``(p, q)`` is each sample's position relative to the window's reference pixel
    ``((wu − 1) // 2, (wv − 1) // 2)``, pixels; samples are ordered pixel-major
    (``k = pixel * n_sub + sub``). Cached (at most ~32 MB; cleared when full).
    """
    key = (wu, wv, sub.tobytes())
    M = _TEMPLATES.get(key)
    if M is None:
        ru, rv = (wu - 1) // 2, (wv - 1) // 2
        pu = np.tile(np.arange(wu) - ru, wv).astype(float)
        pv = np.repeat(np.arange(wv) - rv, wu).astype(float)
        p = (pu[:, None] + sub[None, :, 0]).ravel()
        q = (pv[:, None] + sub[None, :, 1]).ravel()
        M = np.stack([np.ones_like(p), p, q, p * p, p * q, q * q]).astype(np.float32)
        M.setflags(write=False)
        if sum(t.nbytes for t in _TEMPLATES.values()) + M.nbytes > _TEMPLATE_CACHE_BYTES:
            _TEMPLATES.clear()
        _TEMPLATES[key] = M
    return M


# --------------------------------------------------------------------------- coefficients
# Quantities are polynomials in the sample offset (p, q) from the window's reference
# pixel: coefficient vectors (n, 6) over [1, p, q, p², pq, q²]. With the reference ray
# direction d0 = (xr, yr, 1): d = d0 + (p / fx, q / fy, 0), and the ray's offset from the
# primitive centre c at the centre's depth, g = cz d − c, is (g0x + cz p / fx,
# g0y + cz q / fy, 0). A point of the ray is c + g + s d (s: depth beyond cz, mm).


class _Poly:
    """Builders of (n, 6) coefficient arrays for ``n`` windows."""

    def __init__(self, xr: np.ndarray, yr: np.ndarray, c: np.ndarray, fx: float, fy: float):
        self.n = xr.size
        self.xr, self.yr = xr, yr
        self.cz = c[:, 2]
        self.g0x = self.cz * xr - c[:, 0]
        self.g0y = self.cz * yr - c[:, 1]
        self.fx, self.fy = fx, fy

    def zeros(self) -> np.ndarray:
        return np.zeros((self.n, 6))

    def dot_d(self, w: np.ndarray) -> np.ndarray:
        """d · w (affine)."""
        out = self.zeros()
        out[:, 0] = self.xr * w[:, 0] + self.yr * w[:, 1] + w[:, 2]
        out[:, 1] = w[:, 0] / self.fx
        out[:, 2] = w[:, 1] / self.fy
        return out

    def dot_g(self, w: np.ndarray) -> np.ndarray:
        """g · w (affine)."""
        out = self.zeros()
        out[:, 0] = self.g0x * w[:, 0] + self.g0y * w[:, 1]
        out[:, 1] = self.cz * w[:, 0] / self.fx
        out[:, 2] = self.cz * w[:, 1] / self.fy
        return out

    @staticmethod
    def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Product of two affine polynomials (quadratic)."""
        out = np.empty_like(a)
        out[:, 0] = a[:, 0] * b[:, 0]
        out[:, 1] = a[:, 0] * b[:, 1] + a[:, 1] * b[:, 0]
        out[:, 2] = a[:, 0] * b[:, 2] + a[:, 2] * b[:, 0]
        out[:, 3] = a[:, 1] * b[:, 1]
        out[:, 4] = a[:, 1] * b[:, 2] + a[:, 2] * b[:, 1]
        out[:, 5] = a[:, 2] * b[:, 2]
        return out

    def dd(self) -> np.ndarray:
        """|d|² (quadratic)."""
        out = self.zeros()
        out[:, 0] = self.xr**2 + self.yr**2 + 1.0
        out[:, 1] = 2.0 * self.xr / self.fx
        out[:, 2] = 2.0 * self.yr / self.fy
        out[:, 3] = 1.0 / self.fx**2
        out[:, 5] = 1.0 / self.fy**2
        return out

    def gd(self) -> np.ndarray:
        """g · d (quadratic)."""
        out = self.zeros()
        out[:, 0] = self.g0x * self.xr + self.g0y * self.yr
        out[:, 1] = (self.g0x + self.cz * self.xr) / self.fx
        out[:, 2] = (self.g0y + self.cz * self.yr) / self.fy
        out[:, 3] = self.cz / self.fx**2
        out[:, 5] = self.cz / self.fy**2
        return out

    def gg(self) -> np.ndarray:
        """|g|² (quadratic)."""
        out = self.zeros()
        out[:, 0] = self.g0x**2 + self.g0y**2
        out[:, 1] = 2.0 * self.g0x * self.cz / self.fx
        out[:, 2] = 2.0 * self.g0y * self.cz / self.fy
        out[:, 3] = (self.cz / self.fx) ** 2
        out[:, 5] = (self.cz / self.fy) ** 2
        return out


def _box_coefficients(
    P: _Poly, axes: np.ndarray, half: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Quadratic ``(n, 1, 6)``: |d|²; affine ``(n, 9, 6)``: D_i = d·a_i (i = 0..2), then
    per axis the slab bounds ``−h_i − g·a_i`` and ``h_i − g·a_i`` (``s D_i`` between)."""
    aff = np.empty((P.n, 9, 6))
    for i in range(3):
        w = axes[:, i, :]
        aff[:, i] = P.dot_d(w)
        G = P.dot_g(w)
        aff[:, 3 + 2 * i] = -G
        aff[:, 3 + 2 * i, 0] -= half[:, i]
        aff[:, 4 + 2 * i] = -G
        aff[:, 4 + 2 * i, 0] += half[:, i]
    return P.dd()[:, None, :], aff


def _tube_coefficients(
    P: _Poly, e: np.ndarray, hl: np.ndarray, ns: np.ndarray, ne: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Quadratic ``(n, 4, 6)``: A, Bn, C of the cylinder ``A s² − 2 Bn s + C <= 0`` and
    |d|²; affine ``(n, 4, 6)``: D, R of the two cut planes ``s D >= R``."""
    quad = np.empty((P.n, 4, 6))
    de = P.dot_d(e)
    ge = P.dot_g(e)
    dd = P.dd()
    quad[:, 0] = dd - P.mul(de, de)  # A = |d⊥|²
    quad[:, 1] = P.mul(ge, de) - P.gd()  # Bn = −g⊥·d⊥
    quad[:, 2] = P.gg() - P.mul(ge, ge)  # C = |g⊥|² − r²
    quad[:, 2, 0] -= r * r
    quad[:, 3] = dd
    aff = np.empty((P.n, 4, 6))
    # start plane through c − hl e, normal ns: (g + s d + hl e)·ns >= 0
    aff[:, 0] = P.dot_d(ns)
    aff[:, 1] = -P.dot_g(ns)
    aff[:, 1, 0] -= hl * np.einsum("ij,ij->i", e, ns)
    # end plane through c + hl e, normal ne: (g + s d − hl e)·ne <= 0
    aff[:, 2] = -P.dot_d(ne)
    aff[:, 3] = P.dot_g(ne)
    aff[:, 3, 0] -= hl * np.einsum("ij,ij->i", e, ne)
    return quad, aff


def _box_kernel(Qa: np.ndarray, Qq: np.ndarray) -> np.ndarray:
    """Chords (n, K) mm of boxes: affine quantities ``Qa (n, 9, K)``, ``Qq (n, 1, K)``."""
    lo = hi = None
    with np.errstate(divide="ignore", invalid="ignore"):
        for i in range(3):
            inv = np.divide(1.0, Qa[:, i])
            t1 = Qa[:, 3 + 2 * i] * inv
            t2 = np.multiply(Qa[:, 4 + 2 * i], inv, out=inv)
            a = np.fmin(t1, t2)
            b = np.fmax(t1, t2, out=t2)
            if lo is None:
                lo, hi = a, b
            else:
                np.fmax(lo, a, out=lo)
                np.fmin(hi, b, out=hi)
    assert lo is not None and hi is not None
    L = np.subtract(hi, lo, out=hi)
    np.maximum(L, 0.0, out=L)
    L *= np.sqrt(Qq[:, 0])
    return L


def _tube_kernel(Qa: np.ndarray, Qq: np.ndarray, dr2: np.ndarray | None) -> np.ndarray:
    """Chords (n, K) mm of tube pieces: ``Qq (n, 4, K)`` = A, Bn, C, |d|²;
    ``Qa (n, 4, K)`` = D, R of both planes; ``dr2 (n, 1)`` = r² − r_inner² (hollow) or
    ``None`` (solid)."""
    A, Bn, C = Qq[:, 0], Qq[:, 1], Qq[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = Bn * Bn
        disc -= A * C
        Ac = np.maximum(A, np.float32(1e-12))
        inv = np.divide(1.0, Ac, out=Ac)
        sq = np.sqrt(np.maximum(disc, 0.0))
        lo = (Bn - sq) * inv
        hi = np.add(Bn, sq, out=sq)
        hi *= inv
        for D, R in ((Qa[:, 0], Qa[:, 1]), (Qa[:, 2], Qa[:, 3])):
            t = R / D
            s = np.copysign(_BIG, D)
            np.fmax(lo, np.fmin(t, s), out=lo)
            np.fmin(hi, np.fmax(t, s, out=t), out=hi)
        L = hi - lo
        np.maximum(L, 0.0, out=L)
        if dr2 is not None:
            disc -= np.maximum(A, np.float32(1e-12)) * dr2
            sqi = np.sqrt(np.maximum(disc, 0.0, out=disc), out=disc)
            loi = np.fmax((Bn - sqi) * inv, lo)
            hii = np.fmin((Bn + sqi) * inv, hi)
            hii -= loi
            np.maximum(hii, 0.0, out=hii)
            L -= hii
            np.maximum(L, 0.0, out=L)
    L *= np.sqrt(Qq[:, 3])
    return L


def _chords_batches(st: _Set, g: _Group, sub: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Chord lengths of one group: list of ``(rows (n_b,) instance index, L (n_b, K))``."""
    M = _template(g.wu, g.wv, sub)
    K = M.shape[1]
    n = g.prim.size
    step = max(1, _BATCH_SAMPLES // K)
    out = []
    for s0 in range(0, n, step):
        rows = np.arange(s0, min(n, s0 + step))
        nb = rows.size
        # einsum, not matmul: BLAS worker threads spin and starve the caller on a busy
        # machine, and these products are small.
        Qq = np.einsum("im,mk->ik", g.quad[rows].reshape(-1, 6), M).reshape(nb, -1, K)
        Qa = np.einsum("im,mk->ik", g.aff[rows].reshape(-1, 3), M[:3]).reshape(nb, -1, K)
        if st.kind == "box":
            L = _box_kernel(Qa, Qq)
        else:
            assert st.r is not None and st.ri is not None
            pi = g.prim[rows]
            ri = st.ri[pi]
            dr2 = None
            if np.any(ri > 0):
                dr2 = (st.r[pi] ** 2 - ri**2).astype(np.float32)[:, None]
            L = _tube_kernel(Qa, Qq, dr2)
        out.append((rows, L))
    return out


# =========================================================================== rendering


class _Timer:
    def __init__(self) -> None:
        self.t = time.perf_counter()
        self.ms: dict[str, float] = {}

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + (now - self.t) * 1e3
        self.t = now


def _shift_mean(img: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """Mean of ``img`` translated by each ``shift (du, dv)`` px (content moves +shift).

    One correlation with a kernel holding the bilinear weights of all shifts (edges
    replicated), instead of one warp per shift.
    """
    r = int(np.ceil(np.abs(shifts).max(initial=0.0))) + 1
    size = 2 * r + 1
    kernel = np.zeros((size, size), np.float32)
    for du, dv in shifts:
        # dst(x) = src(x − δ): weight at kernel index (r − δv, r − δu), split bilinearly.
        y, x = r - dv, r - du
        y0, x0 = int(np.floor(y)), int(np.floor(x))
        fy, fx = y - y0, x - x0
        kernel[y0, x0] += (1 - fy) * (1 - fx)
        kernel[y0, x0 + 1] += (1 - fy) * fx
        kernel[y0 + 1, x0] += fy * (1 - fx)
        kernel[y0 + 1, x0 + 1] += fy * fx
    kernel /= np.float32(len(shifts))
    return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REPLICATE)


def _motion_samples(
    sub: np.ndarray, shifts: np.ndarray, full: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    """Sample offsets ``(m, 2)`` and weights ``(m,)`` (or None: equal) under motion.

    ``full``: every supersample offset at every shift (``m = n · S``; exact average).
    Otherwise each of the ``n`` offsets gets one shift: shift index
    ``floor(S · frac(k φ))`` (golden-ratio sequence, uncorrelated with the lattice
    axes), and each sample is weighted ``1 / (S · count(shift))`` so every shift that is
    sampled carries the same weight (all are sampled when ``n >= S``).
    """
    n, S = sub.shape[0], shifts.shape[0]
    if full or S == 1:
        return (sub[None, :, :] - shifts[:, None, :]).reshape(-1, 2), None
    golden = (math.sqrt(5.0) - 1.0) / 2.0
    idx = np.floor(S * ((np.arange(n) * golden + 0.5 / n) % 1.0)).astype(int)
    idx = np.minimum(idx, S - 1)
    count = np.bincount(idx, minlength=S)
    used = np.count_nonzero(count)
    w = (1.0 / (used * count[idx])).astype(np.float32)
    return sub - shifts[idx], w


def _map(value: Any, shape: tuple[int, int], name: str) -> np.ndarray:
    a = np.asarray(value)
    if a.shape != shape:
        raise _Error(f"{name} must have shape {shape} (height, width), got {a.shape}")
    a = a.astype(np.float32, copy=False)
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise _Error(f"{name} must be finite and >= 0 (mm)")
    return a


def _gauss(img: np.ndarray, sigma: float) -> np.ndarray:
    if sigma <= 0:
        return img
    return cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)


def _broad_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur with a broad kernel, computed on a downsampled copy."""
    h, w = img.shape
    f = int(min(16, max(1, sigma // 4)))
    if f == 1:
        return _gauss(img, sigma)
    small = cv2.resize(img, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA)
    small = _gauss(small, sigma / f)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


class _Space:
    """Supersample rays of a set of pixels: per material, summed chord lengths."""

    def __init__(self, pixels: np.ndarray, n_sub: int, n_image: int, weights: np.ndarray | None):
        self.pixels = pixels  # (n,) flat pixel indices
        self.n = pixels.size
        self.n_sub = n_sub
        self.weights = weights  # (n_sub,) float32 summing to 1, or None = equal
        #: flat pixel (or the off-image sentinel n_image) -> compact index, trash = n
        self.cmap = np.full(n_image + 1, self.n, dtype=np.int64)
        self.cmap[pixels] = np.arange(self.n)
        self.rays: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}

    def add(self, material: str, g: _Group, rows: np.ndarray, L: np.ndarray) -> None:
        """Add the chords ``L (n_b, K)`` of ``g``'s instances ``rows`` (contiguous)."""
        assert g.cidx is not None
        nz = np.flatnonzero(L)
        if nz.size == 0:
            return
        # nz = row * K + pixel * n_sub + sub, with K = pixels * n_sub
        q_i, s_i = np.divmod(nz, self.n_sub)
        ray = g.cidx[rows[0] :].reshape(-1)[q_i] * self.n_sub + s_i
        self.rays.setdefault(material, []).append((ray, L.reshape(-1)[nz]))

    def pixel_mean(self, per_ray: np.ndarray) -> np.ndarray:
        """``(n,)`` mean over each pixel's rays of ``per_ray (n, n_sub)``."""
        if self.weights is None:
            return per_ray.mean(axis=1)
        return per_ray @ self.weights

    def lengths(self) -> dict[str, np.ndarray]:
        """Per material, ``(n, n_sub)`` float32 summed chord length of every ray, mm."""
        out = {}
        size = (self.n + 1) * self.n_sub
        for mat, items in self.rays.items():
            ray = np.concatenate([r for r, _ in items])
            val = np.concatenate([v for _, v in items])
            Lm = np.bincount(ray, weights=val, minlength=size)[: self.n * self.n_sub]
            out[mat] = Lm.astype(np.float32).reshape(self.n, self.n_sub)
        return out


def _midpoint(shifts: np.ndarray) -> np.ndarray:
    n = shifts.shape[0]
    if n % 2:
        return shifts[n // 2]
    return 0.5 * (shifts[n // 2 - 1] + shifts[n // 2])


def _background_transmission(
    shape: tuple[int, int],
    energies: np.ndarray,
    background: BackgroundLike | None,
    iodine_mm: np.ndarray | None,
    params: XrayParams,
    shifts: np.ndarray | None,
) -> list[np.ndarray | None]:
    """Per energy, the ``(H, W)`` float32 transmission of the background (and iodine),
    averaged over the motion shifts that apply to it; ``None`` = 1 everywhere."""
    exps: list[np.ndarray | None] = [None] * energies.size
    if background is not None:
        water = _map(background.water_mm, shape, "background.water_mm")
        bone = _map(background.bone_mm, shape, "background.bone_mm")
        mu_w = mu_per_mm("water", energies)
        mu_b = mu_per_mm("bone_cortical", energies)
        for i in range(energies.size):
            exps[i] = water * np.float32(mu_w[i]) + bone * np.float32(mu_b[i])
    iod = None
    mu_i = np.zeros(energies.size)
    if iodine_mm is not None:
        iod = _map(iodine_mm, shape, "iodine_mm")
        # (μ/ρ) cm²/g × c mg/cm³ × 1e-3 g/mg / 10 mm/cm = 1/mm
        mu_i = get_material("iodine").mass_attenuation_cm2_g(energies)
        mu_i = mu_i * params.iodine_mg_per_ml * 1e-4
    move_bg = shifts is not None and params.motion_includes_background
    trans: list[np.ndarray | None] = []
    for i in range(energies.size):
        x = exps[i]
        if iod is not None and (shifts is None or move_bg):
            x = iod * np.float32(mu_i[i]) if x is None else x + iod * np.float32(mu_i[i])
        tr = None if x is None else np.exp(-x)
        if move_bg and tr is not None:
            assert shifts is not None
            tr = _shift_mean(tr, shifts)
        if shifts is not None and iod is not None and not move_bg:
            ti = _shift_mean(np.exp(-iod * np.float32(mu_i[i])), shifts)
            tr = ti if tr is None else tr * ti
        trans.append(tr)
    return trans


@dataclass
class _Objects:
    """What the object stage returns."""

    path_mm: dict[str, np.ndarray]
    label_mask: np.ndarray
    marker_chord_mm: np.ndarray


def _render_objects(
    carm: CArm,
    boxes: Sequence[Boxes],
    tubes: Sequence[Tubes],
    params: XrayParams,
    shifts: np.ndarray | None,
    trans: list[np.ndarray | None],
    p_rel: np.ndarray,
    timer: _Timer,
) -> _Objects:
    """Trace the boxes and tubes and write the object pixels of ``p_rel`` (in place).

    Pixels that a box window reaches ("marker pixels", space A) get
    ``marker_supersample²`` rays per pixel for every object there (the boxes and the
    tube pieces crossing them); all other pixels that a tube reaches (space B) get
    ``supersample²``. Chords of all primitives are summed per ray before the exponential.
    """
    H, W = carm.height, carm.width
    energies = params.spectrum.energies_kev
    weights = params.spectrum.weights.astype(np.float32)
    sub_lo = supersample_offsets(params.supersample, params.supersample_pattern)
    sub_hi = supersample_offsets(params.marker_supersample, params.supersample_pattern)
    if shifts is None:
        (sub_lo_all, w_lo), (sub_hi_all, w_hi) = (sub_lo, None), (sub_hi, None)
        lo_shift = hi_shift = np.zeros(2)
    else:
        full = params.motion_full_sampling
        sub_lo_all, w_lo = _motion_samples(sub_lo, shifts, full)
        sub_hi_all, w_hi = _motion_samples(sub_hi, shifts, full)
        lo_shift, hi_shift = shifts.min(axis=0), shifts.max(axis=0)

    sets = [_prepare_boxes(carm, b) for b in boxes if len(b)]
    sets += [_prepare_tubes(carm, t) for t in tubes if len(t)]
    sets = _merge_sets(sets)
    box_groups = [
        (st, g) for st in sets if st.kind == "box" for g in _windows(carm, st, lo_shift, hi_shift)
    ]
    tube_groups = [
        (st, g) for st in sets if st.kind == "tube" for g in _windows(carm, st, lo_shift, hi_shift)
    ]
    # Under motion the label mask comes from a separate pass at the exposure midpoint.
    label_groups: list[tuple[_Set, _Group]] = []
    sub_mid = sub_hi
    if shifts is not None:
        mid = _midpoint(shifts)
        sub_mid = sub_hi - mid[None, :]
        label_groups = [
            (st, g) for st in sets if st.kind == "box" for g in _windows(carm, st, mid, mid)
        ]
    raw: dict[int, np.ndarray] = {}
    mark_a = np.zeros(H * W + 1, dtype=bool)
    mark_b = np.zeros(H * W + 1, dtype=bool)
    for _, g in box_groups + label_groups:
        raw[id(g)] = _group_pixels(g, W, H)
        mark_a[raw[id(g)]] = True
    for _, g in tube_groups:
        raw[id(g)] = _group_pixels(g, W, H)
        mark_b[raw[id(g)]] = True
    mark_a[H * W] = False
    mark_b &= ~mark_a
    mark_b[H * W] = False
    space_a = _Space(np.flatnonzero(mark_a), sub_hi_all.shape[0], H * W, w_hi)
    space_b = _Space(np.flatnonzero(mark_b), sub_lo_all.shape[0], H * W, w_lo)
    hi_tube_groups: list[tuple[_Set, _Group]] = []
    for st, g in tube_groups:
        pix = raw[id(g)]
        g.cidx = space_b.cmap[pix]
        if space_a.n:
            sel = np.flatnonzero(np.any(mark_a[pix], axis=1))
            if sel.size:
                ga = _Group(g.prim[sel], g.u0[sel], g.v0[sel], g.wu, g.wv, g.quad[sel], g.aff[sel])
                ga.cidx = space_a.cmap[pix[sel]]
                hi_tube_groups.append((st, ga))
    for _, g in box_groups + label_groups:
        g.cidx = space_a.cmap[raw[id(g)]]
    timer.lap("windows")

    labels = _LabelSink(space_a.n)
    for space, sub_now, items in (
        (space_a, sub_hi_all, box_groups + hi_tube_groups),
        (space_b, sub_lo_all, tube_groups),
    ):
        for st, g in items:
            for rows, L in _chords_batches(st, g, sub_now):
                space.add(st.material, g, rows, L)
                if st.kind == "box" and shifts is None:
                    labels.add(st, g, rows, L, space.n_sub)
    for st, g in label_groups:
        for rows, L in _chords_batches(st, g, sub_mid):
            labels.add(st, g, rows, L, sub_mid.shape[0])
    timer.lap("chords")

    path_flat = {st.material: np.zeros(H * W, np.float32) for st in sets}
    p_flat = p_rel.reshape(-1)
    for space in (space_a, space_b):
        lengths = space.lengths()
        if not lengths:
            continue
        for mat, Lm in lengths.items():
            path_flat[mat][space.pixels] = space.pixel_mean(Lm)
        mus = {mat: mu_per_mm(mat, energies) for mat in lengths}
        obj = np.zeros(space.n, np.float32)
        for i, tr in enumerate(trans):
            expo = np.zeros((space.n, space.n_sub), np.float32)
            for mat, Lm in lengths.items():
                expo += np.float32(mus[mat][i]) * Lm
            t_obj = space.pixel_mean(np.exp(-expo, out=expo))
            bg = np.float32(1.0) if tr is None else tr.reshape(-1)[space.pixels]
            obj += weights[i] * bg * t_obj
        p_flat[space.pixels] = obj
    label_mask, marker = labels.images(space_a.pixels, H, W)
    timer.lap("transmission")
    return _Objects({m: pm.reshape(H, W) for m, pm in path_flat.items()}, label_mask, marker)


class _LabelSink:
    """Per marker pixel: the largest pixel-averaged box chord and that box's label."""

    def __init__(self, n: int):
        self.n = n
        self.c: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.lab: list[np.ndarray] = []

    def add(self, st: _Set, g: _Group, rows: np.ndarray, L: np.ndarray, n_sub: int) -> None:
        assert g.cidx is not None and st.labels is not None
        per_pix = L.reshape(rows.size, -1, n_sub).sum(axis=2) * np.float32(1.0 / n_sub)
        hit = np.flatnonzero(per_pix)
        if hit.size:
            r_i, p_i = np.divmod(hit, per_pix.shape[1])
            self.c.append(g.cidx[rows[r_i], p_i])
            self.v.append(per_pix.reshape(-1)[hit])
            self.lab.append(st.labels[g.prim[rows[r_i]]])

    def images(self, pixels: np.ndarray, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
        """``(label_mask (H, W) int32, marker_chord_mm (H, W) float32)``."""
        label_mask = np.zeros(H * W, np.int32)
        marker = np.zeros(H * W, np.float32)
        if self.c:
            ci = np.concatenate(self.c)
            vals = np.concatenate(self.v)
            labs = np.concatenate(self.lab)
            best = np.zeros(self.n + 1, np.float32)
            np.maximum.at(best, ci, vals)
            win = (vals >= best[ci]) & (ci < self.n)
            lab_cmp = np.zeros(self.n + 1, np.int32)
            lab_cmp[ci[win]] = labs[win]
            label_mask[pixels] = lab_cmp[: self.n]
            marker[pixels] = best[: self.n]
        return label_mask.reshape(H, W), marker.reshape(H, W)


def render(
    carm: CArm,
    *,
    boxes: Sequence[Boxes] = (),
    tubes: Sequence[Tubes] = (),
    background: BackgroundLike | None = None,
    iodine_mm: np.ndarray | None = None,
    params: XrayParams | None = None,
    rng: np.random.Generator | None = None,
    motion_shifts_px: np.ndarray | None = None,
) -> RenderResult:
    """Render one fluoroscopy frame (see the module docstring for the model).

    Args:
        carm: the C-arm (image size, intrinsics); objects are in its X-ray source frame.
        boxes: box sets (markers), X-ray source frame, mm.
        tubes: tube sets (stent wires, catheters), X-ray source frame, mm.
        background: object with ``water_mm`` and ``bone_mm`` ``(H, W)`` path length maps
            (mm); ``None`` = air (and then no scatter).
        iodine_mm: ``(H, W)`` path length (mm) through contrast-filled blood at
            ``params.iodine_mg_per_ml`` (the blood itself belongs in ``water_mm``).
        params: acquisition parameters (default :class:`XrayParams`).
        rng: random generator for the quantum and electronic noise; ``None`` = the
            noise-free expectation.
        motion_shifts_px: ``(S, 2)`` image-plane displacements ``(du, dv)`` (px) of the
            scene at ``S`` equally long sub-exposures; the primary transmission is their
            average (:func:`motion_shifts_from_velocity` makes them from a velocity).
            The objects and the iodine map move, the background too unless
            ``params.motion_includes_background`` is off. In object pixels the
            background's shift-average multiplies the objects' shift-average (exact for a
            background that is smooth over the motion range). The label mask is at the
            exposure midpoint (the middle shift, or the mean of the two middle ones).

    Returns:
        The :class:`RenderResult`.
    """
    timer = _Timer()
    params = XrayParams() if params is None else params
    H, W = carm.height, carm.width
    energies = params.spectrum.energies_kev
    weights = params.spectrum.weights.astype(np.float32)
    shifts = None
    if motion_shifts_px is not None:
        shifts = np.asarray(motion_shifts_px, dtype=float).reshape(-1, 2)
        if shifts.shape[0] == 0 or not np.all(np.isfinite(shifts)):
            raise _Error("motion_shifts_px must be a non-empty finite (S, 2) array")
    for b in boxes:
        if not isinstance(b, Boxes):
            raise _Error(f"boxes must hold Boxes, got {type(b).__name__}")
    for t in tubes:
        if not isinstance(t, Tubes):
            raise _Error(f"tubes must hold Tubes, got {type(t).__name__}")

    # Relative primary transmission p_rel = Σ_E w_E B_E <T_objects,E>.
    trans = _background_transmission((H, W), energies, background, iodine_mm, params, shifts)
    if all(t is None for t in trans):
        p_rel = np.ones((H, W), np.float32)
    else:
        p_rel = np.zeros((H, W), np.float32)
        for i, tr in enumerate(trans):
            p_rel += weights[i] * (np.float32(1.0) if tr is None else tr)
    timer.lap("background")
    obj = _render_objects(carm, boxes, tubes, params, shifts, trans, p_rel, timer)

    # Dose (fixed N0 or automatic exposure control) and scatter.
    if params.aec_quanta is not None:
        region = p_rel[H // 4 : H - H // 4, W // 4 : W - W // 4]
        n0 = params.aec_quanta / max(float(region.mean()), 1e-12)
    else:
        n0 = float(params.photons_per_pixel)
    primary = p_rel * np.float32(n0)
    if background is not None and params.scatter_fraction > 0:
        scatter = _broad_blur(primary, params.scatter_sigma_px)
        scatter *= np.float32(params.scatter_fraction)
        expected = primary + scatter
    else:
        scatter = np.zeros_like(primary)
        expected = primary
    timer.lap("scatter")

    # Quantum noise, detector blur, electronic noise, log, quantisation.
    floor = np.float32(params.min_quanta)
    clean = _gauss(expected, params.detector_blur_sigma_px)
    # float32 log (relative error ~1e-7), returned as float64
    attenuation = (-np.log(np.maximum(clean, floor) * np.float32(1.0 / n0))).astype(np.float64)
    counts = None
    if rng is not None:
        counts = _quantum_noise(expected, rng, params.gaussian_above_quanta)
        timer.lap("noise")
        signal = _gauss(counts, params.detector_blur_sigma_px)
        if params.electronic_noise_sigma > 0:
            read = rng.standard_normal(signal.shape, dtype=np.float32)
            signal = signal + read * np.float32(params.electronic_noise_sigma)
        timer.lap("blur")
        att_img = -np.log(np.maximum(signal, floor) * np.float32(1.0 / n0))
    else:
        att_img = attenuation
    top = np.float32(2**params.bits - 1)
    image = np.rint(np.clip(att_img * params.scale, 0.0, top)).astype(np.uint16)
    timer.lap("log_quantise")
    return RenderResult(
        image=image,
        attenuation=attenuation,
        label_mask=obj.label_mask,
        marker_chord_mm=obj.marker_chord_mm,
        primary=primary,
        scatter=scatter,
        counts=counts,
        path_mm=obj.path_mm,
        n0=n0,
        log_scale=params.scale,
        timings_ms=dict(timer.ms),
    )


def _quantum_noise(
    expected: np.ndarray, rng: np.random.Generator, gaussian_above: float | None
) -> np.ndarray:
    """Detected quanta ``(H, W)`` float32 for the expected quanta ``expected``.

    Exact Poisson where ``expected < gaussian_above`` (everywhere if ``None``), the
    Gaussian ``λ + √λ · z`` (same mean and variance, clipped at 0) elsewhere.
    """
    if gaussian_above is None:
        return rng.poisson(expected).astype(np.float32)
    z = rng.standard_normal(expected.shape, dtype=np.float32)
    counts = np.sqrt(expected)
    counts *= z
    counts += expected
    np.maximum(counts, 0.0, out=counts)
    low = np.flatnonzero(expected < gaussian_above)
    if low.size:
        counts.reshape(-1)[low] = rng.poisson(expected.reshape(-1)[low])
    return counts
