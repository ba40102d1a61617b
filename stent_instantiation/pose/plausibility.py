"""Whether segment poses are physically possible for the C-arm that saw them.

A pose can fit its markers well and still be nonsense: 27 labelled centres inside 5 px
are fitted exactly by segments 7.5 m from the focal spot, far beyond the detector, and
pure noise is explained by segments 1.4 km away. The reprojection error cannot tell;
these checks can. A posed segment is *plausible* when

1. **between the focal spot and the detector**: each of its markers (placed with the
   pose and the radial scale, ``R diag(s, s, 1) p + t``) has a depth
   ``z`` in ``[depth_margin_mm, source_to_detector_mm - depth_margin_mm]``;
2. **in the field of view**: each marker projects inside the image, widened on every
   side by ``fov_margin_fraction`` of the image's larger side (a segment at the edge
   of the image may have a marker just outside it);
3. **radial scale within its prior**: ``s`` inside the radial-scale prior's band,
   ``|log s| <= scale_sigmas * sqrt(graft_sigma² + segment_sigma²)``, and strictly
   inside the fit's clipping range ``(min_scale, max_scale)``
   (:class:`~stent_instantiation.pose.radial_scale.RadialScaleConfig`): a scale at the
   clip is one the data wanted beyond it;
4. **consistent with its neighbours**: for every other posed segment passing 1-3, at
   design centre distance ``D`` along the graft axis, the two centres are at most
   ``neighbour_max_lateral * D`` apart across the viewing ray (the graft's fabric does
   not stretch; the depth is left out, because a single segment's depth is its least
   certain coordinate -- the shape stage's continuity constraints fix it) and at least
   ``neighbour_min_distance * D`` apart in 3D (segments do not overlap). Inconsistent
   pairs are resolved greedily: the segment in the most inconsistent pairs (ties: the
   fewest consistent ones; still tied: all of them) is implausible, its pairs are
   dropped, and so on until every remaining pair is consistent.

The margins were chosen on the evaluation protocol's poses (``quick`` seed 0, ``paper``
seed 1, synthetic centres; every ``ok`` and ``ambiguous`` segment): depths 580-1073 mm
at SID 1195 mm, no marker outside the image, radial scales 0.85-1.11, lateral centre
distance at most 1.40 D, 3D centre distance at least 0.35 D.

Units: mm and pixels (DESIGN.md). Every function here is pure and works on arrays.

Speed (issue #17: this runs on every frame): checks 1-3 and the pair distances of
check 4 are first computed for all segments (pairs) at once; a segment or pair that
passes every test by more than a relative ``_CLEAR`` margin is plausible without
more ado, and only the others go through the one-at-a-time checks that write the
reasons -- so a borderline value is still judged by exactly the per-segment arithmetic,
and the results (verdicts and reasons) are those of the per-segment code alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.pose.radial_scale import RadialScaleConfig

__all__ = [
    "Plausibility",
    "PlausibilityConfig",
    "PlausibilityError",
    "radial_scale_band",
    "segment_plausibility",
]


class PlausibilityError(StentInstantiationError):
    """Bad input to :func:`segment_plausibility` (shapes or configuration)."""


@dataclass(frozen=True)
class PlausibilityConfig:
    """Margins of the plausibility checks (module docstring).

    Attributes:
        enabled: run the checks (False: every segment is plausible).
        depth_margin_mm: least distance of a marker from the focal spot and from the
            detector plane, along the central ray (mm).
        fov_margin_fraction: the image widened by this fraction of its larger side on
            every side (a marker may project that far outside the image).
        scale_sigmas: half-width of the radial scale's band, in standard deviations of
            its prior (``graft_sigma`` and ``segment_sigma`` combined).
        neighbour_max_lateral: largest centre distance across the viewing ray between
            two segments, in units of their design centre distance.
        neighbour_min_distance: smallest 3D centre distance between two segments, in
            units of their design centre distance.
        neighbours_after_shape: run the neighbours' check on the shape stage's poses
            too (:class:`~stent_instantiation.pipeline.Instantiator`), not only on the
            poses before it. The shape stage's continuity constraints move segments
            along the viewing ray; two segments that explain the same detections at
            different depths end up on top of each other there.
        require_adjacent_pair: a graft of two or more segments is instantiated only when
            two adjacent segments are posed (``ok`` / ``ambiguous``), each confirming the
            other through the neighbours' check; one posed segment among interpolated
            ones is what a classifier finds in noise (a lone five-point pattern among a
            hundred or more detections), and a graft built from it would be almost all
            interpolation.

    Raises:
        PlausibilityError: a field out of its range (names the field and the value).
    """

    enabled: bool = True
    depth_margin_mm: float = 50.0
    fov_margin_fraction: float = 0.1
    scale_sigmas: float = 4.0
    neighbour_max_lateral: float = 2.0
    neighbour_min_distance: float = 0.15
    neighbours_after_shape: bool = True
    require_adjacent_pair: bool = True

    def __post_init__(self) -> None:
        for name in ("depth_margin_mm", "fov_margin_fraction", "neighbour_min_distance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise PlausibilityError(f"PlausibilityConfig.{name} must be >= 0, got {value!r}")
        for name in ("scale_sigmas", "neighbour_max_lateral"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise PlausibilityError(f"PlausibilityConfig.{name} must be > 0, got {value!r}")


@dataclass(frozen=True)
class Plausibility:
    """The verdict of :func:`segment_plausibility`, one entry per segment.

    Attributes:
        plausible: ``(n,)`` bool; True for segments that were not checked.
        reasons: why each implausible segment is implausible ("" for the others).
    """

    plausible: np.ndarray
    reasons: tuple[str, ...]

    @property
    def n_implausible(self) -> int:
        """Number of implausible segments."""
        return int((~self.plausible).sum())


def radial_scale_band(
    scale_config: RadialScaleConfig, config: PlausibilityConfig
) -> tuple[float, float]:
    """``(lo, hi)``: the plausible radial scales, open at the fit's clipping bounds.

    The prior's band ``exp(±scale_sigmas * sigma)`` (``sigma`` the graft's and a
    segment's standard deviations combined) intersected with ``[min_scale, max_scale]``.
    Without a graft prior (``graft_sigma`` None) the common scale is free, and so is
    every segment's within the clipping range.
    """
    if scale_config.graft_sigma is None:
        return scale_config.min_scale, scale_config.max_scale
    sigma = math.hypot(scale_config.graft_sigma, scale_config.segment_sigma)
    half = config.scale_sigmas * sigma
    return (
        max(scale_config.min_scale, math.exp(-half)),
        min(scale_config.max_scale, math.exp(half)),
    )


def segment_plausibility(
    R: np.ndarray,
    t: np.ndarray,
    radial_scale: np.ndarray,
    markers_local: np.ndarray,
    centre_heights_mm: np.ndarray,
    carm: CArm,
    checked: np.ndarray | None = None,
    config: PlausibilityConfig | None = None,
    scale_config: RadialScaleConfig | None = None,
    neighbours: bool = True,
) -> Plausibility:
    """Check every segment pose against the C-arm and its neighbours (module docstring).

    Args:
        R: ``(n, 3, 3)`` rotations, segment frame -> X-ray source frame.
        t: ``(n, 3)`` translations (mm): the segment centres in the X-ray source frame.
        radial_scale: ``(n,)`` radial scales (1: as designed).
        markers_local: ``(n, m, 3)`` the design's markers in each segment's frame (mm).
        centre_heights_mm: ``(n,)`` each segment centre's height along the graft axis in
            the design (mm): the design spacing of two segments is their difference.
        carm: the view (source-to-detector distance, intrinsics, image size).
        checked: ``(n,)`` bool, the segments to check (the posed ones; default all).
            The others are reported plausible and are nobody's neighbour.
        config: the margins (:class:`PlausibilityConfig`).
        scale_config: the radial scale's prior and bounds (default
            :class:`~stent_instantiation.pose.radial_scale.RadialScaleConfig`).
        neighbours: run check 4 (False: checks 1-3 only).

    Returns:
        :class:`Plausibility`.

    Raises:
        PlausibilityError: inconsistent shapes.
    """
    cfg = config or PlausibilityConfig()
    R, t, scale, P, heights = _checked_arrays(R, t, radial_scale, markers_local, centre_heights_mm)
    n = len(R)
    todo = np.ones(n, bool) if checked is None else np.asarray(checked, dtype=bool).reshape(n)
    reasons = [""] * n
    if not cfg.enabled:
        return Plausibility(np.ones(n, bool), tuple(reasons))
    band = radial_scale_band(scale_config or RadialScaleConfig(), cfg)
    clear = _clearly_plausible(R, t, scale, P, carm, cfg, band)
    for i in np.flatnonzero(todo & ~clear):
        reasons[i] = _own_reason(R[i], t[i], scale[i], P[i], carm, cfg, band)
    if neighbours:
        alive = [int(i) for i in np.flatnonzero(todo) if not reasons[i]]
        for i, why in _neighbour_reasons(t, heights, alive, cfg).items():
            reasons[i] = why
    plausible = np.array([not r for r in reasons], dtype=bool)
    return Plausibility(plausible, tuple(reasons))


def _checked_arrays(
    R: np.ndarray, t: np.ndarray, scale: np.ndarray, P: np.ndarray, heights: np.ndarray
) -> tuple[np.ndarray, ...]:
    """The inputs as float arrays of matching shapes (:func:`segment_plausibility`)."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    scale = np.asarray(scale, dtype=float)
    P = np.asarray(P, dtype=float)
    heights = np.asarray(heights, dtype=float)
    n = len(R)
    if (
        R.shape != (n, 3, 3)
        or t.shape != (n, 3)
        or scale.shape != (n,)
        or P.ndim != 3
        or P.shape[0] != n
        or P.shape[2] != 3
        or heights.shape != (n,)
    ):
        raise PlausibilityError(
            "segment_plausibility needs R (n, 3, 3), t (n, 3), radial_scale (n,), "
            f"markers_local (n, m, 3), centre_heights_mm (n,); got R {R.shape}, t {t.shape}, "
            f"radial_scale {scale.shape}, markers_local {P.shape}, "
            f"centre_heights_mm {heights.shape}"
        )
    return R, t, scale, P, heights


