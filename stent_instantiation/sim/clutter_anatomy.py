"""Anatomy that real FEVAR frames show and the background bank lacks, as path maps.

- calcified plaque (:func:`plaque_map`): bone-equivalent patches 1–8 mm long (each 1–3
  overlapping ellipsoids, 1–4 mm thick along the beam) along the walls of a vessel-like
  curve (3–12 mm radius: iliac artery to aorta), as an extra cortical-bone path map (mm).
- contrast-filled branch vessels (:func:`vessel_map`): tapering curvy tubes 2–8 mm in
  diameter at the root (tapering to 40–70 %), with 0–3 side branches of 40–70 % of the
  local radius, as a path map through contrast-filled blood (mm, the renderer's
  ``iodine_mm``; the ``iodine`` material is elemental iodine, not contrast).

Both are seen in the local parallel approximation (each segment or patch with the
magnification of its own depth).

May import: ``sim.clutter_geometry``, numpy.
"""

from __future__ import annotations

import math

import numpy as np

from stent_instantiation.sim.clutter_geometry import (
    TRIES,
    ViewGeometry,
    entering_curve,
    random_curve,
    random_heading,
    rotate2,
    slab_depth,
)


def _window(geo: ViewGeometry, uv: np.ndarray, pad: float) -> tuple[slice, slice] | None:
    lo = np.floor(uv.min(axis=0) - pad).astype(int)
    hi = np.ceil(uv.max(axis=0) + pad).astype(int) + 1
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [geo.width, geo.height])
    if np.any(hi <= lo):
        return None
    return slice(lo[1], hi[1]), slice(lo[0], hi[0])


