"""Detector and display artefacts of real fluoroscopy, on the attenuation image.

Each function takes and returns an ``(H, W)`` float64 attenuation image ``A`` (the
simulator's log image over its grey levels per unit attenuation; brighter = more
attenuation) and draws its parameters from ``rng``:

- :func:`collimate`: collimator blades (1–4 straight edges) or an iris (circular field).
  Beyond the edge the primary is attenuated by ``exp(-ΔA)``, ``ΔA`` 1–6 (lead blades, or
  semi-transparent wedge filters at the low end), and a residual scatter of 1–10 % of the
  open field's median transmission fills in; the edge is soft (Gaussian penumbra,
  sigma 1–6 px). Keep-out pixels stay inside the open field.
- :func:`vignette`: image-intensifier vignetting, ``ΔA = a (r / r_max)^k`` with
  ``a`` 0.05–0.35 (transmission falling to 70–95 % at the rim), ``k`` 2–4, centre within
  10 % of the image centre.
- :func:`grid_lines`: anti-scatter grid lines sampled by the pixel grid: a cosine of
  0.3–0.5 cycles/px (a 40–80 lines/cm grid is finer than the pixels and aliases; near
  0.5 cycles/px the alias beats into a slow moiré), amplitude 0.002–0.02 attenuation units,
  along rows or columns, tilted by up to 2°.
- :func:`lag`: detector lag (or recursive frame averaging): the transmission is
  ``(1 - f) T + f T_previous`` with ``f`` in ``fraction``; without a previous frame, a copy
  of the frame shifted by 1–6 px (the patient or the table moved).
- :func:`edge_enhance`: display edge enhancement (unsharp mask)
  ``A + g (A - G_k * A)``, Gaussian kernel of ``k`` px (odd, in ``kernel_px``), gain
  ``g`` in ``gain``.
- :func:`dead_pixels`: 5–200 isolated dead pixels and 0–3 dead columns or rows (whole or a
  part), stuck at 0 or at the maximum grey level (on the stored grey levels).

May import: numpy, scipy and OpenCV.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.special import erf

#: Inward normals of the four image sides (left, right, top, bottom), ``(u, v)``.
_SIDES = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def _grid(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``(u, v)`` pixel coordinates ``(H, W)`` (column, row)."""
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]]
    return u.astype(float), v.astype(float)


def _soft_step(distance_px: np.ndarray, sigma_px: float) -> np.ndarray:
    """``0.5 (1 + erf(d / (√2 σ)))``: 0 inside the field, 1 well beyond the edge."""
    return 0.5 * (1.0 + erf(distance_px / (math.sqrt(2.0) * sigma_px)))


def collimate(
    att: np.ndarray, rng: np.random.Generator, keep_out_uv: np.ndarray | None = None
) -> np.ndarray:
    """Collimator blades or an iris (module docstring), keeping ``keep_out_uv`` open."""
    H, W = att.shape
    u, v = _grid((H, W))
    sigma = rng.uniform(1.0, 6.0)
    keep = np.zeros((0, 2)) if keep_out_uv is None else np.asarray(keep_out_uv, float)
    margin = 3.0 * sigma + 10.0
    if rng.random() < 0.3:  # iris
        c = np.array([W, H]) * (0.5 + rng.uniform(-0.1, 0.1, 2))
        radius = rng.uniform(0.45, 0.75) * min(W, H)
        if keep.size:
            radius = max(radius, float(np.linalg.norm(keep - c, axis=1).max()) + margin)
        dist = np.hypot(u - c[0], v - c[1]) - radius
    else:
        dist = np.full((H, W), -np.inf)
        sides = rng.choice(4, size=int(rng.integers(1, 5)), replace=False)
        for side in sides:
            # inward normal of the blade edge, tilted by up to 15 degrees; the edge is
            # the line n . (p - origin) = depth, origin the middle of that image side
            tilt = rng.uniform(-math.radians(15.0), math.radians(15.0))
            c, s = math.cos(tilt), math.sin(tilt)
            n0 = _SIDES[int(side)]
            n = np.array([c * n0[0] - s * n0[1], s * n0[0] + c * n0[1]])
            extent = W if n0[0] != 0 else H
            origin = 0.5 * np.array([W - 1.0, H - 1.0]) * (1.0 - n0)
            depth = rng.uniform(0.0, 0.25) * extent
            if keep.size:
                depth = min(depth, float(((keep - origin) @ n).min()) - margin)
            d = depth - ((u - origin[0]) * n[0] + (v - origin[1]) * n[1])
            dist = np.maximum(dist, d)
    m = _soft_step(dist, sigma)
    T = np.exp(-att)
    open_field = m < 0.5
    median = float(np.median(T[open_field])) if open_field.any() else float(np.median(T))
    blade = math.exp(-rng.uniform(1.0, 6.0))
    residual = rng.uniform(0.01, 0.1) * median
    out = T * (1.0 - m * (1.0 - blade)) + m * residual
    return -np.log(np.maximum(out, 1e-12))


