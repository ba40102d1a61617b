"""Unsigned point-to-mesh distance (as CloudCompare's cloud-to-mesh distance).

For each query point the exact distance to the nearest of the ``k`` triangles whose
centroids are nearest (scipy KD-tree), with the exact point-triangle distance of Ericson,
*Real-Time Collision Detection* §5.1.5 (closest point by Voronoi regions), vectorised.
With a mesh of small, well-shaped triangles (the 1 mm x 1 deg graft) ``k = 16`` finds the
true nearest triangle; tests compare against brute force.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def closest_points_on_triangles(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> np.ndarray:
    """Closest points ``(N, 3)`` on triangles ``(a, b, c)`` (each ``(N, 3)``) to ``p (N, 3)``."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
        out = a + ab * v[:, None] + ac * w[:, None]  # inside the face
        # Edges.
        t_ab = d1 / (d1 - d3)
        e_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out = np.where(e_ab[:, None], a + ab * t_ab[:, None], out)
        t_ac = d2 / (d2 - d6)
        e_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out = np.where(e_ac[:, None], a + ac * t_ac[:, None], out)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        e_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        out = np.where(e_bc[:, None], b + (c - b) * t_bc[:, None], out)
    # Vertices last (they take precedence).
    out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    return out


class MeshDistance:
    """Distances from points to one fixed triangle mesh.

    Args:
        vertices: ``(V, 3)`` mesh vertices (mm).
        faces: ``(F, 3)`` triangle vertex indices.
        k: candidate triangles per query point.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, k: int = 16) -> None:
        self.vertices = np.asarray(vertices, dtype=float)
        self.faces = np.asarray(faces, dtype=np.int64)
        if len(self.faces) == 0:
            raise ValueError("MeshDistance: the mesh has no faces")
        self.k = min(k, len(self.faces))
        tri = self.vertices[self.faces]
        self._tree = cKDTree(tri.mean(axis=1))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """``(N,)`` unsigned distances (mm) from ``points (N, 3)`` to the mesh."""
        p = np.asarray(points, dtype=float)
        _, idx = self._tree.query(p, k=self.k)
        idx = idx.reshape(len(p), -1)
        f = self.faces[idx.ravel()]
        pr = np.repeat(p, idx.shape[1], axis=0)
        q = closest_points_on_triangles(
            pr, self.vertices[f[:, 0]], self.vertices[f[:, 1]], self.vertices[f[:, 2]]
        )
        d = np.linalg.norm(pr - q, axis=1).reshape(idx.shape)
        return d.min(axis=1)


def point_to_mesh_distance(
    points: np.ndarray, vertices: np.ndarray, faces: np.ndarray
) -> np.ndarray:
    """``(N,)`` unsigned distances (mm) from ``points`` to the mesh (``vertices``, ``faces``)."""
    return MeshDistance(vertices, faces)(points)