#: A value farther than this (relative) inside every threshold passes without the
#: one-at-a-time check (module docstring, "Speed"); rounding differences between the
#: batched and the per-segment arithmetic are ~1e-15 relative.
_CLEAR = 1e-9


def _clearly_plausible(
    R: np.ndarray,
    t: np.ndarray,
    scale: np.ndarray,
    P: np.ndarray,
    carm: CArm,
    cfg: PlausibilityConfig,
    band: tuple[float, float],
) -> np.ndarray:
    """``(n,)`` bool: segments that pass checks 1-3 by more than ``_CLEAR`` (a prefilter)."""
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        X = np.einsum(
            "nij,nmj->nmi", R, P * np.stack([scale, scale, np.ones_like(scale)], 1)[:, None]
        )
        X += t[:, None]
        z = X[..., 2]
        lo_z, hi_z = cfg.depth_margin_mm, carm.source_to_detector_mm - cfg.depth_margin_mm
        ok = (z.min(1) > lo_z + _CLEAR * abs(lo_z) + _CLEAR) & (
            z.max(1) < hi_z - _CLEAR * abs(hi_z) - _CLEAR
        )
        width, height = carm.image_size_px
        margin = cfg.fov_margin_fraction * max(width, height)
        f = np.asarray(carm.f_px, dtype=float)
        c = np.asarray(carm.principal_point_px, dtype=float)
        uv = f * X[..., :2] / z[..., None] + c
        low = -0.5 - margin
        high = np.array([width, height], dtype=float) - 0.5 + margin
        slack = _CLEAR * (np.abs(high) + abs(low) + 1.0)
        ok &= np.all((uv > low + slack) & (uv < high - slack), axis=(1, 2))
        lo_s, hi_s = band
        ok &= (scale > lo_s * (1 + 1e-9) * (1 + _CLEAR)) & (
            scale < hi_s * (1 - 1e-9) * (1 - _CLEAR)
        )
        ok &= np.isfinite(X).all(axis=(1, 2))
    return ok