def vignette(att: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Image-intensifier vignetting: a smooth radial rise of the attenuation."""
    H, W = att.shape
    u, v = _grid((H, W))
    c = np.array([W - 1, H - 1]) * (0.5 + rng.uniform(-0.1, 0.1, 2))
    r = np.hypot(u - c[0], v - c[1]) / (0.5 * math.hypot(W, H))
    return att + rng.uniform(0.05, 0.35) * r ** rng.uniform(2.0, 4.0)


def grid_lines(att: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Anti-scatter grid lines: a faint near-Nyquist cosine (with its moiré)."""
    H, W = att.shape
    u, v = _grid((H, W))
    tilt = rng.uniform(-math.radians(2.0), math.radians(2.0))
    coord = u if rng.random() < 0.5 else v
    other = v if coord is u else u
    phase = coord * math.cos(tilt) + other * math.sin(tilt)
    freq = rng.uniform(0.3, 0.5)
    amp = rng.uniform(0.002, 0.02)
    return att + amp * np.cos(2.0 * math.pi * freq * phase + rng.uniform(0.0, 2 * math.pi))


def lag(
    att: np.ndarray,
    rng: np.random.Generator,
    previous: np.ndarray | None,
    fraction: tuple[float, float],
) -> np.ndarray:
    """Detector lag: a fraction of the previous frame's transmission (or a shifted self)."""
    f = rng.uniform(*fraction)
    if previous is None:
        angle = rng.uniform(0.0, 2.0 * math.pi)
        shift = rng.uniform(1.0, 6.0)
        M = np.float32([[1, 0, shift * math.cos(angle)], [0, 1, shift * math.sin(angle)]])
        previous = cv2.warpAffine(
            att,
            M,
            (att.shape[1], att.shape[0]),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
    T = (1.0 - f) * np.exp(-att) + f * np.exp(-previous)
    return -np.log(np.maximum(T, 1e-12))


def edge_enhance(
    att: np.ndarray,
    rng: np.random.Generator,
    kernel_px: tuple[int, int],
    gain: tuple[float, float],
) -> np.ndarray:
    """Unsharp mask ``A + g (A - G_k * A)`` with an odd Gaussian kernel of ``k`` px."""
    lo, hi = (int(kernel_px[0]) - 1) // 2, (int(kernel_px[1]) - 1) // 2
    k = 2 * int(rng.integers(lo, hi + 1)) + 1
    g = rng.uniform(*gain)
    blur = cv2.GaussianBlur(att, (k, k), 0, borderType=cv2.BORDER_REFLECT)
    return att + g * (att - blur)


def dead_pixels(image: np.ndarray, rng: np.random.Generator, max_value: int) -> np.ndarray:
    """Dead pixels and lines stuck at 0 or ``max_value``, on grey levels ``(H, W)``."""
    out = image.copy()
    H, W = out.shape
    n = int(rng.integers(5, 201))
    rows, cols = rng.integers(0, H, n), rng.integers(0, W, n)
    out[rows, cols] = np.where(rng.random(n) < 0.5, 0, max_value)
    for _ in range(int(rng.integers(0, 4))):
        value = 0 if rng.random() < 0.5 else max_value
        along_rows = rng.random() < 0.5
        size = W if along_rows else H
        start = int(rng.integers(0, size // 2)) if rng.random() < 0.5 else 0
        stop = size if rng.random() < 0.5 else int(rng.integers(start + 1, size + 1))
        if along_rows:
            out[int(rng.integers(0, H)), start:stop] = value
        else:
            out[start:stop, int(rng.integers(0, W))] = value
    return out
