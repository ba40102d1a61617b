"""Does a frame's set of detections look like noise rather than a stent graft?

A frame without a graft in it -- a noisy or textured image, salt-and-pepper noise, the
wrong input -- still gives the detector a hundred or more "markers", and the
classifier, asked to explain them, finds segment patterns in them: the soak of issue
#19 published segments 0.5-1.5 m from the focal spot for 50 of 56 such frames. Such a
frame is rejected before classification, on three kinds of evidence:

1. **Count.** More than ``max_count_factor`` times the design's marker count (every
   segment's markers) is noise, whatever the layout.
2. **Spatial statistics.** A graft's markers are clustered: five per segment within a
   few segment radii, the segments side by side, the whole graft on a small part of the
   image. Uniform noise is not. The Clark-Evans test compares the mean nearest-neighbour
   distance ``d`` with its value under complete spatial randomness (CSR) of the same
   count ``N`` in the image (area ``A``, perimeter ``L``), with Donnelly's edge
   correction (Donnelly 1978)::

       E[d] = 0.5 sqrt(A / N) + (0.0514 + 0.041 / sqrt(N)) L / N
       Var[d] = 0.0703 A / N² + 0.037 L sqrt(A / N⁵)
       z = (d - E[d]) / sqrt(Var[d])

   ``z`` is about standard normal for CSR and very negative for a graft (-6 to -20 on
   the evaluation's frames). A frame with at least ``min_count_factor`` times the
   design's marker count (and ``min_detections``) whose ``z`` is above
   ``-clustering_z`` is noise: far more detections than markers, and no structure among
   them. Fewer detections are left to the classifier and the plausibility checks
   (:mod:`stent_instantiation.pose.plausibility`): the test has little power on a
   handful of points, and none against a graft among as many uniform false positives
   as it has markers (a thoracic graft's markers, 60 px apart on a 512 px image, are
   then not clustered enough at the nearest-neighbour scale: ``z`` up to +1.4 over the
   13 paper views), which the classifier still solves in part. At 2.5 x every shipped
   design's marker count is at most 100.
3. **Scores.** With detection scores, the same test is run on the design's marker
   count of best-scoring detections as well (real markers score high, false positives
   low): the frame is noise only when neither the whole set nor its best-scoring part
   is clustered, so a graft seen among many weak false positives is kept. Random
   scores on noise pick a random subset, as uniform as the whole.

The image is the CSR region: ``[-0.5, width - 0.5] x [-0.5, height - 0.5]`` (pixel
centres, DESIGN.md), widened to the detections' bounding box when some fall outside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from stent_instantiation.errors import StentInstantiationError

__all__ = [
    "NoiseFrameConfig",
    "NoiseFrameError",
    "NoiseVerdict",
    "assess_noise_frame",
    "clark_evans_z",
]


class NoiseFrameError(StentInstantiationError):
    """A frame whose detections look like noise (the message says why); or bad input."""


@dataclass(frozen=True)
class NoiseFrameConfig:
    """Thresholds of :func:`assess_noise_frame` (module docstring).

    Attributes:
        enabled: run the test (False: no frame is noise).
        max_count_factor: more detections than this times the design's marker count is
            noise.
        min_count_factor: the spatial test runs on frames with at least this times the
            design's marker count.
        min_detections: ... and at least this many detections (each tested set).
        clustering_z: a set is clustered when its Clark-Evans ``z`` is at most
            ``-clustering_z`` (about the one-sided p = 3e-5 of CSR at 4).

    Raises:
        NoiseFrameError: a field out of its range (names the field and the value).
    """

    enabled: bool = True
    max_count_factor: float = 8.0
    min_count_factor: float = 2.5
    min_detections: int = 8
    clustering_z: float = 4.0

    def __post_init__(self) -> None:
        for name in ("max_count_factor", "min_count_factor", "clustering_z"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise NoiseFrameError(f"NoiseFrameConfig.{name} must be > 0, got {value!r}")
        if isinstance(self.min_detections, bool) or not isinstance(self.min_detections, int):
            raise NoiseFrameError(
                f"NoiseFrameConfig.min_detections must be an int, got {self.min_detections!r}"
            )
        if self.min_detections < 3:
            raise NoiseFrameError(
                f"NoiseFrameConfig.min_detections must be >= 3, got {self.min_detections!r}"
            )


@dataclass(frozen=True)
class NoiseVerdict:
    """What :func:`assess_noise_frame` found.

    Attributes:
        is_noise: the frame looks like noise.
        reason: why ("" when it does not).
        n_detections: detections in the frame.
        z_all: Clark-Evans ``z`` of all detections (NaN: not tested).
        z_best: the same for the design's marker count of best-scoring detections (NaN:
            no scores, or not tested).
    """

    is_noise: bool
    reason: str
    n_detections: int
    z_all: float = float("nan")
    z_best: float = float("nan")


def clark_evans_z(uv_px: np.ndarray, image_size_px: tuple[int, int]) -> float:
    """Clark-Evans ``z`` of points ``(N, 2)`` (px) against CSR in the image (module docstring).

    Args:
        uv_px: ``(N, 2)`` finite points, ``N >= 2``.
        image_size_px: ``(width, height)``.

    Returns:
        ``z``: about N(0, 1) for uniform points, negative for clustered ones, positive
        for regular ones.

    Raises:
        NoiseFrameError: fewer than 2 points, or not an ``(N, 2)`` finite array.
    """
    uv = np.asarray(uv_px, dtype=float)
    if uv.ndim != 2 or uv.shape[1] != 2 or len(uv) < 2 or not np.isfinite(uv).all():
        raise NoiseFrameError(
            f"clark_evans_z needs an (N, 2) finite array with N >= 2, got shape {uv.shape}"
        )
    width, height = image_size_px
    lo = np.minimum(uv.min(axis=0), -0.5)
    hi = np.maximum(uv.max(axis=0), np.array([width, height], dtype=float) - 0.5)
    side = np.maximum(hi - lo, 1.0)
    area, perimeter = float(side[0] * side[1]), float(2.0 * (side[0] + side[1]))
    n = len(uv)
    mean_nn = float(cKDTree(uv).query(uv, k=2)[0][:, 1].mean())
    expected = 0.5 * math.sqrt(area / n) + (0.0514 + 0.041 / math.sqrt(n)) * perimeter / n
    variance = 0.0703 * area / n**2 + 0.037 * perimeter * math.sqrt(area / n**5)
    return (mean_nn - expected) / math.sqrt(variance)


def assess_noise_frame(
    uv_px: np.ndarray,
    n_markers: int,
    image_size_px: tuple[int, int],
    scores: np.ndarray | None = None,
    config: NoiseFrameConfig | None = None,
) -> NoiseVerdict:
    """Whether a frame's detections look like noise (module docstring).

    Args:
        uv_px: ``(N, 2)`` finite detection centres (px).
        n_markers: the design's marker count (segments times markers per segment).
        image_size_px: ``(width, height)`` of the frame.
        scores: ``(N,)`` finite detection scores (higher: more marker-like), or None.
        config: thresholds (:class:`NoiseFrameConfig`).

    Returns:
        :class:`NoiseVerdict`.

    Raises:
        NoiseFrameError: ``uv_px`` or ``scores`` of the wrong shape or not finite, or
            ``n_markers`` < 1.
    """
    cfg = config or NoiseFrameConfig()
    uv = np.asarray(uv_px, dtype=float)
    if uv.ndim != 2 or uv.shape[1] != 2 or not np.isfinite(uv).all():
        raise NoiseFrameError(f"uv_px must be an (N, 2) finite array, got shape {uv.shape}")
    if isinstance(n_markers, bool) or not isinstance(n_markers, (int, np.integer)) or n_markers < 1:
        raise NoiseFrameError(f"n_markers must be an int >= 1, got {n_markers!r}")
    n = len(uv)
    sc = None
    if scores is not None:
        sc = np.asarray(scores, dtype=float)
        if sc.shape != (n,) or not np.isfinite(sc).all():
            raise NoiseFrameError(f"scores must be an ({n},) finite array, got shape {sc.shape}")
    if not cfg.enabled:
        return NoiseVerdict(False, "", n)
    if n > cfg.max_count_factor * n_markers:
        return NoiseVerdict(
            True,
            f"detections look like noise: {n} detections, more than "
            f"{cfg.max_count_factor:g} x the design's {n_markers} markers",
            n,
        )
    if n < max(cfg.min_count_factor * n_markers, cfg.min_detections):
        return NoiseVerdict(False, "", n)
    z_all = clark_evans_z(uv, image_size_px)
    z_best = float("nan")
    if sc is not None:
        best = np.argsort(-sc, kind="stable")[:n_markers]
        if len(best) >= cfg.min_detections:
            z_best = clark_evans_z(uv[best], image_size_px)
    clustered = z_all <= -cfg.clustering_z or z_best <= -cfg.clustering_z
    if clustered:
        return NoiseVerdict(False, "", n, z_all, z_best)
    detail = f"Clark-Evans z = {z_all:.1f}" + (
        f", {z_best:.1f} for the {n_markers} best-scoring" if math.isfinite(z_best) else ""
    )
    return NoiseVerdict(
        True,
        f"detections look like noise: {n} detections ({n / n_markers:.1f} x the design's "
        f"{n_markers} markers) with no clustering ({detail} > -{cfg.clustering_z:g}; "
        "uniform noise gives about 0)",
        n,
        z_all,
        z_best,
    )