def _own_reason(
    R: np.ndarray,
    t: np.ndarray,
    scale: float,
    P: np.ndarray,
    carm: CArm,
    cfg: PlausibilityConfig,
    band: tuple[float, float],
) -> str:
    """Why one segment's own pose is implausible (checks 1-3), or ""."""
    if not (np.isfinite(R).all() and np.isfinite(t).all() and math.isfinite(scale)):
        return "implausible pose: not finite"
    X = (P * np.array([scale, scale, 1.0])) @ R.T + t
    z = X[:, 2]
    lo_z, hi_z = cfg.depth_margin_mm, carm.source_to_detector_mm - cfg.depth_margin_mm
    if z.min() < lo_z or z.max() > hi_z:
        worst = float(z.min() if z.min() < lo_z else z.max())
        return (
            f"implausible pose: a marker at depth {worst:.0f} mm, outside [{lo_z:.0f}, "
            f"{hi_z:.0f}] mm between the focal spot and the detector"
        )
    width, height = carm.image_size_px
    margin = cfg.fov_margin_fraction * max(width, height)
    fx, fy = carm.f_px
    cu, cv = carm.principal_point_px
    uv = np.column_stack([fx * X[:, 0] / z + cu, fy * X[:, 1] / z + cv])
    low = -0.5 - margin
    outside = (uv < low) | (uv > np.array([width, height]) - 0.5 + margin)
    if outside.any():
        u, v = uv[np.flatnonzero(outside.any(axis=1))[0]]
        return (
            f"implausible pose: a marker projects to ({u:.0f}, {v:.0f}) px, outside the "
            f"{width} x {height} image and its {margin:.0f} px margin"
        )
    lo_s, hi_s = band
    at_clip = scale <= lo_s * (1 + 1e-9) or scale >= hi_s * (1 - 1e-9)
    if not lo_s <= scale <= hi_s or at_clip:
        return (
            f"implausible pose: radial scale {scale:.3f} outside its prior ({lo_s:.3f}, {hi_s:.3f})"
        )
    return ""