def _lateral_grid(
    geo: ViewGeometry, win: tuple[slice, slice], z_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Lateral source-frame coordinates (mm) at depth ``z_mm`` of a window's pixel centres."""
    rows = np.arange(win[0].start, win[0].stop)
    cols = np.arange(win[1].start, win[1].stop)
    x = (cols - geo.pp_px[0]) / geo.f_px[0] * z_mm
    y = (rows - geo.pp_px[1]) / geo.f_px[1] * z_mm
    return np.meshgrid(x, y)


def _add_tube_path(
    geo: ViewGeometry,
    out: np.ndarray,
    points: np.ndarray,
    radii: np.ndarray,
    combine: np.ndarray | None = None,
) -> None:
    """Add the chord (mm) through a tapering tube along ``points (n, 3)`` to ``out (H, W)``.

    Each segment is a capsule seen in the local parallel approximation; a tube's segments
    are combined by maximum (no double counting at the joints), ``out`` gets the sum.
    With ``combine`` (an ``(H, W)`` canvas) the tube is max-combined into it instead (the
    branches of one vessel tree share a lumen at their junctions).
    """
    canvas = np.zeros_like(out) if combine is None else combine
    for i in range(len(points) - 1):
        a, b = points[i], points[i + 1]
        z = 0.5 * (a[2] + b[2])
        r_max = max(radii[i], radii[i + 1])
        uv = geo.project(np.stack([a, b]))
        win = _window(geo, uv, r_max * float(geo.px_per_mm(z)) + 2.0)
        if win is None:
            continue
        X, Y = _lateral_grid(geo, win, z)
        a2, b2 = a[:2] * z / a[2], b[:2] * z / b[2]
        ab = b2 - a2
        t = np.clip(((X - a2[0]) * ab[0] + (Y - a2[1]) * ab[1]) / max(ab @ ab, 1e-12), 0, 1)
        rho2 = (X - a2[0] - t * ab[0]) ** 2 + (Y - a2[1] - t * ab[1]) ** 2
        rad = radii[i] + t * (radii[i + 1] - radii[i])
        e = (b - a) / np.linalg.norm(b - a)
        d = 0.5 * (a + b) / np.linalg.norm(0.5 * (a + b))
        sin_t = max(float(np.linalg.norm(np.cross(e, d))), 0.25)
        chord = 2.0 * np.sqrt(np.maximum(rad**2 - rho2, 0.0)) / sin_t
        np.maximum(canvas[win], chord, out=canvas[win])
    if combine is None:
        out += canvas


def vessel_map(
    rng: np.random.Generator,
    geo: ViewGeometry,
    count: int,
    diameter_mm: tuple[float, float],
    slab_mm: float,
) -> np.ndarray | None:
    """``(H, W)`` path (mm) through 1..``count`` contrast-filled branch vessel trees."""
    out = np.zeros((geo.height, geo.width))
    for _ in range(int(rng.integers(1, count + 1))):
        for _ in range(TRIES):
            r0 = 0.5 * rng.uniform(*diameter_mm)
            z0 = slab_depth(rng, geo, 0.6 * slab_mm)
            start = geo.lift(geo.anchor(rng, 0.15), z0)[0]
            length = rng.uniform(40.0, 160.0)
            trunk = random_curve(
                rng,
                start,
                random_heading(rng, geo, 0.0),
                length,
                rng.uniform(0.01, 0.04),
                step_mm=2.0,
            )
            branches = [(trunk, r0 * np.linspace(1.0, rng.uniform(0.4, 0.7), len(trunk)))]
            for _ in range(int(rng.integers(0, 4))):
                i = int(rng.integers(1, len(trunk) - 1))
                tan = trunk[i + 1, :2] - trunk[i - 1, :2]
                ang = rng.uniform(math.radians(30), math.radians(80)) * rng.choice([-1.0, 1.0])
                head = rotate2(tan / np.linalg.norm(tan), ang)
                rb = branches[0][1][i] * rng.uniform(0.4, 0.7)
                pts = random_curve(rng, trunk[i], head, rng.uniform(15.0, 60.0), 0.03, step_mm=2.0)
                branches.append((pts, rb * np.linspace(1.0, 0.5, len(pts))))
            if all(geo.clear(p, float(r.max())) for p, r in branches):
                if any(geo.inside(geo.project(p)).any() for p, _ in branches):
                    tree = np.zeros_like(out)
                    for p, r in branches:
                        _add_tube_path(geo, out, p, r, combine=tree)
                    out += tree
                    break
    return out.astype(np.float32) if out.any() else None


def _add_ellipsoid_path(
    geo: ViewGeometry,
    out: np.ndarray,
    centre: np.ndarray,
    direction: np.ndarray,
    semi_mm: tuple[float, float, float],
) -> None:
    """Max-combine into ``out`` the chord (mm) through an ellipsoid seen along the beam.

    ``semi_mm``: (along ``direction`` (2,) in the image plane, across it, along the beam).
    """
    a, b, c = semi_mm
    uv = geo.project(centre[None])
    win = _window(geo, uv, max(a, b) * float(geo.px_per_mm(centre[2])) + 2.0)
    if win is None:
        return
    X, Y = _lateral_grid(geo, win, centre[2])
    dx, dy = X - centre[0], Y - centre[1]
    p = (dx * direction[0] + dy * direction[1]) / a
    q = (-dx * direction[1] + dy * direction[0]) / b
    chord = 2.0 * c * np.sqrt(np.maximum(1.0 - p * p - q * q, 0.0))
    np.maximum(out[win], chord, out=out[win])


def plaque_map(
    rng: np.random.Generator,
    geo: ViewGeometry,
    size_mm: tuple[float, float],
    slab_mm: float,
) -> np.ndarray | None:
    """``(H, W)`` cortical-bone path (mm) of calcified plaque along one vessel-like curve."""
    out = np.zeros((geo.height, geo.width))
    radius = rng.uniform(3.0, 12.0)
    for _ in range(TRIES):  # a curve with at least 40 mm on the image
        z0 = slab_depth(rng, geo, 0.6 * slab_mm)
        bend = rng.uniform(0.002, 0.015)
        curve = entering_curve(rng, geo, z0, rng.uniform(20.0, 120.0), bend, 0.7)
        seen = np.flatnonzero(geo.inside(geo.project(curve[1:-1]))) + 1
        if seen.size >= 40:
            break
    else:
        return None
    for _ in range(int(rng.integers(6, 41))):
        i = int(rng.choice(seen))
        tan = curve[i + 1, :2] - curve[i - 1, :2]
        tan /= np.linalg.norm(tan)
        normal = np.array([-tan[1], tan[0], 0.0])
        side = rng.choice([-1.0, 1.0]) if rng.random() < 0.8 else rng.uniform(-1.0, 1.0)
        centre = curve[i] + 0.9 * radius * side * normal
        length = rng.uniform(*size_mm)
        if not geo.clear(centre[None], length):
            continue
        patch = np.zeros_like(out)
        for _ in range(int(rng.integers(1, 4))):  # irregular: 1-3 overlapping lobes
            shift = np.clip(rng.normal(0.0, 0.2 * length, 2), -0.25 * length, 0.25 * length)
            off = centre + np.append(shift, 0.0)
            a = 0.5 * length * rng.uniform(0.5, 1.0)
            b = min(a, 0.5 * rng.uniform(0.5, 3.0))
            c = 0.5 * rng.uniform(1.0, 4.0)
            direction = rotate2(tan[:2], rng.normal(0.0, 0.3))
            _add_ellipsoid_path(geo, patch, off, direction, (a, b, c))
        out += patch
    return out.astype(np.float32) if out.any() else None
