"""Random marker sets for :meth:`Instantiator.solve` and an independent plausibility check.

:func:`random_case` draws one marker set of a kind (:data:`KINDS`) from a seeded numpy
generator: uniform centres, tight clusters, lines, duplicates, points far outside the
image, NaN / inf, a projected graft with noise and false positives, each with or without
``known`` labels and detection scores. :func:`implausible_segments` re-derives, from a
result's published poses and the C-arm alone (not through
:mod:`stent_instantiation.pose.plausibility`), every ``ok`` / ``ambiguous`` segment that
is physically impossible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stent_instantiation.geometry.carm import CArm
from stent_instantiation.geometry.design import Design
from stent_instantiation.pipeline import Instantiation
from stent_instantiation.pose.plausibility import PlausibilityConfig
from stent_instantiation.pose.radial_scale import RadialScaleConfig
from stent_instantiation.pose.status import SegmentStatus

#: The kinds of marker set, in the order :func:`random_case` cycles through them.
KINDS = (
    "few",
    "uniform",
    "cluster",
    "line",
    "duplicates",
    "outside",
    "non_finite",
    "graft",
    "grid",
)


@dataclass(frozen=True)
class SolveCase:
    """One marker set: ``uv (N, 2)`` px, ``known (N, 2)`` or None, ``scores (N,)`` or None."""

    kind: str
    uv: np.ndarray
    known: np.ndarray | None
    scores: np.ndarray | None


def _labels(rng: np.random.Generator, n_points: int, design: Design, share: float) -> np.ndarray:
    """``(N, 2)`` distinct random (segment, type) labels on a share of the points, else -1."""
    n, m = len(design.segments), len(design.markers)
    known = np.full((n_points, 2), -1, dtype=np.int64)
    pick = np.flatnonzero(rng.random(n_points) < share)[: n * m]
    keys = rng.permutation(n * m)[: len(pick)]
    known[pick, 0], known[pick, 1] = keys // m, keys % m
    return known


def _graft_uv(rng: np.random.Generator, design: Design, carm: CArm) -> np.ndarray:
    """The design's markers, straight and rigid, at a random pose near the isocentre (px)."""
    P = design.all_markers().reshape(-1, 3)
    P = P - P.mean(axis=0)
    axis = rng.normal(size=3)
    angle = float(rng.uniform(0, math.pi))
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
    t = np.array([*rng.normal(0, 20, 2), carm.source_to_isocenter_mm + rng.normal(0, 60)])
    X = P @ R.T + t
    fx, fy = carm.f_px
    cu, cv = carm.principal_point_px
    return np.column_stack([fx * X[:, 0] / X[:, 2] + cu, fy * X[:, 1] / X[:, 2] + cv])


def _points(
    rng: np.random.Generator, kind: str, design: Design, carm: CArm, most: int
) -> np.ndarray:
    """The centres of one case of ``kind`` (px); clusters, lines: at most ``most``."""
    w, h = carm.image_size_px
    size = np.array([w, h], dtype=float)
    if kind == "few":
        return rng.uniform(-0.5, 1, (int(rng.integers(0, 4)), 2)) * size
    if kind == "uniform":
        return rng.uniform(-0.5, 1, (int(rng.integers(4, 301)), 2)) * size
    if kind == "cluster":
        centres = rng.uniform(0, 1, (int(rng.integers(1, 4)), 2)) * size
        n = int(rng.integers(4, most + 1))
        spread = float(10 ** rng.uniform(-1, 1.3))
        return centres[rng.integers(len(centres), size=n)] + rng.normal(0, spread, (n, 2))
    if kind == "line":
        a, b = rng.uniform(0, 1, (2, 2)) * size
        n = int(rng.integers(4, most + 1))
        s = rng.uniform(0, 1, (n, 1))
        return a + s * (b - a) + rng.normal(0, float(rng.choice([0.0, 0.5, 3.0])), (n, 2))
    if kind == "duplicates":
        base = rng.uniform(0, 1, (int(rng.integers(2, 12)), 2)) * size
        return np.repeat(base, rng.integers(1, 5, size=len(base)), axis=0)
    if kind == "outside":
        n = int(rng.integers(4, 40))
        return rng.uniform(-1, 1, (n, 2)) * float(10 ** rng.uniform(3, 6))
    if kind == "grid":
        k = int(rng.integers(2, 12))
        g = np.linspace(0.1, 0.9, k)
        return np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2) * size
    if kind == "non_finite":
        uv = rng.uniform(0, 1, (int(rng.integers(4, 30)), 2)) * size
        uv[int(rng.integers(len(uv))), int(rng.integers(2))] = rng.choice([np.nan, np.inf, -np.inf])
        return uv
    # "graft": a projected graft, some markers lost, noise, false positives.
    uv = _graft_uv(rng, design, carm)
    uv = uv[rng.random(len(uv)) > rng.uniform(0, 0.5)]
    uv = uv + rng.normal(0, float(rng.uniform(0, 3)), uv.shape)
    return np.vstack([uv, rng.uniform(0, 1, (int(rng.integers(0, 30)), 2)) * size])


