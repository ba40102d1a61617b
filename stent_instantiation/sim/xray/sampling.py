"""Where the rays of a pixel go: supersample patterns and motion sub-exposures.

A pixel is the mean of ``s²`` rays at the offsets of :func:`supersample_offsets`; under
motion the scene moves by one shift per sub-exposure (:func:`motion_shifts_from_velocity`)
and each ray is traced at one (or every) shift (:func:`_motion_samples`). Smooth images
(the background, the iodine map) are averaged over the shifts with one correlation
(:func:`_shift_mean`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from stent_instantiation.sim.xray.primitives import _Error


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


def _midpoint(shifts: np.ndarray) -> np.ndarray:
    """Exposure midpoint ``(2,)``: the middle shift, or the mean of the two middle ones."""
    n = shifts.shape[0]
    if n % 2:
        return shifts[n // 2]
    return 0.5 * (shifts[n // 2 - 1] + shifts[n // 2])
