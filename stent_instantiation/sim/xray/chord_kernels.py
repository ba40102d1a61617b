"""The batched float32 chords: per-window polynomial coefficients and the chord kernels.

Quantities are polynomials in the sample offset ``(p, q)`` from the window's reference
pixel: coefficient vectors ``(n, 6)`` over ``[1, p, q, p², pq, q²]``. With the reference
ray direction ``d0 = (xr, yr, 1)``: ``d = d0 + (p / fx, q / fy, 0)``, and the ray's offset
from the primitive centre ``c`` at the centre's depth, ``g = cz d − c``, is
``(g0x + cz p / fx, g0y + cz q / fy, 0)``. A point of the ray is ``c + g + s d`` (``s``:
depth beyond ``cz``, mm). :func:`_box_coefficients`, :func:`_ball_coefficients` and
:func:`_tube_coefficients` build the coefficients of the slab, sphere and cylinder
quantities; :func:`_box_kernel`, :func:`_ball_kernel` and :func:`_tube_kernel` turn their
values at every sample into chord lengths (mm), in a few dozen vector operations, so that
overlapping primitives sum exactly per ray.
"""

from __future__ import annotations

import numpy as np

_BIG = np.float32(1e30)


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
        """The affine polynomial ``d · w`` (``w (n, 3)``: one vector per window)."""
        out = self.zeros()
        out[:, 0] = self.xr * w[:, 0] + self.yr * w[:, 1] + w[:, 2]
        out[:, 1] = w[:, 0] / self.fx
        out[:, 2] = w[:, 1] / self.fy
        return out

    def dot_g(self, w: np.ndarray) -> np.ndarray:
        """The affine polynomial ``g · w`` (``w (n, 3)``: one vector per window)."""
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
        """The quadratic polynomial ``g · d``."""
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
    """Coefficients of the slab quantities of boxes (``axes (n, 3, 3)``, ``half (n, 3)``).

    Returns:
        ``(quad (n, 1, 6), aff (n, 9, 6))``: quadratic ``|d|²``; affine ``D_i = d·a_i``
        (i = 0..2), then per axis the slab bounds ``−h_i − g·a_i`` and ``h_i − g·a_i``
        (``s D_i`` lies between them inside the box).
    """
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


def _ball_coefficients(P: _Poly, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of the sphere quantities of balls (radii ``r (n,)``, mm).

    The ray point ``c + g + s d`` is inside the ball where ``|g + s d|² <= r²``, i.e.
    ``A s² + 2 B s + C <= 0``.

    Returns:
        ``(quad (n, 3, 6), aff (n, 0, 6))``: quadratic ``A = |d|²``, ``B = g·d`` and
        ``C = |g|² − r²``; no affine quantities.
    """
    quad = np.empty((P.n, 3, 6))
    quad[:, 0] = P.dd()
    quad[:, 1] = P.gd()
    quad[:, 2] = P.gg()
    quad[:, 2, 0] -= r * r
    return quad, np.empty((P.n, 0, 6))


def _tube_coefficients(
    P: _Poly, e: np.ndarray, hl: np.ndarray, ns: np.ndarray, ne: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of the cylinder and cut-plane quantities of tube pieces.

    Returns:
        ``(quad (n, 4, 6), aff (n, 4, 6))``: quadratic ``A, Bn, C`` of the cylinder
        ``A s² − 2 Bn s + C <= 0`` and ``|d|²``; affine ``D, R`` of the two cut planes
        ``s D >= R``.
    """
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


def _ball_kernel(Qq: np.ndarray) -> np.ndarray:
    """Chords ``(n, K)`` mm of balls: ``Qq (n, 3, K)`` = A, B, C of the sphere.

    The root interval of ``A s² + 2 B s + C`` has length ``2 sqrt(B² − A C) / A`` in
    ``s``; times ``|d| = sqrt(A)`` that is ``2 sqrt(B² − A C) / sqrt(A)`` mm.
    """
    A, B, C = Qq[:, 0], Qq[:, 1], Qq[:, 2]
    disc = B * B
    disc -= A * C
    np.maximum(disc, 0.0, out=disc)
    disc /= A
    L = np.sqrt(disc, out=disc)
    L *= np.float32(2.0)
    return L


def _tube_kernel(Qa: np.ndarray, Qq: np.ndarray, dr2: np.ndarray | None) -> np.ndarray:
    """Chords ``(n, K)`` mm of tube pieces.

    ``Qq (n, 4, K)`` = A, Bn, C, |d|²; ``Qa (n, 4, K)`` = D, R of both planes;
    ``dr2 (n, 1)`` = r² − r_inner² (hollow) or ``None`` (solid).
    """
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