def _pair_reason(ci: np.ndarray, cj: np.ndarray, spacing_mm: float, cfg: PlausibilityConfig) -> str:
    """Why two segment centres ``(3,)`` at design distance ``spacing_mm`` disagree, or ""."""
    d = cj - ci
    ray = ci + cj
    norm = float(np.linalg.norm(ray))
    u = ray / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
    lateral = float(np.linalg.norm(d - u * float(u @ d)))
    if lateral > cfg.neighbour_max_lateral * spacing_mm:
        return (
            f"{lateral:.1f} mm across the view (design spacing {spacing_mm:.1f} mm, at most "
            f"{cfg.neighbour_max_lateral:g} x)"
        )
    dist = float(np.linalg.norm(d))
    if dist < cfg.neighbour_min_distance * spacing_mm:
        return (
            f"{dist:.1f} mm away (design spacing {spacing_mm:.1f} mm, at least "
            f"{cfg.neighbour_min_distance:g} x)"
        )
    return ""


def _clear_pairs(
    t: np.ndarray, heights: np.ndarray, alive: list[int], cfg: PlausibilityConfig
) -> dict[tuple[int, int], bool]:
    """Per pair ``(i, j)`` of ``alive`` whether it passes check 4 by more than ``_CLEAR``."""
    if len(alive) < 2:
        return {}
    a = np.asarray(alive)
    ia, ja = np.triu_indices(len(a), 1)
    i, j = a[ia], a[ja]
    ci, cj = t[i], t[j]
    d = cj - ci
    ray = ci + cj
    norm = np.linalg.norm(ray, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(norm[:, None] > 0, ray / np.where(norm > 0, norm, 1.0)[:, None], [0, 0, 1.0])
        lateral = np.linalg.norm(d - u * np.einsum("ki,ki->k", u, d)[:, None], axis=1)
        spacing = np.abs(heights[j] - heights[i])
        dist = np.linalg.norm(d, axis=1)
        ok = (lateral < cfg.neighbour_max_lateral * spacing * (1 - _CLEAR) - _CLEAR) & (
            dist > cfg.neighbour_min_distance * spacing * (1 + _CLEAR) + _CLEAR
        )
    return {(int(p), int(q)): bool(k) for p, q, k in zip(i, j, ok, strict=True)}


def _neighbour_reasons(
    t: np.ndarray, heights: np.ndarray, alive: list[int], cfg: PlausibilityConfig
) -> dict[int, str]:
    """Segments made implausible by their neighbours (check 4), with their reasons."""
    bad: dict[tuple[int, int], str] = {}
    good: set[tuple[int, int]] = set()
    clear = _clear_pairs(t, heights, alive, cfg)
    for a, i in enumerate(alive):
        for j in alive[a + 1 :]:
            if clear.get((i, j), False):
                good.add((i, j))
                continue
            why = _pair_reason(t[i], t[j], abs(float(heights[j] - heights[i])), cfg)
            if why:
                bad[(i, j)] = why
            else:
                good.add((i, j))
    out: dict[int, str] = {}
    while bad:
        n_bad = {k: sum(k in p for p in bad) for k in {k for p in bad for k in p}}
        n_good = {k: sum(k in p for p in good) for k in n_bad}
        top = max(n_bad.values())
        tied = [k for k in n_bad if n_bad[k] == top]
        fewest = min(n_good[k] - n_bad[k] for k in tied)
        for k in sorted(k for k in tied if n_good[k] - n_bad[k] == fewest):
            pair = next(p for p in sorted(bad) if k in p)
            other = pair[1] if pair[0] == k else pair[0]
            out[k] = f"implausible pose: centre {bad[pair]} from segment {other}'s"
        bad = {p: w for p, w in bad.items() if p[0] not in out and p[1] not in out}
        good = {p for p in good if p[0] not in out and p[1] not in out}
    return out