def random_case(
    rng: np.random.Generator, kind: str, design: Design, carm: CArm, most: int = 40
) -> SolveCase:
    """One marker set of ``kind``; labels (none, some or all) and scores at random.

    ``most``: the largest cluster or line (they cost the classifier the most).
    """
    uv = _points(rng, kind, design, carm, most)
    known = None
    mode = rng.integers(3)
    if mode and len(uv):
        known = _labels(rng, len(uv), design, 1.0 if mode == 2 else 0.5)
    scores = rng.random(len(uv)) if rng.random() < 0.5 else None
    return SolveCase(kind, uv, known, scores)


def implausible_segments(result: Instantiation, design: Design, carm: CArm) -> list[str]:
    """Every published (``ok`` / ``ambiguous``) segment of ``result`` that is impossible.

    Recomputed from the published ``markers_mm``, ``R``, ``t`` and ``radial_scale`` and
    the C-arm: a marker off the placed design, at a depth outside the focal spot to
    detector range (less the margin), projecting outside the widened image, a radial
    scale outside its prior's band or at the fit's clip, two published segments more
    than the allowed distance apart across the viewing ray or closer than allowed.
    """
    cfg, prior = PlausibilityConfig(), RadialScaleConfig()
    sid = carm.source_to_detector_mm
    w, h = carm.image_size_px
    margin = cfg.fov_margin_fraction * max(w, h)
    half = cfg.scale_sigmas * math.sqrt(prior.graft_sigma**2 + prior.segment_sigma**2)
    lo, hi = max(prior.min_scale, math.exp(-half)), min(prior.max_scale, math.exp(half))
    fx, fy = carm.f_px
    cu, cv = carm.principal_point_px
    bad = []
    published = [
        s for s in result.segments if s.status in (SegmentStatus.OK, SegmentStatus.AMBIGUOUS)
    ]
    for s in published:
        X = np.asarray(s.markers_mm, dtype=float)
        local = design.segment_markers_local(s.index) * [s.radial_scale, s.radial_scale, 1.0]
        if not np.allclose(X, local @ np.asarray(s.R).T + s.t, atol=1e-6):
            bad.append(f"segment {s.index}: markers_mm is not the placed design")
        z = X[:, 2]
        if not (np.isfinite(X).all() and z.min() >= cfg.depth_margin_mm):
            bad.append(f"segment {s.index}: depth {z.min()} mm, at or behind the focal spot")
            continue
        if z.max() > sid - cfg.depth_margin_mm:
            bad.append(f"segment {s.index}: depth {z.max()} mm, beyond the detector at {sid}")
        u, v = fx * X[:, 0] / z + cu, fy * X[:, 1] / z + cv
        if (
            u.min() < -0.5 - margin
            or v.min() < -0.5 - margin
            or u.max() > w - 0.5 + margin
            or v.max() > h - 0.5 + margin
        ):
            bad.append(f"segment {s.index}: projects outside the image")
        if not (lo * (1 + 1e-9) < s.radial_scale < hi * (1 - 1e-9)):
            bad.append(f"segment {s.index}: radial scale {s.radial_scale}")
    heights = [seg.center_height_mm for seg in design.segments]
    for a, sa in enumerate(published):
        for sb in published[a + 1 :]:
            spacing = abs(heights[sb.index] - heights[sa.index])
            d = np.asarray(sb.t) - np.asarray(sa.t)
            ray = (np.asarray(sa.t) + np.asarray(sb.t)) / np.linalg.norm(np.asarray(sa.t) + sb.t)
            across = np.linalg.norm(d - ray * (ray @ d))
            if across > cfg.neighbour_max_lateral * spacing:
                bad.append(f"segments {sa.index}, {sb.index}: {across} mm apart across the view")
            if np.linalg.norm(d) < cfg.neighbour_min_distance * spacing:
                bad.append(f"segments {sa.index}, {sb.index}: {np.linalg.norm(d)} mm apart")
    return bad
