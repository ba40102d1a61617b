"""The design's marker pattern as the classifier uses it: tables built once per design.

:class:`_Model` holds every segment's marker positions (segment frame, mm), the
pseudo-inverses of ``[P 1]`` per missing-marker pattern (the weak-perspective fit is one
product with them), the pattern's affine dependency and its permutations (the seed
search), the axial spacing of the segment centres and the pattern's *aliases* (the
relabellings under which four markers fit as well as the right labels). :func:`_model`
caches the tables per :class:`~stent_instantiation.geometry.design.Design` object.
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache

import numpy as np

from stent_instantiation.geometry.design import Design

#: Pattern aliases: relabellings that map 4 of the pattern's markers onto 4 others by a
#: rotation (axis kept toward the head) to within this RMS (mm), at most ALIAS_MAX.
ALIAS_RMS_MM = 2.5
ALIAS_MAX = 3


@lru_cache(maxsize=8)
def _permutations(m: int) -> np.ndarray:
    """``(m!, m)`` all permutations of ``range(m)``, identity first."""
    return np.array(list(itertools.permutations(range(m))), dtype=np.int64)


@lru_cache(maxsize=32)
def _combinations(n: int, k: int) -> np.ndarray:
    """``(C(n, k), k)`` all k-subsets of ``range(n)`` in lexicographic order."""
    if k > n:
        return np.zeros((0, k), dtype=np.int64)
    return np.array(list(itertools.combinations(range(n), k)), dtype=np.int64).reshape(-1, k)


class _Model:
    """Per-design tables of the marker pattern (built once per design, cached).

    Attributes:
        design: the design the tables are built from.
        n: number of stent segments; ``m``: markers per segment.
        P: ``(n, m, 3)`` marker positions per segment, segment frame (mm).
        cz: ``(n,)`` centre heights of the segments along the graft axis (mm).
        h: ``(n,)`` segment heights (mm).
        gaps: ``(n - 1,)`` design gap lengths between consecutive segments (mm).
        max_missing: marker types a segment may leave unassigned (1 for m >= 5, else 0).
        patterns: ``(p, m)`` bool, assigned types per missing pattern: row 0 none
            missing, row ``1 + k`` type ``k`` missing.
        W: ``(n, p, 4, m)`` pseudo-inverse of ``[P 1]`` over each pattern's assigned
            rows (zero columns elsewhere): ``W[i, j] @ q`` is the affine camera.
        w_aff: ``(m,)`` unit affine dependency of the pattern (``Σ w_k x_k = 0`` for
            the image ``x`` under any affine camera).
        perms, inv_perms: ``(m!, m)`` permutations of the types and their inverses.
        Wp: ``(m!, m)`` ``w_aff`` permuted: weight of the j-th detection when it has
            type ``perms[p, j]``.
        Wperm: ``(m!, 4, m)`` the middle segment's full pseudo-inverse with permuted
            columns: ``Wperm[p] @ X`` is the affine camera of a set whose j-th
            detection has type ``perms[p, j]``.
        diameter_mm: largest marker-to-marker distance of any segment (mm).
        radius_mm: ``(n,)`` mean radial distance of the markers per segment (mm).
        aliases: pattern aliases of the middle segment (:func:`_pattern_aliases`).
        types4, W4: (``max_missing`` only) for 4-marker seeds with type ``mu``
            missing and permutation ``p`` of the others, ``types4[mu, p, j]`` is the
            type of the j-th detection and ``W4[mu, p]`` the matching pseudo-inverse
            columns, so that ``W4[mu, p] @ X`` is the affine camera.
    """

    def __init__(self, design: Design) -> None:
        self.design = design
        segs = design.segments
        self.n = len(segs)
        self.m = len(design.markers)
        self.P = np.stack([design.segment_markers_local(i) for i in range(self.n)])  # (n,m,3)
        self.cz = np.array([s.center_height_mm for s in segs])
        self.h = np.array([s.height_mm for s in segs])
        # Deployed centre positions along the axis with the gaps compressed (mm): see
        # centre_offset.
        self.gaps = np.array(design.gaps_mm, dtype=float)
        self.max_missing = 1 if self.m >= 5 else 0
        self._init_fit_tables()
        self._init_seed_tables()
        diam = [
            np.linalg.norm(self.P[i][:, None] - self.P[i][None], axis=-1).max()
            for i in range(self.n)
        ]
        self.diameter_mm = float(max(diam))
        self.radius_mm = np.array(
            [np.hypot(self.P[i][:, 0], self.P[i][:, 1]).mean() for i in range(self.n)]
        )
        self.aliases = _pattern_aliases(self.P[self.n // 2])
        if self.max_missing:
            self._init_four_marker_tables()

    def _init_fit_tables(self) -> None:
        """Missing patterns and the pseudo-inverses ``W`` of the weak-perspective fit."""
        m = self.m
        patterns = [np.ones(m, bool)]
        if self.max_missing:
            for k in range(m):
                mask = np.ones(m, bool)
                mask[k] = False
                patterns.append(mask)
        self.patterns = np.array(patterns)  # (p, m)
        W = np.zeros((self.n, len(patterns), 4, m))
        for i in range(self.n):
            H = np.column_stack([self.P[i], np.ones(m)])
            for j, mask in enumerate(patterns):
                W[i, j][:, mask] = np.linalg.pinv(H[mask])
        self.W = W

    def _init_seed_tables(self) -> None:
        """Affine dependency and the permutation tables of the seed search."""
        m = self.m
        # Affine dependency of the pattern (mean over segments; invariant to a radial
        # scaling of the segment, so one vector serves every segment).
        ws = []
        for i in range(self.n):
            H = np.column_stack([self.P[i], np.ones(m)])
            w = np.linalg.svd(H.T)[2][-1]
            if ws and np.dot(w, ws[0]) < 0:
                w = -w
            ws.append(w)
        w = np.mean(ws, axis=0)
        self.w_aff = w / np.linalg.norm(w)
        self.perms = _permutations(m)
        self.inv_perms = np.argsort(self.perms, axis=1)
        self.Wp = self.w_aff[self.perms]
        mid = self.n // 2
        self.Wperm = np.ascontiguousarray(self.W[mid, 0][:, self.perms].transpose(1, 0, 2))

    def _init_four_marker_tables(self) -> None:
        """``types4`` and ``W4``: the affine cameras of 4-marker seed hypotheses."""
        m = self.m
        mid = self.n // 2
        perm4 = _permutations(m - 1)
        rem = np.array([[k for k in range(m) if k != mu] for mu in range(m)])
        self.types4 = rem[:, perm4]  # (m, (m-1)!, m-1)
        self.W4 = np.stack(
            [self.W[mid, 1 + mu][:, self.types4[mu]].transpose(1, 0, 2) for mu in range(m)]
        )  # (m, (m-1)!, 4, m-1)

    def centre_offset(self, a: np.ndarray, b: np.ndarray, compression: float) -> np.ndarray:
        """Predicted signed distance (mm) along the axis from segment a's centre to b's.

        Args:
            a: integer array of segment indices (clipped to the design).
            b: integer array of segment indices, broadcasting with ``a``.
            compression: factor applied to the design gaps in between
                (deployed / design gap length).

        Returns:
            The distances, shape of ``a`` and ``b`` broadcast.
        """
        a = np.clip(a, 0, self.n - 1)
        b = np.clip(b, 0, self.n - 1)
        gap_cum = np.concatenate([[0.0], np.cumsum(self.gaps)])
        straight = self.cz[b] - self.cz[a]
        gaps = gap_cum[b] - gap_cum[a]
        return straight - (1.0 - compression) * gaps


def _pattern_aliases(P: np.ndarray) -> list[np.ndarray]:
    """Relabellings under which a pattern with one marker missing fits as well.

    A relabelling ``pi`` of the marker pattern ``P (m, 3)`` is an alias when all but one
    marker of ``P[pi]`` are a rigid motion (axis not flipped) of ``P`` to within
    ``ALIAS_RMS_MM``: with that marker missing, a segment read with the wrong labels
    fits as well as with the right ones.

    Returns:
        At most ``ALIAS_MAX`` permutations ``(m,)``, sorted by residual; the identity
        is excluded.
    """
    m = P.shape[0]
    out = []
    for perm in itertools.permutations(range(m)):
        if perm == tuple(range(m)):
            continue
        Q = P[list(perm)]
        best = np.inf
        for drop in range(m):
            k = [j for j in range(m) if j != drop]
            A, B = P[k] - P[k].mean(0), Q[k] - Q[k].mean(0)
            U, _, Vt = np.linalg.svd(B.T @ A)
            D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
            R = U @ D @ Vt
            if R[2, 2] <= 0.0:  # the axis flipped: the head prior removes it
                continue
            r = math.sqrt(float(((A @ R.T - B) ** 2).sum(1).mean()))
            best = min(best, r)
        if best < ALIAS_RMS_MM:
            out.append((best, np.array(perm)))
    out.sort(key=lambda x: x[0])
    return [p for _, p in out[:ALIAS_MAX]]


_MODEL_CACHE: dict[int, tuple[Design, _Model]] = {}


def _model(design: Design) -> _Model:
    """The pattern tables of ``design``, built on first use and cached (17 designs)."""
    key = id(design)
    hit = _MODEL_CACHE.get(key)
    if hit is not None and hit[0] is design:
        return hit[1]
    model = _Model(design)
    if len(_MODEL_CACHE) > 16:
        _MODEL_CACHE.clear()
    _MODEL_CACHE[key] = (design, model)
    return model
