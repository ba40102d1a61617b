"""Automatic marker classification: detected 2D marker centres -> (segment, marker type).

The reference paper (Zhou et al., §II-D) classified the segmented markers by hand: into
the five types of the per-segment pattern, then into stent segments by their vertical
position. This module does it automatically, gives every segment a status and a
confidence, and flags an assignment it cannot defend ``ambiguous`` or ``failed``.
``docs/classification.md`` describes the method and its numbers; in short:

1. **Seeds.** At both ends of the detection cloud (along its principal axis) every
   set of ``m`` markers on the ``seed_window`` detections around the extreme detection
   (``m`` distinct detections, or ``m - 1`` with one explaining two merged markers) is
   tested in every order: first the pattern's affine dependency (``Σ w_k x_k = 0`` for
   any affine camera; two matrix products score them all), then how close the affine
   camera is to a scaled orthographic one, then a weak-perspective fit; the best are
   ranked by their fit plus a cheap look-ahead at the neighbouring segments.
2. **Chain growth.** From each seed the neighbouring segments are predicted (the
   design's centre spacing along the axis, a damped extrapolation of the bend and
   twist), the markers matched ICP-style (common shift, in-plane similarity, nearest
   detections, weak-perspective fit, again) and scored with continuity priors; after
   the first step only the best ``beam_width`` chains grow on.
3. **Chain DP.** Around every chain segment (at every index offset a short chain
   allows) the assignment and its local alternatives -- a marker moved to its
   second-nearest detection, left missing, or swapped with another marker -- are pooled
   per segment index, each scored by its own fit only; a Viterbi pass over the segment
   indices adds the pairwise continuity cost (axis swing, twist, centre spacing, scale,
   shared detections) and a "not found" state; min-marginals give every segment's
   margin to its best alternative *given the rest of the chain*. One more pass re-matches
   around the choice and its neighbours' predictions (repairs, gap filling), and one
   exhaustive local search around the same poses (every combination of each marker's
   nearest detections, or missing), each followed by the DP.
4. **Poses and flags.** The chosen assignments' poses are solved by RPnP
   (:func:`~stent_instantiation.pose.rpnp_batch`, refined; warm started, by
   Gauss-Newton from the fit); a segment is ``ok`` only with a margin of at least
   ``ambiguity_margin`` and a small reprojection error, and only inside a run of
   three such segments (wrong assignments come in runs along the chain).

Warm start: the previous frame's poses replace steps 1-2.

Coordinates: detections are pixels ``(u, v)``; internally ``q = (u - cu, (v - cv) fx / fy)``
(pixels in units of ``fx``, principal point at 0), so that ``q = fx X_xy / X_z`` for a point
``X`` of the X-ray source frame. Poses ``R, t`` map the segment frame to the X-ray source
frame (``p_cam = R p_seg + t``, mm). Costs are chi-square-like: squared residuals over
``sigma^2`` plus fixed penalties (missing marker, merged detection, missing segment).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any

import numpy as np

from stent_instantiation.classify.poses import _project_q, _rodrigues, _solve_poses
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.geometry.design import Design
from stent_instantiation.pose.status import SegmentStatus, cap_ambiguous

__all__ = [
    "Classification",
    "ClassificationError",
    "ClassifierConfig",
    "SegmentAssignment",
    "classify_markers",
]


class ClassificationError(StentInstantiationError):
    """Bad input to :func:`classify_markers` (shapes, non-finite values, bad labels)."""


# ----------------------------------------------------------------------------- config


@dataclass(frozen=True)
class ClassifierConfig:
    """Thresholds and search sizes of :func:`classify_markers` (pixels, mm, degrees).

    Attributes:
        noise_px: standard deviation of detected centres assumed by the costs (px).
        drift_mm: standard deviation of marker positions relative to the design assumed
            by the costs (mm; converted to px with the segment's image scale).
        gate_px: radius around a predicted marker (after the common-shift correction)
            within which detections are candidates for it (px).
        shift_gate_px: largest common shift of a predicted segment accepted (px).
        missing_cost: cost of leaving one marker type of a segment unassigned.
        duplicate_cost: cost of one detection explaining two markers (a merge).
        seed_window: detections (the anchor included) searched for a seed at each end.
        seeds_per_end: seed hypotheses tried from each end.
        beam_width: chains kept after the first growth step (ranked by the seed's cost
            plus its best neighbour's) and grown to full length.
        seed_fits: seed sets (best affine-dependency residuals) given a pose fit.
        seed_affine_sigma: gate on the affine-dependency residual of seed sets, in
            units of the residual's standard deviation.
        seed_scale_sigma: prior standard deviation of log(scale) of a seed about the
            isocenter magnification.
        growth_swing_sigma_deg: continuity prior between neighbouring segments: tilt of
            the axis (bending in the gap plus the error of a segment's rotation).
        growth_twist_sigma_deg: continuity prior: rotation about the axis (twist).
        growth_centre_sigma_px: continuity prior: image position of the segment centre.
        growth_scale_sigma: continuity prior: log image scale.
        gap_compression: assumed deployed/design gap length when predicting neighbours.
        refine_passes: passes of re-matching around the chosen chain and its neighbours'
            predictions (each followed by the chain DP).
        warm_refine_passes: the same for warm starts (0: match around the previous
            frame's poses only).
        enum_passes: passes of exhaustive local search around the chosen chain (every
            combination of each marker's ``enum_nearest`` nearest detections, or
            missing), each followed by the chain DP; ``enum_keep`` best kept per pose.
        warm_enum_passes: the same for warm starts.
        enum_nearest: candidate detections per marker type in the exhaustive search.
        enum_keep: assignments kept per searched pose in the exhaustive search.
        depth_prior_weight: weight (in segments) of the isocenter magnification in the
            depth given to predicted segments (one segment's image scale is biased by
            radial compression and uncertain by 10-20 %).
        accept_cost: largest cost of a segment accepted while growing a chain.
        missing_segment_cost: cost of a segment the chain leaves unexplained.
        shared_detection_cost: cost of one detection explaining markers of two
            neighbouring segments.
        warm_min_fraction: warm start falls back to a cold start when fewer segments
            than this fraction are found from the previous frame's poses.
        ambiguity_margin: a segment whose second-best assignment costs less than this
            much more than the best is ``ambiguous``.
        ok_needs_neighbours: a segment is ``ok`` only inside a run of three segments
            that are ``ok`` on their own margins (wrong assignments come in runs along
            the chain).
        head_prior: use the anatomical prior that a segment's axis (distal to proximal)
            points toward the patient's head (aortic and iliac grafts are deployed
            proximal end cranial); the head direction comes from the C-arm angles. It
            removes the "pattern read backwards" alias of symmetric-looking patterns.
        head_max_angle_deg: axes up to this angle from the head direction cost nothing.
        head_sigma_deg: beyond it, cost ((angle - max) / sigma)².
        ok_rms_px: largest RPnP reprojection RMS (px) of an ``ok`` segment.
        max_rms_px: largest RMS of any pose; above it the segment is ``failed``.
        pose_solver: ``"rpnp"`` (batched RPnP, refined) or ``"gauss_newton"`` (refine
            the weak-perspective fit directly) for cold starts.
        warm_pose_solver: the same choice for warm starts (default Gauss-Newton from the
            previous pose: the same minimum as refined RPnP, without its fixed cost).
        gauss_newton_iterations: iterations of the Gauss-Newton pose solver.
    """

    noise_px: float = 1.0
    drift_mm: float = 1.25
    gate_px: float = 12.0
    shift_gate_px: float = 25.0
    missing_cost: float = 20.0
    duplicate_cost: float = 8.0
    seed_window: int = 8
    seeds_per_end: int = 8
    beam_width: int = 4
    seed_fits: int = 96
    seed_affine_sigma: float = 4.0
    seed_scale_sigma: float = 0.2
    growth_swing_sigma_deg: float = 15.0
    growth_twist_sigma_deg: float = 10.0
    growth_centre_sigma_px: float = 8.0
    growth_scale_sigma: float = 0.15
    gap_compression: float = 0.85
    refine_passes: int = 1
    warm_refine_passes: int = 0
    enum_passes: int = 1
    warm_enum_passes: int = 0
    enum_nearest: int = 3
    enum_keep: int = 24
    depth_prior_weight: float = 4.0
    accept_cost: float = 60.0
    missing_segment_cost: float = 80.0
    shared_detection_cost: float = 20.0
    warm_min_fraction: float = 0.5
    ambiguity_margin: float = 14.0
    ok_needs_neighbours: bool = True
    head_prior: bool = True
    head_max_angle_deg: float = 80.0
    head_sigma_deg: float = 10.0
    ok_rms_px: float = 4.0
    max_rms_px: float = 8.0
    pose_solver: str = "rpnp"
    warm_pose_solver: str = "gauss_newton"
    gauss_newton_iterations: int = 4

    def __post_init__(self) -> None:
        positive = {
            "noise_px": self.noise_px,
            "gate_px": self.gate_px,
            "shift_gate_px": self.shift_gate_px,
            "missing_cost": self.missing_cost,
            "duplicate_cost": self.duplicate_cost,
            "seed_affine_sigma": self.seed_affine_sigma,
            "seed_scale_sigma": self.seed_scale_sigma,
            "growth_swing_sigma_deg": self.growth_swing_sigma_deg,
            "growth_twist_sigma_deg": self.growth_twist_sigma_deg,
            "growth_centre_sigma_px": self.growth_centre_sigma_px,
            "growth_scale_sigma": self.growth_scale_sigma,
            "gap_compression": self.gap_compression,
            "depth_prior_weight": self.depth_prior_weight,
            "accept_cost": self.accept_cost,
            "missing_segment_cost": self.missing_segment_cost,
            "shared_detection_cost": self.shared_detection_cost,
            "ambiguity_margin": self.ambiguity_margin,
            "head_max_angle_deg": self.head_max_angle_deg,
            "head_sigma_deg": self.head_sigma_deg,
            "ok_rms_px": self.ok_rms_px,
            "max_rms_px": self.max_rms_px,
        }
        for key, value in positive.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ClassificationError(f"ClassifierConfig.{key} must be > 0, got {value!r}")
        if not (math.isfinite(self.drift_mm) and self.drift_mm >= 0):
            raise ClassificationError(
                f"ClassifierConfig.drift_mm must be >= 0, got {self.drift_mm!r}"
            )
        for key, low in (
            ("seeds_per_end", 1),
            ("seed_fits", 1),
            ("beam_width", 1),
            ("refine_passes", 0),
            ("warm_refine_passes", 0),
            ("enum_passes", 0),
            ("warm_enum_passes", 0),
            ("enum_nearest", 1),
            ("enum_keep", 1),
        ):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ClassificationError(
                    f"ClassifierConfig.{key} must be an int >= {low}, got {value!r}"
                )
        if not isinstance(self.seed_window, int) or self.seed_window < 4:
            raise ClassificationError(
                f"ClassifierConfig.seed_window must be an int >= 4, got {self.seed_window!r}"
            )
        if not isinstance(self.gauss_newton_iterations, int) or self.gauss_newton_iterations < 1:
            raise ClassificationError(
                "ClassifierConfig.gauss_newton_iterations must be an int >= 1, got "
                f"{self.gauss_newton_iterations!r}"
            )
        if not 0.0 <= self.warm_min_fraction <= 1.0:
            raise ClassificationError(
                "ClassifierConfig.warm_min_fraction must be in [0, 1], got "
                f"{self.warm_min_fraction!r}"
            )
        for key in ("pose_solver", "warm_pose_solver"):
            if getattr(self, key) not in ("rpnp", "gauss_newton"):
                raise ClassificationError(
                    f"ClassifierConfig.{key} must be 'rpnp' or 'gauss_newton', got "
                    f"{getattr(self, key)!r}"
                )


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class SegmentAssignment:
    """The markers and pose of one stent segment.

    Attributes:
        index: segment index (0 = distal).
        detections: ``(m,)`` int, the detection index explaining each marker type
            (design order), -1 where the marker was not found. Two types may share one
            detection (two markers merged into one blob).
        status: ``ok``, ``ambiguous`` or ``failed``.
        confidence: in [0, 1]; 0 for a failed segment.
        R: ``(3, 3)`` rotation, segment frame -> X-ray source frame; NaN when failed.
        t: ``(3,)`` translation (mm), ``p_cam = R @ p_seg + t``; NaN when failed.
        reprojection_rms_px: RMS reprojection error of the assigned markers (px); NaN
            when failed.
        n_markers: number of marker types with a detection.
        margin: cost difference between the second-best and the best assignment of
            this segment (inf when there was no alternative, 0 when failed).
        reason: short text for a non-``ok`` status ("" when ok).
    """

    index: int
    detections: np.ndarray
    status: SegmentStatus
    confidence: float
    R: np.ndarray
    t: np.ndarray
    reprojection_rms_px: float
    n_markers: int
    margin: float = 0.0
    reason: str = ""


@dataclass(frozen=True)
class Classification:
    """Result of :func:`classify_markers` for one frame.

    Attributes:
        segments: one :class:`SegmentAssignment` per design segment, distal first.
        labels: ``(N, 2)`` int, ``(segment, type)`` per detection, ``(-1, -1)`` for a
            detection no marker explains (distractor, noise). A detection explaining two
            merged markers carries the first (lower type) of them here; ``segments``
            holds both.
        timings_ms: stage times (ms): ``seeds``, ``growth``, ``verify``, ``pose``,
            ``total`` (and ``warm`` when a warm start was tried).
        warm_started: whether the previous frame's poses were used (and sufficed).
        chain_offset_unique: whether the segment indices of the chain are determined.
            The chain DP places a chain shorter than the design at every possible index
            offset, so an undetermined offset shows as small margins (``ambiguous``
            segments) and this is True.
    """

    segments: tuple[SegmentAssignment, ...]
    labels: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)
    warm_started: bool = False
    chain_offset_unique: bool = True

    @property
    def statuses(self) -> tuple[SegmentStatus, ...]:
        """Status of every segment, distal first."""
        return tuple(s.status for s in self.segments)

    @property
    def n_ok(self) -> int:
        """Number of ``ok`` segments."""
        return sum(s.status == SegmentStatus.OK for s in self.segments)


# ----------------------------------------------------------------------------- model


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
    """Per-design tables: marker positions, pseudo-inverses, spacing (built once, cached)."""

    def __init__(self, design: Design) -> None:
        self.design = design
        segs = design.segments
        self.n = len(segs)
        self.m = len(design.markers)
        self.P = np.stack([design.segment_markers_local(i) for i in range(self.n)])  # (n,m,3)
        self.cz = np.array([s.center_height_mm for s in segs])
        self.h = np.array([s.height_mm for s in segs])
        gaps = np.array(design.gaps_mm, dtype=float)
        # Deployed centre positions along the axis with the gaps compressed (mm); the
        # predicted centre distance between segments a and b is zc[b] - zc[a].
        self.gaps = gaps
        self.max_missing = 1 if self.m >= 5 else 0
        # Missing patterns: index 0 = none missing, 1 + k = type k missing.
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
        # Wp[p, j]: weight of the j-th detection when it has type perms[p, j].
        self.Wp = self.w_aff[self.perms]
        # Wperm[p][:, j] = W[middle, full][:, perms[p, j]]: the affine camera of a set
        # whose j-th detection has type perms[p, j] is Wperm[p] @ X.
        mid = self.n // 2
        self.Wperm = np.ascontiguousarray(self.W[mid, 0][:, self.perms].transpose(1, 0, 2))
        diam = [
            np.linalg.norm(self.P[i][:, None] - self.P[i][None], axis=-1).max()
            for i in range(self.n)
        ]
        self.diameter_mm = float(max(diam))
        self.radius_mm = np.array(
            [np.hypot(self.P[i][:, 0], self.P[i][:, 1]).mean() for i in range(self.n)]
        )
        self.aliases = _pattern_aliases(self.P[mid])
        # 4-marker seeds: for missing type mu and permutation p of the other types,
        # types4[mu, p, j] is the type of the j-th detection and W4[mu, p] the matching
        # columns of the pseudo-inverse, so that W4[mu, p] @ X is the affine camera.
        if self.max_missing:
            perm4 = _permutations(m - 1)
            rem = np.array([[k for k in range(m) if k != mu] for mu in range(m)])
            self.types4 = rem[:, perm4]  # (m, (m-1)!, m-1)
            self.W4 = np.stack(
                [self.W[mid, 1 + mu][:, self.types4[mu]].transpose(1, 0, 2) for mu in range(m)]
            )  # (m, (m-1)!, 4, m-1)

    def centre_offset(self, a: np.ndarray, b: np.ndarray, compression: float) -> np.ndarray:
        """Predicted signed distance (mm) along the axis from segment a's centre to b's.

        ``a``, ``b`` are integer arrays (clipped to the design); the gaps in between are
        scaled by ``compression``.
        """
        a = np.clip(a, 0, self.n - 1)
        b = np.clip(b, 0, self.n - 1)
        gap_cum = np.concatenate([[0.0], np.cumsum(self.gaps)])
        straight = self.cz[b] - self.cz[a]
        gaps = gap_cum[b] - gap_cum[a]
        return straight - (1.0 - compression) * gaps


#: Pattern aliases: relabellings that map 4 of the pattern's markers onto 4 others by a
#: rotation (axis kept toward the head) to within this RMS (mm), at most ALIAS_MAX.
ALIAS_RMS_MM = 2.5
ALIAS_MAX = 3


def _pattern_aliases(P: np.ndarray) -> list[np.ndarray]:
    """Relabellings ``pi`` of the marker pattern ``P (m, 3)`` under which all but one
    marker of ``P[pi]`` are a rigid motion (axis not flipped) of ``P``: with that marker
    missing, a segment read with the wrong labels fits as well as with the right ones.
    Sorted by residual; the identity is excluded."""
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
    key = id(design)
    hit = _MODEL_CACHE.get(key)
    if hit is not None and hit[0] is design:
        return hit[1]
    model = _Model(design)
    if len(_MODEL_CACHE) > 16:
        _MODEL_CACHE.clear()
    _MODEL_CACHE[key] = (design, model)
    return model


# ----------------------------------------------------------------------------- geometry


def _rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between rotations ``(..., 3, 3)`` (broadcasting)."""
    c = 0.5 * (np.einsum("...ij,...ij->...", Ra, Rb) - 1.0)
    return np.arccos(np.clip(c, -1.0, 1.0))


@dataclass
class _Fit:
    """Weak-perspective fits (arrays share the leading batch shape)."""

    R: np.ndarray  # (..., 3, 3)
    t: np.ndarray  # (..., 3) mm
    scale: np.ndarray  # (...,) image scale, fx-pixels per mm
    centre: np.ndarray  # (..., 2) image of the segment origin (fx-pixels)
    res2: np.ndarray  # (..., m) squared residuals (fx-pixels²), 0 where unassigned
    ok: np.ndarray  # (...,) bool


_FIT_FIELDS = ("R", "t", "scale", "centre", "res2", "ok")


def _wp_fit(
    q: np.ndarray,
    mask: np.ndarray,
    W: np.ndarray,
    P: np.ndarray,
    fx: float,
    iterations: int = 2,
) -> _Fit:
    """Weak-perspective (scaled orthographic) fit of segments to assigned detections.

    The affine camera ``q = A P + b`` is the least-squares fit (``W`` is the
    pseudo-inverse of ``[P 1]`` over the assigned rows, zero columns elsewhere); its
    nearest scaled orthographic camera is ``s (A A^T)^{-1/2} A`` (polar decomposition),
    ``s`` the mean singular value of ``A``. The translation puts the assigned markers'
    centroid on the detections' centroid; depth ``fx / s``.

    Args:
        q: ``(..., m, 2)`` detection coordinates per marker type (fx-pixels); rows of
            unassigned types are ignored.
        mask: ``(..., m)`` bool, assigned types (at least 4).
        W: ``(..., 4, m)`` pseudo-inverse tables for the pattern of ``mask``.
        P: ``(..., m, 3)`` model marker positions (mm), segment frame.
        fx: focal length (px).
    """
    maskf = mask.astype(float)
    qm = q * maskf[..., None]
    G = W @ qm  # (..., 4, 2)
    a1 = G[..., :3, 0]
    a2 = G[..., :3, 1]
    s11 = np.einsum("...i,...i->...", a1, a1)
    s22 = np.einsum("...i,...i->...", a2, a2)
    s12 = np.einsum("...i,...i->...", a1, a2)
    tr = s11 + s22
    det = s11 * s22 - s12 * s12
    ok = (tr > 1e-12) & (det > 1e-6 * tr * tr)
    sq = np.sqrt(np.where(ok, det, 1.0))
    k = np.sqrt(np.where(ok, tr, 1.0) + 2.0 * sq)
    inv = 1.0 / (k * sq)
    r1 = ((s22 + sq) * inv)[..., None] * a1 - (s12 * inv)[..., None] * a2
    r2 = ((s11 + sq) * inv)[..., None] * a2 - (s12 * inv)[..., None] * a1
    r3 = np.cross(r1, r2)
    R = np.stack([r1, r2, r3], axis=-2)
    scale = 0.5 * k
    cnt = np.maximum(maskf.sum(-1), 1.0)
    Pbar = np.einsum("...m,...mj->...j", maskf, P) / cnt[..., None]
    qbar = qm.sum(-2) / cnt[..., None]
    Pc = (P - Pbar[..., None, :]) * maskf[..., None]  # centred assigned model points
    qc = (q - qbar[..., None, :]) * maskf[..., None]
    # Gauss-Newton on the scaled orthographic model q_c = s R2 P_c (the translation is
    # the centroid's): the polar decomposition of the affine camera is not its
    # least-squares fit, and is poor when the assigned points are nearly coplanar
    # (4 markers). Parameters: rotation (left-multiplied exp), log scale.
    for _ in range(iterations):
        Y = Pc @ np.swapaxes(R, -1, -2)  # (..., m, 3) rotated points
        r = scale[..., None, None] * Y[..., :2] - qc  # (..., m, 2)
        # d(s Y_xy)/d omega = s * rows 0, 1 of -[Y]x ; d/d log s = s Y_xy.
        J = np.zeros((*Y.shape[:-1], 2, 4))
        J[..., 0, 1] = scale[..., None] * Y[..., 2]
        J[..., 0, 2] = -scale[..., None] * Y[..., 1]
        J[..., 1, 0] = -scale[..., None] * Y[..., 2]
        J[..., 1, 2] = scale[..., None] * Y[..., 0]
        J[..., 0, 3] = scale[..., None] * Y[..., 0]
        J[..., 1, 3] = scale[..., None] * Y[..., 1]
        J = J * maskf[..., None, None]
        Jf = J.reshape(*J.shape[:-3], -1, 4)
        rf = r.reshape(*r.shape[:-2], -1)
        H = np.swapaxes(Jf, -1, -2) @ Jf
        g = np.einsum("...ki,...k->...i", Jf, rf)
        H = H + 1e-9 * np.eye(4)
        delta = -np.linalg.solve(H, g[..., None])[..., 0]
        w = delta[..., :3]
        th = np.sqrt(np.einsum("...i,...i->...", w, w))
        small = th < 1e-9
        safe = np.where(small, 1.0, th)
        a_ = np.where(small, 1.0, np.sin(safe) / safe)
        b_ = np.where(small, 0.5, (1.0 - np.cos(safe)) / (safe * safe))
        Kx = np.zeros((*w.shape[:-1], 3, 3))
        Kx[..., 0, 1], Kx[..., 0, 2], Kx[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
        Kx[..., 1, 0], Kx[..., 2, 0], Kx[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
        dR = np.eye(3) + a_[..., None, None] * Kx + b_[..., None, None] * (Kx @ Kx)
        R = dR @ R
        scale = scale * np.exp(np.clip(delta[..., 3], -0.5, 0.5))
    R2 = R[..., :2, :]
    PR = P @ np.swapaxes(R2, -1, -2)  # (..., m, 2)
    centre = qbar - scale[..., None] * np.einsum("...ij,...j->...i", R2, Pbar)
    pred = scale[..., None, None] * PR + centre[..., None, :]
    d = q - pred
    res2 = np.einsum("...i,...i->...", d, d) * maskf
    Z = fx / scale
    cbar = np.concatenate([qbar / scale[..., None], Z[..., None]], axis=-1)
    t = cbar - np.einsum("...ij,...j->...i", R, Pbar)
    return _Fit(R, t, scale, centre, res2, ok)


@dataclass
class _Prior:
    """Pose priors for a batch of predicted segments: ``(B, K)`` poses with validity."""

    R: np.ndarray  # (B, K, 3, 3)
    t: np.ndarray  # (B, K, 3)
    valid: np.ndarray  # (B, K) bool
    swing_sigma_rad: np.ndarray  # (K,) tilt of the segment axis
    twist_sigma_rad: np.ndarray  # (K,) rotation about the segment axis
    centre_sigma_px: np.ndarray  # (K,)
    scale_sigma: np.ndarray  # (K,)


def _prior_cost(fit: _Fit, prior: _Prior | None, fx: float) -> np.ndarray:
    """Continuity cost of fits ``(B, M)`` against the priors ``(B, K)`` (summed over K).

    The relative rotation ``Q = R_prior^T R`` is split into swing (the tilt of the
    segment axis, ``arccos Q_zz``) and twist (rotation about the axis,
    ``2 atan2(Q_yx - Q_xy, 1 + tr Q)``): bending between neighbours is much larger
    than twist, and twist is what tells one marker type from another.
    """
    if prior is None:
        return np.zeros(fit.scale.shape)
    total = np.zeros(fit.scale.shape)
    for j in range(prior.valid.shape[1]):
        v = prior.valid[:, j]
        if not v.any():
            continue
        Rp = prior.R[:, j]
        tp = prior.t[:, j]
        Q = np.swapaxes(Rp, -1, -2)[:, None] @ fit.R  # (B, M, 3, 3)
        swing = np.arccos(np.clip(Q[..., 2, 2], -1.0, 1.0))
        twist = 2.0 * np.arctan2(
            Q[..., 1, 0] - Q[..., 0, 1], 1.0 + Q[..., 0, 0] + Q[..., 1, 1] + Q[..., 2, 2]
        )
        zp = np.maximum(tp[:, 2], 1e-6)
        cp = fx * tp[:, :2] / zp[:, None]
        dc = fit.centre - cp[:, None, :]
        ds = np.log(np.maximum(fit.scale, 1e-9) / (fx / zp)[:, None])
        c = (
            (swing / prior.swing_sigma_rad[j]) ** 2
            + (twist / prior.twist_sigma_rad[j]) ** 2
            + (dc[..., 0] ** 2 + dc[..., 1] ** 2) / prior.centre_sigma_px[j] ** 2
            + (ds / prior.scale_sigma[j]) ** 2
        )
        total += np.where(v[:, None], c, 0.0)
    return total


def _head_cost(R: np.ndarray, head: np.ndarray | None, cfg: ClassifierConfig) -> np.ndarray:
    """Cost of segment axes ``R[..., :, 2]`` pointing away from the patient's head.

    Distal to proximal runs toward the head for aortic and iliac grafts; an axis more
    than ``head_max_angle_deg`` from the head direction costs
    ``((angle - max) / head_sigma_deg)²``. ``head`` None: no cost.
    """
    if head is None:
        return np.zeros(R.shape[:-2])
    c = np.clip(R[..., :, 2] @ head, -1.0, 1.0)
    ang = np.degrees(np.arccos(c))
    over = np.maximum(ang - cfg.head_max_angle_deg, 0.0)
    return (over / cfg.head_sigma_deg) ** 2


def _sigma2(scale: np.ndarray, cfg: ClassifierConfig) -> np.ndarray:
    """Per-coordinate residual variance (px²) at image scale ``scale`` (px/mm)."""
    return cfg.noise_px**2 + (scale * cfg.drift_mm) ** 2


@dataclass
class _Match:
    """Best assignment per predicted segment (arrays of length B) and its alternatives."""

    det: np.ndarray  # (B, m) detection per type, -1 missing
    cost: np.ndarray  # (B,) total cost of the best assignment (inf: none)
    margin: np.ndarray  # (B,) second-best minus best cost
    alt_det: np.ndarray  # (B, m) second-best assignment
    R: np.ndarray  # (B, 3, 3) weak-perspective pose of the best
    t: np.ndarray  # (B, 3)
    scale: np.ndarray  # (B,)
    cands: np.ndarray  # (B, A, m) the assignments scored (best and local alternatives)
    cand_cost: np.ndarray  # (B, A)


@lru_cache(maxsize=16)
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(m, 1)


def _score(
    model: _Model,
    q: np.ndarray,
    fx: float,
    seg: np.ndarray,
    det: np.ndarray,
    prior: _Prior | None,
    head: np.ndarray | None,
    cfg: ClassifierConfig,
) -> tuple[np.ndarray, _Fit]:
    """Cost of assignments ``det (B, A, m)`` of segments ``seg (B,)``: weak-perspective
    residual / sigma² + missing and merge penalties + continuity and head priors."""
    m = model.m
    mask = det >= 0
    nass = mask.sum(-1)
    if model.max_missing:
        pat = np.where(nass == m, 0, 1 + np.argmin(mask, axis=-1))
    else:
        pat = np.zeros(nass.shape, dtype=np.int64)
    segb = np.broadcast_to(seg[:, None], pat.shape)
    fit = _wp_fit(q[np.maximum(det, 0)], mask, model.W[segb, pat], model.P[segb], fx)
    pa, pb = _pairs(m)
    dups = ((det[..., pa] == det[..., pb]) & (det[..., pa] >= 0)).sum(-1)
    cost = (
        fit.res2.sum(-1) / _sigma2(fit.scale, cfg)
        + (m - nass) * cfg.missing_cost
        + dups * cfg.duplicate_cost
        + _prior_cost(fit, prior, fx)
        + _head_cost(fit.R, head, cfg)
    )
    bad = ~fit.ok | (nass < 4) | (nass < m - model.max_missing)
    return np.where(bad, np.inf, cost), fit


def _match(
    model: _Model,
    q: np.ndarray,
    fx: float,
    seg: np.ndarray,
    R0: np.ndarray,
    t0: np.ndarray,
    prior: _Prior | None,
    cfg: ClassifierConfig,
    excluded: np.ndarray | None = None,
    forced: np.ndarray | None = None,
    rounds: int = 2,
    head: np.ndarray | None = None,
    swaps: bool = True,
) -> _Match:
    """Match B predicted segments to the detections (ICP-like) and score alternatives.

    Each predicted segment (model ``seg[b]`` at pose ``R0[b], t0[b]``) is projected and a
    common image shift removed (the nearest-detection offset most markers agree with).
    Then, ``rounds`` times: every marker takes its nearest detection within
    ``gate_px`` (else it is missing; two markers may take one detection, a merge), the
    assignment is fitted (weak perspective) and the markers re-projected from the fit.
    The final assignment and its local alternatives -- each marker moved to its
    second-nearest detection, left missing, or swapped with another marker -- are
    scored by :func:`_score`; the best is returned with its margin to the second best.

    Args:
        model: design tables.
        q: ``(N, 2)`` detections (fx-pixels).
        fx: focal length (px).
        seg: ``(B,)`` model segment index per request.
        R0, t0: ``(B, 3, 3)``, ``(B, 3)`` predicted poses (where to look).
        prior: continuity priors (or None).
        cfg: configuration.
        excluded: ``(B, N)`` bool, detections a request may not use.
        forced: ``(B, m)`` int, detection a type must take (-1: free).
        rounds: nearest-assignment rounds.
        head: ``(3,)`` head direction in the camera frame for the axis prior (or None).
        swaps: include the swap alternatives (not needed while growing chains).
    """
    B = seg.shape[0]
    m = model.m
    N = q.shape[0]
    bi = np.arange(B)
    P = model.P[seg]
    qu, qv = q[:, 0], q[:, 1]
    gate2 = cfg.gate_px**2
    fm = forced >= 0 if forced is not None else np.zeros((B, m), bool)
    qp, z = _project_q(R0, t0, P, fx)
    front = (z > 1.0).all(-1)
    R, t = R0, t0
    d2 = None
    for rnd in range(max(1, rounds)):
        if rnd:
            qp, _ = _project_q(R, t, P, fx)
        du = qu[None, None, :] - qp[:, :, 0, None]  # (B, m, N)
        dv = qv[None, None, :] - qp[:, :, 1, None]
        if rnd == 0:
            d2 = du * du + dv * dv
            if excluded is not None:
                d2 = np.where(excluded[:, None, :], np.inf, d2)
            nn = np.argmin(d2, axis=-1)
            offd2 = np.take_along_axis(d2, nn[..., None], axis=2)[..., 0]
            ou = np.take_along_axis(du, nn[..., None], axis=2)[..., 0]
            ov = np.take_along_axis(dv, nn[..., None], axis=2)[..., 0]
            good = offd2 < cfg.shift_gate_px**2
            eu = ou[:, :, None] - ou[:, None, :]
            ev = ov[:, :, None] - ov[:, None, :]
            agree = (eu * eu + ev * ev < (0.4 * cfg.gate_px) ** 2) & (
                good[:, :, None] & good[:, None, :]
            )
            kbest = np.argmax(agree.sum(-1), axis=-1)
            sel = agree[bi, kbest]
            nsel = sel.sum(-1)
            use = nsel >= 2
            su = np.where(use, (ou * sel).sum(-1) / np.maximum(nsel, 1), 0.0)
            sv = np.where(use, (ov * sel).sum(-1) / np.maximum(nsel, 1), 0.0)
            du = du - su[:, None, None]
            dv = dv - sv[:, None, None]
            qp = qp + np.stack([su, sv], axis=-1)[:, None, :]
            # In-plane correction: a 2D similarity (rotation, scale, shift) fitted to the
            # markers whose nearest detection is unambiguous (at least twice as close as
            # the second), when there are at least two of them.
            d2 = du * du + dv * dv
            if excluded is not None:
                d2 = np.where(excluded[:, None, :], np.inf, d2)
            if N >= 2:
                two = np.partition(d2, 1, axis=-1)[..., :2]
                nn = np.argmin(d2, axis=-1)
                conf = (two[..., 0] < gate2) & (4.0 * two[..., 0] < two[..., 1])
                conf |= fm
                nn = np.where(fm, np.maximum(forced, 0) if forced is not None else nn, nn)
                w = conf.astype(float)
                nw = w.sum(-1)
                ok2 = nw >= 2
                if ok2.any():
                    tgt = q[nn]  # (B, m, 2)
                    pc = (qp * w[..., None]).sum(1) / np.maximum(nw, 1)[:, None]
                    tc = (tgt * w[..., None]).sum(1) / np.maximum(nw, 1)[:, None]
                    a = qp - pc[:, None]
                    bq = tgt - tc[:, None]
                    # complex LS: b = z a with z = (Σ conj(a) b) / Σ |a|²
                    re = (w * (a[..., 0] * bq[..., 0] + a[..., 1] * bq[..., 1])).sum(-1)
                    im = (w * (a[..., 0] * bq[..., 1] - a[..., 1] * bq[..., 0])).sum(-1)
                    nrm = (w * (a[..., 0] ** 2 + a[..., 1] ** 2)).sum(-1)
                    zr = re / np.maximum(nrm, 1e-9)
                    zi = im / np.maximum(nrm, 1e-9)
                    mag = np.hypot(zr, zi)
                    ok2 &= (mag > 0.8) & (mag < 1.25) & (np.abs(np.arctan2(zi, zr)) < 0.5)
                    zr = np.where(ok2, zr, 1.0)
                    zi = np.where(ok2, zi, 0.0)
                    pcx = np.where(ok2[:, None], pc, 0.0)
                    tcx = np.where(ok2[:, None], tc, 0.0)
                    ax = qp - pcx[:, None]
                    qp = (
                        np.stack(
                            [
                                zr[:, None] * ax[..., 0] - zi[:, None] * ax[..., 1],
                                zi[:, None] * ax[..., 0] + zr[:, None] * ax[..., 1],
                            ],
                            axis=-1,
                        )
                        + tcx[:, None]
                    )
                    du = qu[None, None, :] - qp[:, :, 0, None]
                    dv = qv[None, None, :] - qp[:, :, 1, None]
        d2 = du * du + dv * dv
        if excluded is not None:
            d2 = np.where(excluded[:, None, :], np.inf, d2)
        if N >= 2:
            two = np.argpartition(d2, 1, axis=-1)[..., :2]
            t2 = np.take_along_axis(d2, two, axis=-1)
            flip = t2[..., 1] < t2[..., 0]
            nn1 = np.where(flip, two[..., 1], two[..., 0])
            nn2 = np.where(flip, two[..., 0], two[..., 1])
            d1 = np.minimum(t2[..., 0], t2[..., 1])
            d2nd = np.maximum(t2[..., 0], t2[..., 1])
        else:
            nn1 = np.zeros((B, m), np.int64)
            nn2 = nn1
            d1 = d2[..., 0]
            d2nd = np.full((B, m), np.inf)
        base = np.where(d1 < gate2, nn1, -1)
        if forced is not None:
            base = np.where(fm, forced, base)
        if rnd + 1 < rounds:
            mask1 = base >= 0
            n1 = mask1.sum(-1)
            pat1 = np.where(n1 == m, 0, 1 + np.argmin(mask1, axis=-1)) if model.max_missing else 0
            fit1 = _wp_fit(q[np.maximum(base, 0)], mask1, model.W[seg, pat1], P, fx)
            ok1 = fit1.ok & (n1 >= max(4, m - model.max_missing))
            R = np.where(ok1[:, None, None], fit1.R, R)
            t = np.where(ok1[:, None], fit1.t, t)
    # Local alternatives of the final nearest assignment.
    pa, pb = _pairs(m)
    A = 1 + 2 * m + (pa.size if swaps else 0)
    cands = np.repeat(base[:, None, :], A, axis=1)
    valid = np.ones((B, A), bool)
    nmiss = (base < 0).sum(-1)
    for k in range(m):
        cands[:, 1 + k, k] = nn2[:, k]
        valid[:, 1 + k] = (d2nd[:, k] < gate2) & ~fm[:, k]
        cands[:, 1 + m + k, k] = -1
        valid[:, 1 + m + k] = (base[:, k] >= 0) & (nmiss < model.max_missing) & ~fm[:, k]
    if swaps:
        for j, (a, b) in enumerate(zip(pa, pb, strict=True)):
            c = 1 + 2 * m + j
            cands[:, c, a] = base[:, b]
            cands[:, c, b] = base[:, a]
            ok = (base[:, a] >= 0) & (base[:, b] >= 0) & (base[:, a] != base[:, b])
            ok &= ~fm[:, a] & ~fm[:, b]
            ok &= d2[bi, a, np.maximum(base[:, b], 0)] < gate2
            ok &= d2[bi, b, np.maximum(base[:, a], 0)] < gate2
            valid[:, c] = ok
    valid &= front[:, None]
    # Score only the valid candidates (flattened), then scatter back.
    rb, ra = np.nonzero(valid)
    cost = np.full((B, A), np.inf)
    fR = np.tile(np.eye(3), (B, A, 1, 1))
    ft = np.zeros((B, A, 3))
    fs = np.ones((B, A))
    if rb.size:
        sub = None
        if prior is not None:
            sub = _Prior(
                prior.R[rb],
                prior.t[rb],
                prior.valid[rb],
                prior.swing_sigma_rad,
                prior.twist_sigma_rad,
                prior.centre_sigma_px,
                prior.scale_sigma,
            )
        c1, f1 = _score(model, q, fx, seg[rb], cands[rb, ra][:, None, :], sub, head, cfg)
        cost[rb, ra] = c1[:, 0]
        fR[rb, ra], ft[rb, ra], fs[rb, ra] = f1.R[:, 0], f1.t[:, 0], f1.scale[:, 0]
    if A >= 2:
        two = np.argpartition(cost, 1, axis=1)[:, :2]
        c2 = np.take_along_axis(cost, two, axis=1)
        flip = c2[:, 1] < c2[:, 0]
        best = np.where(flip, two[:, 1], two[:, 0])
        second = np.where(flip, two[:, 0], two[:, 1])
    else:
        best = second = np.zeros(B, dtype=np.int64)
    cbest = cost[bi, best]
    csecond = cost[bi, second] if A >= 2 else np.full(B, np.inf)
    found = np.isfinite(cbest)
    with np.errstate(invalid="ignore"):
        margin = np.where(np.isfinite(csecond), csecond - cbest, np.inf)
    return _Match(
        det=np.where(found[:, None], cands[bi, best], -1),
        cost=cbest,
        margin=margin,
        alt_det=cands[bi, second],
        R=fR[bi, best],
        t=ft[bi, best],
        scale=fs[bi, best],
        cands=cands,
        cand_cost=cost,
    )


# ----------------------------------------------------------------------------- seeds


@dataclass
class _Seg:
    """One segment of a chain hypothesis."""

    det: np.ndarray  # (m,) detection per type, -1 missing
    R: np.ndarray
    t: np.ndarray
    scale: float
    cost: float


def _seed_candidates(
    model: _Model,
    q: np.ndarray,
    fx: float,
    anchor: int,
    s0: float,
    cfg: ClassifierConfig,
    model_seg: int,
    excluded: np.ndarray | None = None,
    head: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, _Fit]:
    """Full-pattern seed hypotheses containing detection ``anchor``.

    Every set of ``m`` markers on the ``seed_window`` detections nearest the anchor
    (anchor included) is tested: m distinct detections, or m - 1 of them with one
    explaining two merged markers, in every order. One matrix product scores them all
    by the pattern's affine dependency ``Σ w_k x_k`` (zero for any affine camera, so
    independent of the pose, the radius and the ovalisation of the segment); the best
    pass to a weak-perspective fit with model segment ``model_seg``, scored by its
    residual, the merge penalty and a prior on the image scale.

    Returns:
        ``cost (T,)`` sorted ascending, ``det (T, m)`` detection per type and the fits.
    """
    m = model.m
    d = np.linalg.norm(q - q[anchor], axis=1)
    d[anchor] = np.inf
    if excluded is not None:
        d[excluded] = np.inf
    reach = 1.25 * s0 * model.diameter_mm + 2.0 * cfg.gate_px
    order = np.argsort(d)[: cfg.seed_window - 1]
    order = order[d[order] <= reach]
    empty = (np.zeros(0), np.zeros((0, m), dtype=np.int64), None)
    if order.size < m - 2:
        return empty  # type: ignore[return-value]
    sets = []
    if order.size >= m - 1:
        sub = _combinations(order.size, m - 1)
        sets.append(np.concatenate([np.full((sub.shape[0], 1), anchor), order[sub]], axis=1))
    sub = _combinations(order.size, m - 2)
    base = np.concatenate([np.full((sub.shape[0], 1), anchor), order[sub]], axis=1)  # (S, m-1)
    for k in range(m - 1):
        sets.append(np.concatenate([base, base[:, k : k + 1]], axis=1))
    ids = np.concatenate(sets, axis=0)  # (S, m): the last column may repeat one
    n_distinct = sets[0].shape[0] if order.size >= m - 1 else 0
    S = ids.shape[0]
    P_ = model.perms.shape[0]
    # Stage 1: r[p, s] = Σ_j Wp[p, j] X[s, j] for both coordinates: two products
    # (m!, m) @ (m, S).
    Xu = q[ids, 0].T  # (m, S)
    Xv = q[ids, 1].T
    ru = model.Wp @ Xu  # (m!, S)
    rv = model.Wp @ Xv
    r2 = (ru * ru + rv * rv).T.ravel()  # (S * m!,), index s * m! + p
    sig2 = cfg.noise_px**2 + (s0 * cfg.drift_mm) ** 2
    cand = np.flatnonzero(r2 <= cfg.seed_affine_sigma**2 * sig2)
    K1 = 8 * cfg.seed_fits
    if cand.size > K1:
        cand = cand[np.argpartition(r2[cand], K1 - 1)[:K1]]
    if cand.size == 0:
        return empty  # type: ignore[return-value]
    # Stage 2: the affine camera of each survivor; how far it is from a scaled
    # orthographic camera (relative singular value difference) and its scale.
    s_idx, p_idx = np.divmod(cand, P_)
    G = model.Wperm[p_idx] @ q[ids[s_idx]]  # (T, 4, 2)
    a1, a2 = G[:, :3, 0], G[:, :3, 1]
    s11 = (a1 * a1).sum(-1)
    s22 = (a2 * a2).sum(-1)
    s12 = (a1 * a2).sum(-1)
    tr = s11 + s22
    sq = np.sqrt(np.maximum(s11 * s22 - s12 * s12, 0.0))
    k = np.sqrt(tr + 2.0 * sq)
    rel = np.sqrt(np.maximum(tr - 2.0 * sq, 0.0)) / np.maximum(k, 1e-12)
    ls = np.log(np.maximum(0.5 * k, 1e-9) / s0) / cfg.seed_scale_sigma
    score = r2[cand] / sig2 + (rel / 0.1) ** 2 + ls * ls
    K2 = cfg.seed_fits
    if cand.size > K2:
        keep = np.argpartition(score, K2 - 1)[:K2]
        cand, s_idx, p_idx = cand[keep], s_idx[keep], p_idx[keep]
    is_dup = np.arange(S) >= n_distinct
    det = ids[s_idx[:, None], model.inv_perms[p_idx]]  # (T, m) detection per type
    T = det.shape[0]
    mask = np.ones(det.shape, bool)
    W = np.broadcast_to(model.W[model_seg, 0], (T, 4, m))
    fit = _wp_fit(q[det], mask, W, np.broadcast_to(model.P[model_seg], (T, m, 3)), fx)
    data = fit.res2.sum(-1) / _sigma2(fit.scale, cfg)
    ls = np.log(np.maximum(fit.scale, 1e-9) / s0) / cfg.seed_scale_sigma
    cost = (
        data
        + ls * ls
        + np.where(is_dup[s_idx], cfg.duplicate_cost, 0.0)
        + _head_cost(fit.R, head, cfg)
    )
    cost = np.where(fit.ok, cost, np.inf)
    if model.max_missing:
        # One marker missing: the affine camera of 4 points is exact, so only how far it
        # is from a scaled orthographic camera, and its scale, test the hypothesis.
        Xb = q[base]  # (S4, m - 1, 2)
        S4 = Xb.shape[0]
        W4 = model.W4.reshape(-1, m - 1)  # (m * P4 * 4, m - 1)
        G4 = (W4[None] @ Xb).reshape(S4, m, -1, 4, 2)  # (S4, m, P4, 4, 2)
        a1, a2 = G4[..., :3, 0], G4[..., :3, 1]
        s11 = (a1 * a1).sum(-1)
        s22 = (a2 * a2).sum(-1)
        s12 = (a1 * a2).sum(-1)
        tr = s11 + s22
        sq = np.sqrt(np.maximum(s11 * s22 - s12 * s12, 0.0))
        k4 = np.sqrt(tr + 2.0 * sq)
        rel = np.sqrt(np.maximum(tr - 2.0 * sq, 0.0)) / np.maximum(k4, 1e-12)
        ls4 = np.log(np.maximum(0.5 * k4, 1e-9) / s0) / cfg.seed_scale_sigma
        score4 = ((rel / 0.1) ** 2 + ls4 * ls4).ravel()
        K4 = min(cfg.seed_fits // 2, score4.size)
        top4 = np.argpartition(score4, K4 - 1)[:K4]
        s4, mu4, p4 = np.unravel_index(top4, (S4, m, model.types4.shape[1]))
        det4 = np.full((K4, m), -1, dtype=np.int64)
        det4[np.arange(K4)[:, None], model.types4[mu4, p4]] = base[s4]
        mask4 = det4 >= 0
        f4 = _wp_fit(
            q[np.maximum(det4, 0)],
            mask4,
            model.W[model_seg, 1 + mu4],
            np.broadcast_to(model.P[model_seg], (K4, m, 3)),
            fx,
        )
        l4 = np.log(np.maximum(f4.scale, 1e-9) / s0) / cfg.seed_scale_sigma
        c4 = (
            f4.res2.sum(-1) / _sigma2(f4.scale, cfg)
            + l4 * l4
            + cfg.missing_cost
            + _head_cost(f4.R, head, cfg)
        )
        c4 = np.where(f4.ok, c4, np.inf)
        cost = np.concatenate([cost, c4])
        det = np.concatenate([det, det4])
        fit = _Fit(*(np.concatenate([getattr(fit, k), getattr(f4, k)]) for k in _FIT_FIELDS))
    srt = np.argsort(cost)
    srt = srt[np.isfinite(cost[srt])]
    fit = _Fit(fit.R[srt], fit.t[srt], fit.scale[srt], fit.centre[srt], fit.res2[srt], fit.ok[srt])
    return cost[srt], det[srt], fit


# ----------------------------------------------------------------------------- chains


@dataclass
class _Chain:
    """A chain hypothesis: segments at relative positions (seed at 0)."""

    j0: int  # model index guessed for position 0
    segs: dict[int, _Seg]
    used: np.ndarray  # (N,) bool
    fixed_index: bool = False  # positions are absolute indices (j0 == 0 then)

    @property
    def total_cost(self) -> float:
        return float(sum(s.cost for s in self.segs.values()))


class _Frame:
    """Everything about one frame's detections that the stages share."""

    def __init__(
        self,
        model: _Model,
        carm: CArm,
        uv: np.ndarray,
        cfg: ClassifierConfig,
        known: np.ndarray | None,
    ) -> None:
        self.model = model
        self.cfg = cfg
        self.uv = uv
        fx, fy = (float(v) for v in carm.f_px)
        cu, cv = carm.principal_point_px
        self.fx = fx
        self.v_scale = fx / fy
        # Compressed centre spacing between consecutive segments (mm), Python floats.
        self.pitch = [
            float(d)
            for d in model.centre_offset(
                np.arange(model.n - 1), np.arange(1, model.n), cfg.gap_compression
            )
        ]
        self.q = np.column_stack([uv[:, 0] - cu, (uv[:, 1] - cv) * self.v_scale])
        self.N = uv.shape[0]
        self.s0 = fx / carm.source_to_isocenter_mm
        R_ci, _ = carm.camera_from_isocenter()
        self.head = R_ci[:, 2].copy() if cfg.head_prior else None
        self.known = known
        # Known labels: which detections are taken, and the forced table per segment.
        self.known_taken = np.zeros(self.N, bool)
        self.known_seg = np.full(self.N, -1, dtype=np.int64)
        self.forced = np.full((model.n, model.m), -1, dtype=np.int64)
        if known is not None:
            rows = np.flatnonzero(known[:, 0] >= 0)
            self.known_taken[rows] = True
            self.known_seg[rows] = known[rows, 0]
            self.forced[known[rows, 0], known[rows, 1]] = rows

    def step_offset(self, j0: int, p_from: int, p_to: int) -> float:
        """Predicted axial distance (mm) from chain position p_from to p_to.

        Positions map to segments ``j0 + p``; beyond the design's ends the end spacing
        is repeated (a chain whose index guess is off by one still predicts sensibly).
        """
        pitch = self.pitch
        if not pitch or p_from == p_to:
            return 0.0
        lo, hi = (p_from, p_to) if p_to > p_from else (p_to, p_from)
        last = len(pitch) - 1
        total = 0.0
        for p in range(j0 + lo, j0 + hi):
            total += pitch[0 if p < 0 else (last if p > last else p)]
        return total if p_to > p_from else -total

    def model_index(self, j0: int, p: int) -> int:
        return int(np.clip(j0 + p, 0, self.model.n - 1))

    def excluded_for(self, chain_used: np.ndarray | None, index: int | None) -> np.ndarray:
        """``(N,)`` detections a request may not use: those of the chain's other
        segments and, when the request's segment index is known, the detections known
        to belong to another segment (its own known ones are forced, not searched)."""
        ex = np.zeros(self.N, bool) if chain_used is None else chain_used.copy()
        if index is not None:
            ex |= self.known_taken
        return ex


def _growth_prior(R: np.ndarray, t: np.ndarray, cfg: ClassifierConfig) -> _Prior:
    B = R.shape[0]
    return _Prior(
        R=R[:, None],
        t=t[:, None],
        valid=np.ones((B, 1), bool),
        swing_sigma_rad=np.array([math.radians(cfg.growth_swing_sigma_deg)]),
        twist_sigma_rad=np.array([math.radians(cfg.growth_twist_sigma_deg)]),
        centre_sigma_px=np.array([cfg.growth_centre_sigma_px]),
        scale_sigma=np.array([cfg.growth_scale_sigma]),
    )


def _predict(frame: _Frame, chain: _Chain, p_from: int, p_to: int) -> tuple[np.ndarray, np.ndarray]:
    """Pose predicted for chain position p_to from the segment at p_from (same rotation)."""
    s = chain.segs[p_from]
    dz = frame.step_offset(chain.j0, p_from, p_to)
    return s.R, s.t + s.R[:, 2] * dz


def _normalise_depth(frame: _Frame, chain: _Chain) -> None:
    """Put every segment of a chain at the chain's depth, keeping its image position.

    One segment's image scale (hence depth) is uncertain by 10-20 % (drift,
    ovalisation), and a wrong depth makes the predicted step to the neighbour too
    short or too long in the image; the chain's scale -- the mean log scale of its
    segments and of the isocenter magnification (weight 1) -- is much better. Each
    segment keeps the direction of its centre's ray.
    """
    logs = [math.log(s.scale) for s in chain.segs.values() if s.scale > 0]
    w0 = frame.cfg.depth_prior_weight
    log_s = (w0 * math.log(frame.s0) + sum(logs)) / (w0 + len(logs))
    Z = frame.fx / math.exp(log_s)
    for seg in chain.segs.values():
        if seg.t[2] > 1e-6:
            seg.t = seg.t * (Z / seg.t[2])


def _rot_power(Q: np.ndarray, f: float) -> np.ndarray:
    """``Q ** f`` for a rotation ``Q (3, 3)`` (same axis, angle scaled by ``f``)."""
    c = float(np.clip(0.5 * (np.trace(Q) - 1.0), -1.0, 1.0))
    ang = math.acos(c)
    if ang < 1e-9:
        return np.eye(3)
    axis = np.array([Q[2, 1] - Q[1, 2], Q[0, 2] - Q[2, 0], Q[1, 0] - Q[0, 1]])
    nrm = float(np.linalg.norm(axis))
    if nrm < 1e-12:
        return np.eye(3) if f == 0 else Q
    return _rodrigues((axis / nrm * ang * f)[None])[0]


def _extrapolate(
    frame: _Frame, chain: _Chain, end: int, d: int, steps: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses predicted for chain positions ``end + d k`` (k = 1 .. steps).

    Each step turns by half the relative rotation between the end segment and its
    inner neighbour (when the chain has one: a damped constant-curvature and -twist
    extrapolation), and moves along the mean of the two axes by the design spacing.
    """
    s = chain.segs[end]
    inner = chain.segs.get(end - d)
    step_rot = np.eye(3)
    if inner is not None:
        step_rot = _rot_power(inner.R.T @ s.R, 0.5)
    R, t = s.R, s.t
    out = []
    for k in range(1, steps + 1):
        dz = frame.step_offset(chain.j0, end + d * (k - 1), end + d * k)
        Rn = R @ step_rot
        t = t + 0.5 * dz * (R[:, 2] + Rn[:, 2])
        R = Rn
        out.append((R, t))
    return out


def _grow(frame: _Frame, chains: list[_Chain]) -> list[_Chain]:
    """Grow chains both ways from their seeds.

    Step 1 predicts both neighbours of every seed (one batched match); only the
    ``beam_width`` chains with the lowest seed cost plus best neighbour cost go on.
    Then, in rounds, every remaining position of every chain is predicted at once by
    extrapolation from the chain's ends (:func:`_extrapolate`) and matched in one
    batch; a chain accepts the contiguous run of good matches from each end (one gap
    allowed) and the next round extrapolates from its new ends. Returns the chains
    kept.
    """
    cfg = frame.cfg
    n = frame.model.n
    m = frame.model.m
    if n == 1:
        return chains[: cfg.beam_width]
    first = True
    stalled: set[tuple[int, int]] = set()
    for _ in range(n + 1):
        reqs: list[tuple[int, int, int, np.ndarray, np.ndarray]] = []
        for c, ch in enumerate(chains):
            lo, hi = min(ch.segs), max(ch.segs)
            room = n - (hi - lo + 1)
            for d, end in ((1, hi), (-1, lo)):
                if room <= 0 or (c, d) in stalled:
                    continue
                steps = 1 if first else room
                if ch.fixed_index:
                    steps = min(steps, (n - 1 - hi) if d > 0 else lo)
                for k, (R, t) in enumerate(_extrapolate(frame, ch, end, d, steps), start=1):
                    reqs.append((c, d, end + d * k, R, t))
        if not reqs:
            break
        B = len(reqs)
        seg = np.array([frame.model_index(chains[c].j0, p) for c, _, p, _, _ in reqs])
        R0 = np.stack([r[3] for r in reqs])
        t0 = np.stack([r[4] for r in reqs])
        excl = np.stack(
            [
                frame.excluded_for(
                    chains[r[0]].used, int(seg[b]) if chains[r[0]].fixed_index else None
                )
                for b, r in enumerate(reqs)
            ]
        )
        forced = np.full((B, m), -1, dtype=np.int64)
        for b, (c, _, _, _, _) in enumerate(reqs):
            if chains[c].fixed_index:
                forced[b] = frame.forced[seg[b]]
        res = _match(
            frame.model,
            frame.q,
            frame.fx,
            seg,
            R0,
            t0,
            _growth_prior(R0, t0, cfg),
            cfg,
            excl,
            forced,
            head=frame.head,
            swaps=False,
        )
        grew = False
        by_front: dict[tuple[int, int], list[int]] = {}
        for b, (c, d, _, _, _) in enumerate(reqs):
            by_front.setdefault((c, d), []).append(b)
        for (c, d), rows in by_front.items():
            ch = chains[c]
            gap = False
            accepted = 0
            for b in rows:
                if res.cost[b] <= cfg.accept_cost:
                    det = res.det[b]
                    if ch.used[det[det >= 0]].any():
                        break
                    ch.segs[reqs[b][2]] = _Seg(
                        det.copy(), res.R[b], res.t[b], float(res.scale[b]), float(res.cost[b])
                    )
                    ch.used[det[det >= 0]] = True
                    accepted += 1
                elif gap or first:
                    break
                else:
                    gap = True
            if accepted:
                grew = True
                _normalise_depth(frame, ch)
            else:
                stalled.add((c, d))
        if first:
            first = False
            if len(chains) > cfg.beam_width:
                score = []
                for ch in chains:
                    nb = [ch.segs[p].cost for p in (-1, 1) if p in ch.segs]
                    score.append(ch.segs[0].cost + (min(nb) if nb else cfg.missing_segment_cost))
                keep = np.argsort(score, kind="stable")[: cfg.beam_width]
                chains = [chains[k] for k in sorted(keep.tolist())]
                stalled = set()
            continue
        if not grew:
            break
    return chains


def _lookahead(frame: _Frame, det: np.ndarray, fit: _Fit) -> np.ndarray:
    """Cheap neighbour test of seed hypotheses ``(T,)``: predict the segment above and
    below (same rotation, design spacing, chain depth from the isocenter prior), remove
    the common image shift (median offset to the nearest detections), and sum the
    truncated squared distances of the predicted markers to their nearest detections,
    in units of ``(gate_px / 2)²``; the better direction counts."""
    model, cfg = frame.model, frame.cfg
    T = det.shape[0]
    mid = model.n // 2
    dz = (
        float(
            model.centre_offset(
                np.array([mid]), np.array([min(mid + 1, model.n - 1)]), cfg.gap_compression
            )[0]
        )
        if model.n > 1
        else 0.0
    )
    if dz == 0.0:
        return np.zeros(T)
    w0 = cfg.depth_prior_weight
    ls = (np.log(np.maximum(fit.scale, 1e-9)) + w0 * math.log(frame.s0)) / (1.0 + w0)
    Z = frame.fx / np.exp(ls)
    t = fit.t * (Z / np.maximum(fit.t[:, 2], 1e-6))[:, None]
    z = fit.R[:, :, 2]
    P = model.P[mid]
    out = np.full(T, np.inf)
    gate2 = cfg.gate_px**2
    used = np.zeros((T, frame.N), bool)
    np.put_along_axis(used, np.maximum(det, 0), True, axis=1)
    for sign in (1.0, -1.0):
        tn = t + z * (sign * dz)
        qp, zz = _project_q(fit.R, tn, np.broadcast_to(P, (T, *P.shape)), frame.fx)
        du = frame.q[None, None, :, 0] - qp[..., 0, None]  # (T, m, N)
        dv = frame.q[None, None, :, 1] - qp[..., 1, None]
        d2 = np.where(used[:, None, :], np.inf, du * du + dv * dv)
        nn = np.argmin(d2, axis=-1)
        ou = np.median(np.take_along_axis(du, nn[..., None], -1)[..., 0], axis=1)
        ov = np.median(np.take_along_axis(dv, nn[..., None], -1)[..., 0], axis=1)
        du = du - ou[:, None, None]
        dv = dv - ov[:, None, None]
        d2 = np.where(used[:, None, :], np.inf, du * du + dv * dv)
        c = np.minimum(d2.min(axis=-1), gate2).sum(-1) * (4.0 / gate2)
        c = c + (ou * ou + ov * ov) / cfg.shift_gate_px**2
        out = np.minimum(out, np.where((zz > 1.0).all(-1), c, np.inf))
    return out


def _swap_variants_of(frame: _Frame, det: np.ndarray) -> list[np.ndarray]:
    """``det`` with two types' detections swapped, for pairs within ``2 gate_px``."""
    out = []
    q = frame.q
    m = det.shape[0]
    lim2 = (2.0 * frame.cfg.gate_px) ** 2
    for a in range(m):
        for b in range(a + 1, m):
            da, db = det[a], det[b]
            if da < 0 or db < 0 or da == db:
                continue
            d = q[da] - q[db]
            if d @ d < lim2:
                v = det.copy()
                v[a], v[b] = db, da
                out.append(v)
    return out


def _with_seed_swaps(
    frame: _Frame, cost: np.ndarray, det: np.ndarray, fit: _Fit, top: int = 8
) -> tuple[np.ndarray, np.ndarray, _Fit]:
    """Add, for the ``top`` best seeds, the variants with two nearby markers swapped (two
    markers that nearly coincide in the image are told apart only by the segment's
    neighbours, which the look-ahead tests)."""
    model, cfg = frame.model, frame.cfg
    extra = []
    have = {tuple(int(x) for x in d) for d in det}
    for k in range(min(top, det.shape[0])):
        for v in _swap_variants_of(frame, det[k]):
            key = tuple(int(x) for x in v)
            if key not in have:
                have.add(key)
                extra.append(v)
    if not extra:
        return cost, det, fit
    X = np.array(extra)
    T = X.shape[0]
    mid = model.n // 2
    f2 = _wp_fit(
        frame.q[X],
        np.ones(X.shape, bool),
        np.broadcast_to(model.W[mid, 0], (T, 4, model.m)),
        np.broadcast_to(model.P[mid], (T, model.m, 3)),
        frame.fx,
    )
    pa, pb = _pairs(model.m)
    dups = (X[:, pa] == X[:, pb]).sum(-1)
    ls = np.log(np.maximum(f2.scale, 1e-9) / frame.s0) / cfg.seed_scale_sigma
    c2 = (
        f2.res2.sum(-1) / _sigma2(f2.scale, cfg)
        + ls * ls
        + dups * cfg.duplicate_cost
        + _head_cost(f2.R, frame.head, cfg)
    )
    c2 = np.where(f2.ok, c2, np.inf)
    cat = lambda a, b: np.concatenate([a, b], axis=0)  # noqa: E731
    fit = _Fit(
        cat(fit.R, f2.R),
        cat(fit.t, f2.t),
        cat(fit.scale, f2.scale),
        cat(fit.centre, f2.centre),
        cat(fit.res2, f2.res2),
        cat(fit.ok, f2.ok),
    )
    return cat(cost, c2), cat(det, X), fit


def _make_seeds(frame: _Frame) -> list[_Chain]:
    """Seed chains from both ends of the detection cloud (and from known labels)."""
    model, cfg, q = frame.model, frame.cfg, frame.q
    chains: list[_Chain] = []
    # Segments with >= 4 known markers seed one chain with absolute indices.
    known_segs: dict[int, _Seg] = {}
    for i in range(model.n):
        f = frame.forced[i]
        mask = f >= 0
        if mask.sum() >= 4 and (model.m - mask.sum()) <= model.max_missing:
            pat = 0 if mask.all() else 1 + int(np.argmin(mask))
            fit = _wp_fit(
                q[np.maximum(f, 0)][None],
                mask[None],
                model.W[i, pat][None],
                model.P[i][None],
                frame.fx,
            )
            if fit.ok[0]:
                known_segs[i] = _Seg(
                    np.where(mask, f, -1), fit.R[0], fit.t[0], float(fit.scale[0]), 0.0
                )
    if known_segs:
        used = np.zeros(frame.N, bool)
        for sg in known_segs.values():
            used[sg.det[sg.det >= 0]] = True
        chain = _Chain(0, known_segs, used, fixed_index=True)
        _normalise_depth(frame, chain)
        return [chain]
    free = np.ones(frame.N, bool)
    if free.sum() < 4:
        return []
    idx = np.flatnonzero(free)
    qc = q[idx] - q[idx].mean(axis=0)
    cov = qc.T @ qc
    _, evecs = np.linalg.eigh(cov)
    e1 = evecs[:, -1]
    tau = qc @ e1
    centroid = q[idx].mean(axis=0)
    anchors = [int(idx[np.argmin(tau)]), int(idx[np.argmax(tau)])]
    for anchor in dict.fromkeys(anchors):
        cost, det, fit = _seed_candidates(
            model, q, frame.fx, anchor, frame.s0, cfg, model.n // 2, None, frame.head
        )
        if cost.size == 0:
            continue
        cost, det, fit = _with_seed_swaps(frame, cost, det, fit)
        look = _lookahead(frame, det, fit)
        four = (det < 0).any(axis=1)
        # Full-pattern and one-missing seeds are ranked separately (the missing-marker
        # penalty would otherwise push every true 4-marker seed below wrong 5-marker
        # ones borrowing a neighbour's marker); the best of each kind are kept.
        for kind, quota in ((False, cfg.seeds_per_end), (True, cfg.seeds_per_end // 2)):
            sel = np.flatnonzero(four == kind)
            order = sel[np.argsort((cost + look)[sel], kind="stable")]
            seen: set[tuple[int, ...]] = set()
            for k in order:
                key = tuple(int(x) for x in det[k])
                if key in seen or not np.isfinite(cost[k]):
                    continue
                seen.add(key)
                # Model index guess: the segment's +z (proximal) points into the cloud
                # at the distal end.
                z2 = fit.R[k][:2, 2]
                inward = float(np.dot(z2, centroid - fit.centre[k])) > 0.0
                j_guess = 0 if inward else model.n - 1
                used = np.zeros(frame.N, bool)
                used[det[k][det[k] >= 0]] = True
                seg = _Seg(det[k].copy(), fit.R[k], fit.t[k], float(fit.scale[k]), float(cost[k]))
                chains.append(_Chain(j_guess, {0: seg}, used))
                _normalise_depth(frame, chains[-1])
                if len(seen) >= quota:
                    break
    return chains


# ----------------------------------------------------------------------------- chain DP


@dataclass
class _Verified:
    """The chosen assignment of one segment."""

    det: np.ndarray
    margin: float
    cost: float
    R: np.ndarray
    t: np.ndarray
    reason: str = ""


@dataclass
class _Pools:
    """Candidate assignments per segment index, padded to H entries (unary inf)."""

    det: np.ndarray  # (n, H, m)
    R: np.ndarray  # (n, H, 3, 3)
    t: np.ndarray  # (n, H, 3)
    scale: np.ndarray  # (n, H)
    centre: np.ndarray  # (n, H, 2)
    unary: np.ndarray  # (n, H)


def _build_pools(
    frame: _Frame,
    req_index: np.ndarray,
    R0: np.ndarray,
    t0: np.ndarray,
) -> _Pools:
    """Match every request (segment ``req_index[b]`` around pose ``R0[b], t0[b]``) and
    pool the assignments found with their local alternatives, per segment index.

    The unary cost of a candidate is its residual, missing/merge penalties and head
    prior -- no continuity prior from its starting pose, nor from the previous frame's
    pose when warm started: either would favour the incumbent and inflate the margins
    of a wrong assignment carried over from the previous frame.
    """
    model, cfg = frame.model, frame.cfg
    excl = frame.known_taken[None, :] & (frame.known_seg[None, :] != req_index[:, None])
    res = _match(
        model,
        frame.q,
        frame.fx,
        req_index,
        R0,
        t0,
        None,
        cfg,
        excl,
        frame.forced[req_index],
        head=frame.head,
    )
    return _pool_candidates(frame, req_index, res.cands, res.cand_cost)


def _pool_candidates(
    frame: _Frame, req_index: np.ndarray, cands: np.ndarray, cost: np.ndarray
) -> _Pools:
    """Pool scored candidate assignments per segment index.

    Args:
        frame: the frame.
        req_index: ``(B,)`` segment index of each request.
        cands: ``(B, A, m)`` candidate assignments (detection per type, -1 missing).
        cost: ``(B, A)`` their unary costs (inf: invalid).

    Candidates that contradict a known label pay 100 per contradiction; duplicates of
    one (index, assignment) keep the lowest cost; every pooled candidate is re-fitted
    (weak perspective) for its pose.
    """
    model = frame.model
    n, m = model.n, model.m
    A = cands.shape[1]
    if frame.known_taken.any():
        f = frame.forced[req_index][:, None, :]
        cost = cost + 100.0 * ((f >= 0) & (f != cands)).sum(-1)
    flat_idx = np.repeat(req_index, A)
    det = cands.reshape(-1, m)
    c = cost.ravel()
    keep = np.isfinite(c)
    flat_idx, det, c = flat_idx[keep], det[keep], c[keep]
    # Deduplicate (index, assignment) keeping the lowest cost.
    order = np.lexsort((c,))
    flat_idx, det, c = flat_idx[order], det[order], c[order]
    key = np.concatenate([flat_idx[:, None], det], axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    first.sort()
    flat_idx, det, c = flat_idx[first], det[first], c[first]
    counts = np.bincount(flat_idx, minlength=n)
    H = max(1, int(counts.max()) if counts.size else 1)
    pdet = np.full((n, H, m), -1, dtype=np.int64)
    punary = np.full((n, H), np.inf)
    slot = np.zeros(flat_idx.shape[0], dtype=np.int64)
    seen = np.zeros(n, dtype=np.int64)
    for r, i in enumerate(flat_idx):
        slot[r] = seen[i]
        seen[i] += 1
    pdet[flat_idx, slot] = det
    punary[flat_idx, slot] = c
    mask = pdet >= 0
    segb = np.broadcast_to(np.arange(n)[:, None], (n, H))
    nass = mask.sum(-1)
    pat = np.where(nass == m, 0, 1 + np.argmin(mask, axis=-1)) if model.max_missing else 0
    fit = _wp_fit(frame.q[np.maximum(pdet, 0)], mask, model.W[segb, pat], model.P[segb], frame.fx)
    punary = np.where(fit.ok & (nass >= 4), punary, np.inf)
    return _Pools(pdet, fit.R, fit.t, fit.scale, fit.centre, punary)


@lru_cache(maxsize=16)
def _combos(m: int, k: int, max_missing: int) -> np.ndarray:
    """``(C, m)`` choices of one of ``k`` options per marker type, option ``k`` meaning
    "missing", with at most ``max_missing`` types missing."""
    grid = np.array(list(itertools.product(range(k + 1), repeat=m)), dtype=np.int64)
    return grid[(grid == k).sum(1) <= max_missing]


def _enumerate_pools(
    frame: _Frame, req_index: np.ndarray, R0: np.ndarray, t0: np.ndarray
) -> _Pools:
    """Exhaustive local search around poses: every combination of each marker's
    ``enum_nearest`` nearest detections within ``gate_px`` (or missing) is scored, and
    the ``enum_keep`` best per request are pooled.

    Unlike :func:`_build_pools` (one nearest assignment and its single-move
    alternatives), this reaches assignments two or more moves away -- a distractor
    taken for one marker *and* two markers swapped -- as long as the pose is roughly
    right (one chosen segment, or its neighbour's prediction).

    Args:
        frame: the frame.
        req_index: ``(B,)`` segment index per request.
        R0, t0: ``(B, 3, 3)``, ``(B, 3)`` poses to search around (segment -> camera, mm).
    """
    model, cfg = frame.model, frame.cfg
    m, k = model.m, min(cfg.enum_nearest, frame.N)
    P = model.P[req_index]
    qp, z = _project_q(R0, t0, P, frame.fx)  # (B, m, 2)
    diff = frame.q[None, None, :, :] - qp[:, :, None, :]
    d2 = np.einsum("bmnc,bmnc->bmn", diff, diff)  # (B, m, N)
    excl = frame.known_taken[None, :] & (frame.known_seg[None, :] != req_index[:, None])
    d2 = np.where(excl[:, None, :], np.inf, d2)
    near = np.argpartition(d2, k - 1, axis=-1)[..., :k] if k < frame.N else np.argsort(d2, -1)
    nd2 = np.take_along_axis(d2, near, axis=-1)
    opts = np.where(nd2 < cfg.gate_px**2, near, -2)  # -2: option out of the gate
    forced = frame.forced[req_index]  # (B, m)
    fm = forced >= 0
    opts = np.where(fm[..., None], -2, opts)
    opts[..., 0] = np.where(fm, forced, opts[..., 0])
    opts = np.concatenate([opts, np.full((*opts.shape[:2], 1), -1)], axis=-1)  # + missing
    opts[..., -1] = np.where(fm, -2, -1)
    combo = _combos(m, k, model.max_missing)  # (C, m)
    cands = opts[:, np.arange(m)[None, :], combo]  # (B, C, m)
    valid = ~(cands == -2).any(-1) & (z > 1.0).all(-1)[:, None]
    rb, rc = np.nonzero(valid)
    cost = np.full(cands.shape[:2], np.inf)
    if rb.size:
        c1, _ = _score(
            model,
            frame.q,
            frame.fx,
            req_index[rb],
            cands[rb, rc][:, None, :],
            None,
            frame.head,
            cfg,
        )
        cost[rb, rc] = c1[:, 0]
    keep = min(cfg.enum_keep, cost.shape[1])
    top = np.argpartition(cost, keep - 1, axis=1)[:, :keep]
    cands = np.take_along_axis(cands, top[..., None], axis=1)
    cost = np.take_along_axis(cost, top, axis=1)
    return _pool_candidates(frame, req_index, np.maximum(cands, -1), cost)


def _pairwise(frame: _Frame, pools: _Pools) -> np.ndarray:
    """``(n - 1, H, H)`` continuity cost between candidates of segments i and i + 1.

    Swing (angle between the axes) and twist of the relative rotation, the image
    displacement of the centres against the design spacing along the mean axis (at the
    mean image scale of the pair and the isocenter prior), the scale ratio, and a
    penalty per detection both candidates use.
    """
    cfg = frame.cfg
    n = pools.unary.shape[0]
    RA, RB = pools.R[:-1], pools.R[1:]  # (n-1, H, 3, 3)
    zA, zB = RA[..., 2], RB[..., 2]  # (n-1, H, 3)
    cz = np.clip(zA @ np.swapaxes(zB, -1, -2), -1.0, 1.0)  # (n-1, H, H)
    swing = np.arccos(cz)
    q10 = RA[..., 1] @ np.swapaxes(RB[..., 0], -1, -2)
    q01 = RA[..., 0] @ np.swapaxes(RB[..., 1], -1, -2)
    trq = (
        RA[..., 0] @ np.swapaxes(RB[..., 0], -1, -2)
        + RA[..., 1] @ np.swapaxes(RB[..., 1], -1, -2)
        + cz
    )
    twist = 2.0 * np.arctan2(q10 - q01, 1.0 + trq)
    gi = np.arange(n - 1)
    dz = frame.model.centre_offset(gi, gi + 1, cfg.gap_compression)  # (n-1,)
    mid = zA[:, :, None, :] + zB[:, None, :, :]
    mid /= np.maximum(np.linalg.norm(mid, axis=-1, keepdims=True), 1e-9)
    lsA = np.log(np.maximum(pools.scale[:-1], 1e-9))
    lsB = np.log(np.maximum(pools.scale[1:], 1e-9))
    ls = (lsA[:, :, None] + lsB[:, None, :] + math.log(frame.s0)) / 3.0
    pred = (np.exp(ls) * dz[:, None, None])[..., None] * mid[..., :2]
    dc = pools.centre[1:, None, :, :] - pools.centre[:-1, :, None, :] - pred
    dscale = lsB[:, None, :] - lsA[:, :, None]
    sw = math.radians(cfg.growth_swing_sigma_deg)
    tw = math.radians(cfg.growth_twist_sigma_deg)
    cost = (
        (swing / sw) ** 2
        + (twist / tw) ** 2
        + (dc[..., 0] ** 2 + dc[..., 1] ** 2) / cfg.growth_centre_sigma_px**2
        + dscale**2 / (2.0 * cfg.growth_scale_sigma**2)
    )
    dA, dB = pools.det[:-1], pools.det[1:]
    shared = (
        (dA[:, :, None, :, None] == dB[:, None, :, None, :]) & (dA[:, :, None, :, None] >= 0)
    ).sum(axis=(-1, -2))
    return cost + shared * cfg.shared_detection_cost


def _chain_dp(frame: _Frame, pools: _Pools) -> tuple[np.ndarray, np.ndarray]:
    """Best chain through the pools (Viterbi, min-plus) and per-segment margins.

    Every segment also has a "not found" state (cost ``missing_segment_cost``, no
    continuity with its neighbours). Returns the chosen entry per segment (-1: not
    found) and the margins: the min-marginal of the best other state minus the best
    total (inf when there is no other state).
    """
    cfg = frame.cfg
    n, H = pools.unary.shape
    U = np.concatenate([pools.unary, np.full((n, 1), cfg.missing_segment_cost)], axis=1)
    pw = np.zeros((max(n - 1, 0), H + 1, H + 1))
    if n > 1:
        pw[:, :H, :H] = _pairwise(frame, pools)
    alpha = np.empty((n, H + 1))
    beta = np.empty((n, H + 1))
    alpha[0] = U[0]
    for i in range(n - 1):
        alpha[i + 1] = U[i + 1] + (alpha[i][:, None] + pw[i]).min(axis=0)
    beta[n - 1] = U[n - 1]
    for i in range(n - 2, -1, -1):
        beta[i] = U[i] + (pw[i] + beta[i + 1][None, :]).min(axis=1)
    with np.errstate(invalid="ignore"):
        mu = alpha + beta - U  # (n, H + 1) min-marginals
    mu = np.where(np.isfinite(U), mu, np.inf)
    # Backtrack one consistent optimal path.
    path = np.empty(n, dtype=np.int64)
    path[n - 1] = int(np.argmin(alpha[n - 1]))
    for i in range(n - 2, -1, -1):
        path[i] = int(np.argmin(alpha[i] + pw[i][:, path[i + 1]]))
    best = mu[np.arange(n), path]
    other = mu.copy()
    other[np.arange(n), path] = np.inf
    with np.errstate(invalid="ignore"):
        margins = other.min(axis=1) - best
    margins = np.where(np.isfinite(margins), margins, np.inf)
    choice = np.where(path < H, path, -1)
    return choice, margins


def _select(
    frame: _Frame,
    chains: list[_Chain],
    previous: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
    passes: int | None = None,
) -> tuple[dict[int, _Verified], bool]:
    """Pool candidates around every chain segment (a chain shorter than the design at
    both end offsets), choose by the chain DP, repeat once around the choice (which
    adds the choice's local alternatives and fills gaps from neighbours).

    Returns the chosen assignment per found segment (with its margin) and True.
    """
    model = frame.model
    n = model.n
    idx, Rs, ts = [], [], []
    for ch in chains:
        pos = sorted(ch.segs)
        if ch.fixed_index:
            offsets, lo = [0], 0
        else:
            lo = pos[0]
            span = pos[-1] - lo + 1
            offsets = sorted({0, max(0, n - span)})
        for o in offsets:
            for p in pos:
                i = p - lo + o
                if 0 <= i < n:
                    idx.append(i)
                    Rs.append(ch.segs[p].R)
                    ts.append(ch.segs[p].t)
    if previous:
        for i, (R, t) in previous.items():
            idx.append(i)
            Rs.append(R)
            ts.append(t)
    if not idx:
        return {}, True
    pools = _build_pools(frame, np.array(idx), np.stack(Rs), np.stack(ts))
    choice, margins = _chain_dp(frame, pools)
    if model.aliases and not previous:
        pools, choice, margins = _alias_pass(frame, pools, choice)
    # Further passes: around each chosen assignment and around its neighbours'
    # predictions (repairs and gap filling); pooled with the earlier candidates.
    n_refine = frame.cfg.refine_passes if passes is None else passes
    n_enum = frame.cfg.warm_enum_passes if previous else frame.cfg.enum_passes
    for rnd in range(n_refine + n_enum):
        req = _requests_around(frame, pools, choice)
        if req is None:
            break
        old = [pools.det[i, h].copy() if h >= 0 else None for i, h in enumerate(choice)]
        build = _build_pools if rnd < n_refine else _enumerate_pools
        pools = _merge_pools(pools, build(frame, *req))
        choice, margins = _chain_dp(frame, pools)
        new = [pools.det[i, h] if h >= 0 else None for i, h in enumerate(choice)]
        if rnd + 1 < n_refine and all(
            (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))
            for a, b in zip(old, new, strict=True)
        ):
            break
    out: dict[int, _Verified] = {}
    for i in range(n):
        h = choice[i]
        if h < 0:
            continue
        out[i] = _Verified(
            pools.det[i, h].copy(),
            float(margins[i]),
            float(pools.unary[i, h]),
            pools.R[i, h],
            pools.t[i, h],
        )
    # A detection used by two chosen segments (neighbours pay for it in the DP).
    owner: dict[int, int] = {}
    for i in sorted(out):
        for d in {int(x) for x in out[i].det if x >= 0}:
            if d in owner:
                out[i].reason = out[owner[d]].reason = "detection claimed by two segments"
            else:
                owner[d] = i
    # A missing marker with an unexplained detection within two gates of where the pose
    # puts it: the assignment may be wrong (a swap that moved the pose, a distractor
    # taken instead): flag it.
    free = np.ones(frame.N, bool)
    free[list(owner)] = False
    gate2 = (2.0 * frame.cfg.gate_px) ** 2
    for i, v in out.items():
        miss = np.flatnonzero(v.det < 0)
        if miss.size == 0 or not free.any():
            continue
        qp, _ = _project_q(v.R[None], v.t[None], model.P[i][miss][None], frame.fx)
        d = frame.q[free][None, :, :] - qp[0][:, None, :]
        if ((d * d).sum(-1) < gate2).any():
            note = "an unexplained detection lies where a missing marker should be"
            v.reason = f"{v.reason}; {note}" if v.reason else note
    return out, True


def _requests_around(
    frame: _Frame, pools: _Pools, choice: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Search requests around a chosen chain: each chosen assignment's pose, and every
    segment predicted from each chosen neighbour (design spacing along its axis), both
    at the depth of the chain prior. ``(index (B,), R (B, 3, 3), t (B, 3))`` or None."""
    n = frame.model.n
    idx, Rs, ts = [], [], []
    for i in range(n):
        h = choice[i]
        if h >= 0:
            idx.append(i)
            Rs.append(pools.R[i, h])
            ts.append(_at_depth(frame, pools.t[i, h], pools.scale[i, h]))
        for nb in (i - 1, i + 1):
            if 0 <= nb < n and choice[nb] >= 0:
                R = pools.R[nb, choice[nb]]
                t = _at_depth(frame, pools.t[nb, choice[nb]], pools.scale[nb, choice[nb]])
                idx.append(i)
                Rs.append(R)
                ts.append(t + R[:, 2] * frame.step_offset(0, nb, i))
    if not idx:
        return None
    return np.array(idx), np.stack(Rs), np.stack(ts)


def _alias_pass(
    frame: _Frame, pools: _Pools, choice: np.ndarray
) -> tuple[_Pools, np.ndarray, np.ndarray]:
    """Re-match the chosen chain read with each pattern alias (both directions), so
    that the DP compares the chain against its relabelled versions: with markers
    missing, a consistently relabelled chain can fit almost as well, and only a whole
    chain comparison tells them apart (it is then the one the margins reflect)."""
    model = frame.model
    rows = [(i, h) for i, h in enumerate(choice) if h >= 0]
    if not rows:
        return pools, choice, np.full(model.n, np.inf)
    dets, segs = [], []
    for perm in model.aliases:
        inv = np.argsort(perm)
        for p in (perm, inv):
            for i, h in rows:
                d = pools.det[i, h]
                v = np.full_like(d, -1)
                v[p] = d  # detection of type k becomes type p[k]
                dets.append(v)
                segs.append(i)
    det = np.array(dets)
    seg = np.array(segs)
    mask = det >= 0
    nass = mask.sum(-1)
    pat = np.where(nass == model.m, 0, 1 + np.argmin(mask, axis=-1)) if model.max_missing else 0
    fit = _wp_fit(frame.q[np.maximum(det, 0)], mask, model.W[seg, pat], model.P[seg], frame.fx)
    ok = fit.ok & (nass >= 4)
    if not ok.any():
        return pools, choice, _chain_dp(frame, pools)[1]
    t = np.stack(
        [_at_depth(frame, tt, float(sc)) for tt, sc in zip(fit.t[ok], fit.scale[ok], strict=True)]
    )
    p2 = _build_pools(frame, seg[ok], fit.R[ok], t)
    pools = _merge_pools(pools, p2)
    choice, margins = _chain_dp(frame, pools)
    return pools, choice, margins


def _at_depth(frame: _Frame, t: np.ndarray, scale: float) -> np.ndarray:
    """``t`` moved along its ray to the depth of the mean of its scale and the prior."""
    w0 = frame.cfg.depth_prior_weight
    ls = (math.log(max(scale, 1e-9)) + w0 * math.log(frame.s0)) / (1.0 + w0)
    Z = frame.fx / math.exp(ls)
    return t * (Z / t[2]) if t[2] > 1e-6 else t


def _merge_pools(a: _Pools, b: _Pools) -> _Pools:
    """Union of two pools per segment index (an assignment in both keeps the lower cost)."""
    n = a.det.shape[0]
    det = np.concatenate([a.det, b.det], axis=1)
    unary = np.concatenate([a.unary, b.unary], axis=1)
    H = det.shape[1]
    same = (det[:, :, None, :] == det[:, None, :, :]).all(-1)  # (n, H, H)
    hi = np.arange(H)
    better = (unary[:, None, :] < unary[:, :, None]) | (
        (unary[:, None, :] == unary[:, :, None]) & (hi[None, None, :] < hi[None, :, None])
    )
    dup = (same & better).any(-1)
    unary = np.where(dup, np.inf, unary)
    fin = np.isfinite(unary)
    Hn = max(1, int(fin.sum(1).max()))
    order = np.argsort(~fin, axis=1, kind="stable")[:, :Hn]

    def take(x: np.ndarray) -> np.ndarray:
        return np.take_along_axis(x, order.reshape(n, Hn, *([1] * (x.ndim - 2))), axis=1)

    cat = [np.concatenate([u, v], axis=1) for u, v in ((a.R, b.R), (a.t, b.t))]
    scale = np.concatenate([a.scale, b.scale], axis=1)
    centre = np.concatenate([a.centre, b.centre], axis=1)
    return _Pools(take(det), take(cat[0]), take(cat[1]), take(scale), take(centre), take(unary))


# ----------------------------------------------------------------------------- public


def _check_inputs(
    design: Design,
    carm: CArm,
    uv_px: Any,
    scores: Any,
    known: Any,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    if not isinstance(design, Design):
        raise ClassificationError(f"design must be a Design, got {type(design).__name__}")
    if not isinstance(carm, CArm):
        raise ClassificationError(f"carm must be a CArm, got {type(carm).__name__}")
    try:
        uv = np.asarray(uv_px, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ClassificationError(f"uv_px must be an (N, 2) array of pixels ({exc})") from exc
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ClassificationError(f"uv_px must have shape (N, 2), got {uv.shape}")
    bad = np.flatnonzero(~np.isfinite(uv).all(axis=1))
    if bad.size:
        raise ClassificationError(
            f"uv_px contains non-finite values (NaN or inf) at detection {int(bad[0])}"
        )
    n_det = uv.shape[0]
    sc = None
    if scores is not None:
        try:
            sc = np.asarray(scores, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ClassificationError(f"scores must be an (N,) array ({exc})") from exc
        if sc.shape != (n_det,):
            raise ClassificationError(f"scores must have shape ({n_det},), got {sc.shape}")
        if not np.isfinite(sc).all():
            raise ClassificationError("scores contains non-finite values (NaN or inf)")
    kn = None
    if known is not None:
        try:
            kn_f = np.asarray(known)
        except (TypeError, ValueError) as exc:
            raise ClassificationError(f"known must be an (N, 2) int array ({exc})") from exc
        if kn_f.shape != (n_det, 2):
            raise ClassificationError(f"known must have shape ({n_det}, 2), got {kn_f.shape}")
        if not np.issubdtype(kn_f.dtype, np.integer):
            if not np.isfinite(kn_f.astype(float)).all() or (kn_f != np.round(kn_f)).any():
                raise ClassificationError("known must hold integers (-1 for unknown)")
        kn = kn_f.astype(np.int64)
        n, m = len(design.segments), len(design.markers)
        unknown = (kn[:, 0] == -1) & (kn[:, 1] == -1)
        lab = ~unknown
        bad = np.flatnonzero(
            lab & ((kn[:, 0] < 0) | (kn[:, 0] >= n) | (kn[:, 1] < 0) | (kn[:, 1] >= m))
        )
        if bad.size:
            r = int(bad[0])
            raise ClassificationError(
                f"known[{r}] = {kn[r].tolist()}: segment must be in 0..{n - 1} and type in "
                f"0..{m - 1} (or both -1 for unknown)"
            )
        pairs = kn[lab]
        if len(pairs):
            keys = pairs[:, 0] * m + pairs[:, 1]
            uniq, counts = np.unique(keys, return_counts=True)
            if (counts > 1).any():
                k = int(uniq[np.argmax(counts > 1)])
                raise ClassificationError(
                    f"known labels give segment {k // m} type {k % m} to more than one detection"
                )
        if not lab.any():
            kn = None
    return uv, sc, kn


def _status(
    cfg: ClassifierConfig,
    n_markers: int,
    margin: float,
    rms: float,
    pose_reason: str,
    reason: str,
    index_unique: bool,
) -> tuple[SegmentStatus, float, str]:
    """Status, confidence and reason of one segment from its margin and RMS."""
    if n_markers < 4:
        return SegmentStatus.FAILED, 0.0, reason or "fewer than 4 markers matched"
    if pose_reason:
        return SegmentStatus.FAILED, 0.0, pose_reason
    if not rms <= cfg.max_rms_px:
        return SegmentStatus.FAILED, 0.0, f"reprojection RMS {rms:.2f} px > {cfg.max_rms_px} px"
    c_margin = (
        1.0 - 0.5 ** (max(margin, 0.0) / cfg.ambiguity_margin) if np.isfinite(margin) else 1.0
    )
    c_rms = (
        1.0
        if rms <= cfg.ok_rms_px
        else max(0.0, 1.0 - (rms - cfg.ok_rms_px) / (cfg.max_rms_px - cfg.ok_rms_px + 1e-9))
    )
    conf = c_margin * c_rms * (1.0 if index_unique else 0.25)
    reasons = []
    if reason:
        reasons.append(reason)
    if margin < cfg.ambiguity_margin:
        reasons.append(f"another assignment is almost as good (margin {margin:.1f})")
    if rms > cfg.ok_rms_px:
        reasons.append(f"reprojection RMS {rms:.2f} px > {cfg.ok_rms_px} px")
    if not index_unique:
        reasons.append("segment index offset of the chain undetermined")
    if reasons:
        return SegmentStatus.AMBIGUOUS, float(cap_ambiguous(conf)), "; ".join(reasons)
    return SegmentStatus.OK, float(conf), ""


def _assemble(
    frame: _Frame,
    ver: dict[int, _Verified],
    poses: dict[int, tuple[np.ndarray, np.ndarray, float, str]],
    index_unique: bool,
    timings: dict[str, float],
    warm: bool,
) -> Classification:
    model, cfg = frame.model, frame.cfg
    segments = []
    labels = np.full((frame.N, 2), -1, dtype=np.int64)
    nan3 = np.full(3, np.nan)
    for i in range(model.n):
        v = ver.get(i)
        if v is None:
            segments.append(
                SegmentAssignment(
                    i,
                    np.full(model.m, -1, dtype=np.int64),
                    SegmentStatus.FAILED,
                    0.0,
                    np.full((3, 3), np.nan),
                    nan3.copy(),
                    float("nan"),
                    0,
                    0.0,
                    "no markers matched",
                )
            )
            continue
        nm = int((v.det >= 0).sum())
        R, t, rms, preason = poses.get(i, (np.full((3, 3), np.nan), nan3.copy(), float("nan"), ""))
        status, conf, reason = _status(cfg, nm, v.margin, rms, preason, v.reason, index_unique)
        det = v.det.copy()
        if status == SegmentStatus.FAILED:
            R, t, rms = np.full((3, 3), np.nan), nan3.copy(), float("nan")
        segments.append(SegmentAssignment(i, det, status, conf, R, t, rms, nm, v.margin, reason))
        if status != SegmentStatus.FAILED:
            for k in range(model.m - 1, -1, -1):
                if det[k] >= 0:
                    labels[det[k]] = (i, k)
    if cfg.ok_needs_neighbours:
        segments = _neighbour_rule(segments)
    return Classification(tuple(segments), labels, timings, warm, index_unique)


def _neighbour_rule(segments: list[SegmentAssignment]) -> list[SegmentAssignment]:
    """Downgrade an ``ok`` segment that is not inside a run of three ``ok`` segments
    (one pass, on the statuses each segment gets from its own margin and RMS).

    Wrong assignments come in runs along the chain (a chain read one or two segments
    off, or relabelled by a pattern alias): each segment of such a run can have a large
    margin, because its alternative -- the whole run moved at once -- is not a
    single-segment change. A segment is only trusted when the chain agrees around it:
    the window of three consecutive segments centred on it (moved inward at the ends
    of the graft, so every segment needs the same support) must be ``ok``.
    """
    n = len(segments)
    ok = np.array([s.status == SegmentStatus.OK for s in segments])
    if n < 3:
        return segments
    out = []
    for i, s in enumerate(segments):
        lo = min(max(i - 1, 0), n - 3)
        if ok[i] and not ok[lo : lo + 3].all():
            note = "a neighbouring segment is ambiguous or failed"
            s = replace(
                s,
                status=SegmentStatus.AMBIGUOUS,
                confidence=cap_ambiguous(s.confidence),
                reason=note,
            )
        out.append(s)
    return out


def _all_failed(frame: _Frame, reason: str, timings: dict[str, float]) -> Classification:
    model = frame.model
    segs = tuple(
        SegmentAssignment(
            i,
            np.full(model.m, -1, dtype=np.int64),
            SegmentStatus.FAILED,
            0.0,
            np.full((3, 3), np.nan),
            np.full(3, np.nan),
            float("nan"),
            0,
            0.0,
            reason,
        )
        for i in range(model.n)
    )
    return Classification(segs, np.full((frame.N, 2), -1, dtype=np.int64), timings, False, False)


def classify_markers(
    design: Design,
    carm: CArm,
    uv_px: np.ndarray,
    scores: np.ndarray | None = None,
    *,
    previous: Classification | None = None,
    config: ClassifierConfig | None = None,
    known: np.ndarray | None = None,
) -> Classification:
    """Assign detected marker centres to (segment, marker type) and solve segment poses.

    Args:
        design: the stent graft design (its marker pattern is the same on every segment).
        carm: the C-arm geometry of the frame (intrinsics; the view angles are not used).
        uv_px: ``(N, 2)`` detected marker centres (pixels, column/row).
        scores: optional ``(N,)`` detection scores; validated, not used by the current
            method (every detection is treated alike).
        previous: the previous frame's result, for a warm start (its segment poses
            predict this frame's markers); falls back to a cold start when they do not.
        config: thresholds (default :class:`ClassifierConfig`).
        known: optional ``(N, 2)`` int, ``(segment, type)`` already known per detection,
            ``(-1, -1)`` unknown. All known: the poses are solved from them and flagged;
            some known: they are kept and the rest classified around them.

    Returns:
        :class:`Classification`; fewer than 4 detections give every segment ``failed``.

    Raises:
        ClassificationError: bad shapes, non-finite values, labels out of range or a
            (segment, type) given to two detections.
    """
    t_start = time.perf_counter()
    cfg = config if config is not None else ClassifierConfig()
    if not isinstance(cfg, ClassifierConfig):
        raise ClassificationError(f"config must be a ClassifierConfig, got {type(cfg).__name__}")
    uv, _, kn = _check_inputs(design, carm, uv_px, scores, known)
    model = _model(design)
    frame = _Frame(model, carm, uv, cfg, kn)
    timings: dict[str, float] = {}
    if frame.N < 4:
        timings["total"] = (time.perf_counter() - t_start) * 1e3
        return _all_failed(frame, "fewer than 4 detections", timings)

    if kn is not None and (kn[:, 0] >= 0).all():
        return _solve_known(frame, timings, t_start)

    if previous is not None:
        t0 = time.perf_counter()
        result = _warm(frame, previous, timings)
        timings["warm"] = (time.perf_counter() - t0) * 1e3
        if result is not None:
            timings["total"] = (time.perf_counter() - t_start) * 1e3
            return result

    t0 = time.perf_counter()
    chains = _make_seeds(frame)
    t1 = time.perf_counter()
    timings["seeds"] = (t1 - t0) * 1e3
    chains = _grow(frame, chains)
    t2 = time.perf_counter()
    timings["growth"] = (t2 - t1) * 1e3
    if not chains:
        timings["total"] = (time.perf_counter() - t_start) * 1e3
        return _all_failed(frame, "no marker pattern found", timings)
    ver, unique = _select(frame, chains)
    t3 = time.perf_counter()
    timings["verify"] = (t3 - t2) * 1e3
    poses = _solve_poses(frame, ver, cfg.pose_solver)
    t4 = time.perf_counter()
    timings["pose"] = (t4 - t3) * 1e3
    result = _assemble(frame, ver, poses, unique, timings, False)
    timings["total"] = (time.perf_counter() - t_start) * 1e3
    return result


def _solve_known(frame: _Frame, timings: dict[str, float], t_start: float) -> Classification:
    """Every detection labelled: solve the poses and flag them on their RMS."""
    model = frame.model
    ver = {}
    for i in range(model.n):
        det = frame.forced[i]
        if (det >= 0).any():
            ver[i] = _Verified(det.copy(), float("inf"), 0.0, np.eye(3), np.zeros(3))
    t0 = time.perf_counter()
    poses = _solve_poses(frame, ver, "rpnp")
    timings["pose"] = (time.perf_counter() - t0) * 1e3
    result = _assemble(frame, ver, poses, True, timings, False)
    timings["total"] = (time.perf_counter() - t_start) * 1e3
    return result


def _warm(
    frame: _Frame, previous: Classification, timings: dict[str, float]
) -> Classification | None:
    """Warm start from the previous frame's poses; None when it does not suffice."""
    model, cfg = frame.model, frame.cfg
    if not isinstance(previous, Classification):
        raise ClassificationError(
            f"previous must be a Classification, got {type(previous).__name__}"
        )
    if len(previous.segments) != model.n:
        return None
    prev = {
        s.index: (np.asarray(s.R, float), np.asarray(s.t, float))
        for s in previous.segments
        if s.status in (SegmentStatus.OK, SegmentStatus.AMBIGUOUS)
        and np.isfinite(s.R).all()
        and np.isfinite(s.t).all()
    }
    if len(prev) < max(1, math.ceil(cfg.warm_min_fraction * model.n)):
        return None
    ver, _ = _select(frame, [], prev, passes=cfg.warm_refine_passes)
    if len(ver) < max(1, math.ceil(cfg.warm_min_fraction * model.n)):
        return None
    t1 = time.perf_counter()
    poses = _solve_poses(frame, ver, cfg.warm_pose_solver)
    timings["pose"] = (time.perf_counter() - t1) * 1e3
    return _assemble(frame, ver, poses, True, timings, True)
