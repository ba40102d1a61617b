"""Batching of the primitives into pixel windows, and the chords of one window batch.

Every primitive (a box, a ball, or one straight piece of a tube) is evaluated only in a small
pixel window around its projection (:func:`_windows`). Windows of the same padded size
(:data:`_SIZES`; larger primitives are tiled in windows of 32 px) form a group: within a
group every quantity the chord needs is a polynomial of degree <= 2 in the sample's pixel
offset, so one float32 product of the per-window coefficients
(:mod:`.chord_kernels`) with a fixed monomial table (:func:`_template`) evaluates them
all (:func:`_chords_batches`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from stent_instantiation.geometry.carm import CArm
from stent_instantiation.sim.xray.chord_kernels import (
    _ball_coefficients,
    _ball_kernel,
    _box_coefficients,
    _box_kernel,
    _Poly,
    _tube_coefficients,
    _tube_kernel,
)
from stent_instantiation.sim.xray.primitives import Balls, Boxes, Tubes

#: Padded window sizes (pixels per side); larger primitives are split into tiles of 32.
_SIZES = np.array([1, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20, 24, 32])
_TILE = 32
#: Samples per batch (memory bound: ~10 float32 quantities per sample).
_BATCH_SAMPLES = 1 << 17


@dataclass
class _Set:
    """One primitive set prepared for rendering (float64, per primitive).

    A set with ``labels`` (boxes, balls, labelled tubes) is a marker set: traced in the
    marker pixels and written to the label mask.
    """

    kind: str  # "box", "ball" or "tube"
    material: str
    center: np.ndarray  # (m, 3)
    bbox: np.ndarray  # (m, 4) umin, umax, vmin, vmax (pixels, static)
    axes: np.ndarray | None = None  # box (m, 3, 3)
    half: np.ndarray | None = None  # box (m, 3)
    labels: np.ndarray | None = None  # box, ball, labelled tube (m,)
    e: np.ndarray | None = None  # tube axis (m, 3)
    hl: np.ndarray | None = None  # tube half length (m,)
    ns: np.ndarray | None = None  # tube start normal (m, 3)
    ne: np.ndarray | None = None  # tube end normal (m, 3)
    r: np.ndarray | None = None  # tube outer radius, ball radius (m,)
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
        labels=t.labels,
    )


def _tangent_slopes(c: np.ndarray, r: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest ``x_axis / z`` over balls (centres ``c (m, 3)``, radii ``(m,)``).

    The planes ``x_axis = k z`` tangent to a ball: ``(c_a − k c_z)² = r² (1 + k²)``.
    """
    ca, cz = c[:, axis], c[:, 2]
    a = cz * cz - r * r  # > 0: every ball is in front of the source
    root = r * np.sqrt(np.maximum(ca * ca + a, 0.0))
    return (ca * cz - root) / a, (ca * cz + root) / a


def _prepare_balls(carm: CArm, b: Balls) -> _Set:
    fx, fy = carm.f_px
    cu, cv = carm.principal_point_px
    r = np.asarray(b.radius_mm)
    ulo, uhi = _tangent_slopes(b.centers, r, 0)
    vlo, vhi = _tangent_slopes(b.centers, r, 1)
    pad = 1e-3  # px, float rounding
    bbox = np.column_stack(
        [fx * ulo + cu - pad, fx * uhi + cu + pad, fy * vlo + cv - pad, fy * vhi + cv + pad]
    )
    return _Set("ball", b.material, b.centers, bbox, r=r, labels=b.labels)


def _merge_sets(sets: Sequence[_Set]) -> list[_Set]:
    """Concatenate sets of the same kind, material and labelling (fewer, larger batches)."""
    by_key: dict[tuple[str, str, bool], list[_Set]] = {}
    for st in sets:
        by_key.setdefault((st.kind, st.material, st.labels is None), []).append(st)
    out = []
    for (kind, material, _), items in by_key.items():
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
    """Pixel windows of every primitive of ``st``, grouped by padded size.

    Each window covers the primitive's bounding box swept from ``shift_lo`` to
    ``shift_hi`` (px), padded to :data:`_SIZES` (tiled above 32 px), with its polynomial
    coefficients about its reference pixel.
    """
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
    elif st.kind == "ball":
        assert st.r is not None
        quad, aff = _ball_coefficients(P, st.r[prim])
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
        if st.kind == "ball":
            out.append((rows, _ball_kernel(Qq)))
            continue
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
