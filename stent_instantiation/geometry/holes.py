"""Fenestration and scallop shapes on the graft surface, in unrolled coordinates.

A point of the graft surface is addressed by its height ``z`` (mm, graft frame) and angle
``theta`` (rad). A hole is defined in the *unrolled* plane around its centre:

- ``s = r(z) * wrap(theta - theta_c)``: arc length (mm) from the hole's centre angle,
  measured on the graft circle at that height (``wrap`` to [-pi, pi));
- ``w = z - z_c``: axial offset (mm) from the hole's centre height.

Both kinds of hole are ellipses in that plane, with semi-axes ``a`` (circumferential) and
``b`` (axial):

- a **fenestration** is the full ellipse centred at its centre height (a round one has
  ``a = b``);
- a **scallop** is the half of an ellipse centred on the proximal edge (``z_c`` = graft
  height) that lies on the graft: ``a`` is half its width and ``b`` its depth.

The normalised radius ``rho = sqrt((s/a)^2 + (w/b)^2)`` is < 1 inside, 1 on the edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(angle_rad, dtype=float) + np.pi) % TWO_PI - np.pi


@dataclass(frozen=True)
class EllipticHole:
    """An elliptic hole on the graft surface (a fenestration, or a scallop's half ellipse).

    Attributes:
        name: the hole's name from the design.
        kind: ``"fenestration"`` or ``"scallop"``.
        center_angle_rad: angle of the centre (rad, graft frame).
        center_height_mm: height of the centre (mm); a scallop's is the proximal edge.
        semi_width_mm: circumferential semi-axis ``a`` (mm of arc length).
        semi_height_mm: axial semi-axis ``b`` (mm).
    """

    name: str
    kind: str
    center_angle_rad: float
    center_height_mm: float
    semi_width_mm: float
    semi_height_mm: float

    def unrolled(
        self, z_mm: np.ndarray, theta_rad: np.ndarray, radius_mm: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Unrolled coordinates ``(s, w)`` (mm) of surface points; all inputs broadcast."""
        s = np.asarray(radius_mm, float) * wrap_angle(np.asarray(theta_rad) - self.center_angle_rad)
        w = np.asarray(z_mm, float) - self.center_height_mm
        return s, w

    def rho(self, s: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Normalised elliptic radius of unrolled points: < 1 inside, 1 on the edge."""
        return np.hypot(np.asarray(s) / self.semi_width_mm, np.asarray(w) / self.semi_height_mm)

    def contains(self, s: np.ndarray, w: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of unrolled points strictly inside the hole (``rho < 1 - margin``)."""
        return self.rho(s, w) < 1.0 - margin

    def boundary(self, n: int = 720) -> np.ndarray:
        """``(n, 2)`` unrolled points ``(s, w)`` of the hole's edge, counter-clockwise.

        For a scallop only the half on the graft (``w <= 0``) is returned.
        """
        if self.kind == "scallop":
            phi = np.linspace(np.pi, TWO_PI, n)
        else:
            phi = np.linspace(0.0, TWO_PI, n, endpoint=False)
        return np.column_stack(
            [self.semi_width_mm * np.cos(phi), self.semi_height_mm * np.sin(phi)]
        )

    def project_radially(self, s: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Move unrolled points along the ray from the centre onto the edge (``rho = 1``)."""
        rho = self.rho(s, w)
        safe = np.where(rho > 0.0, rho, 1.0)
        s_new = np.where(rho > 0.0, s / safe, self.semi_width_mm)
        w_new = np.where(rho > 0.0, w / safe, 0.0)
        return s_new, w_new

    def nearest_edge_point(
        self, s: np.ndarray, w: np.ndarray, iterations: int = 8
    ) -> tuple[np.ndarray, np.ndarray]:
        """Nearest point on the hole's edge (Euclidean, unrolled plane) of each point.

        A scallop's edge is its half ellipse on the graft (``w <= 0``). Solved by a dense
        search over the ellipse parameter followed by Newton steps on the distance.
        """
        s = np.asarray(s, dtype=float)
        w = np.asarray(w, dtype=float)
        a, b = self.semi_width_mm, self.semi_height_mm
        lo, hi = (np.pi, TWO_PI) if self.kind == "scallop" else (0.0, TWO_PI)
        grid = np.linspace(lo, hi, 721)
        d2 = (s[..., None] - a * np.cos(grid)) ** 2 + (w[..., None] - b * np.sin(grid)) ** 2
        phi = grid[np.argmin(d2, axis=-1)]
        for _ in range(iterations):
            c, sn = np.cos(phi), np.sin(phi)
            # g = d/dphi of half the squared distance; h its derivative.
            g = (a * c - s) * (-a * sn) + (b * sn - w) * (b * c)
            h = (a * sn) ** 2 + (b * c) ** 2 - (a * c - s) * a * c - (b * sn - w) * b * sn
            step = np.where(np.abs(h) > 1e-12, g / np.where(np.abs(h) > 1e-12, h, 1.0), 0.0)
            phi = np.clip(phi - np.clip(step, -0.05, 0.05), lo, hi)
        return a * np.cos(phi), b * np.sin(phi)
