"""Detections too far from any others to be one of a graft's markers.

Every marker of a stent graft has the other markers of its segment around it: four more
(three when one is hidden or two merged), all within the segment's pattern diameter in
the image, and the neighbouring segments' markers beyond them. A false positive on the
background (a noise speck, a bone edge, a calcification) usually has none. The
classifier seeds its chains at the two ends of the detection cloud, so a handful of
such detections scattered over the image -- ten uniformly random ones are enough --
moves the ends off the graft, and the frame fails ("no marker pattern found").

A detection is *isolated* when fewer than ``min_neighbours`` other detections lie
within ``reach_px`` of it: the largest distance between two markers of one segment of
the design (mm, at the design radius), imaged at ``magnification_margin`` times the
isocentre's magnification ``f / source_to_isocenter_mm`` (a segment somewhat closer to
the source than the isocentre, plus centre noise). With the defaults (3 neighbours, 1.25)
no real marker of the simulated frames (three grafts, the 13 paper views, three
deployments each, 1 px noise, 30 % of the segments missing a marker, merges) is
isolated, while 95 % (iliac) to 66 % (thoracic) of ten uniform false positives are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.geometry.design import Design

__all__ = [
    "IsolatedDetectionsConfig",
    "IsolatedDetectionsError",
    "isolated_detections",
    "pattern_reach_px",
]


class IsolatedDetectionsError(StentInstantiationError):
    """Bad input to :func:`isolated_detections` or a bad :class:`IsolatedDetectionsConfig`."""


@dataclass(frozen=True)
class IsolatedDetectionsConfig:
    """Options of the isolated-detection test (module docstring).

    Attributes:
        enabled: leave isolated detections out of the classification (False: keep all).
        min_neighbours: a detection with fewer other detections within reach is
            isolated.
        magnification_margin: the reach is the pattern's diameter at this many times the
            isocentre's magnification.

    Raises:
        IsolatedDetectionsError: a field out of its range (names the field and the value).
    """

    enabled: bool = True
    min_neighbours: int = 3
    magnification_margin: float = 1.25

    def __post_init__(self) -> None:
        n = self.min_neighbours
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise IsolatedDetectionsError(
                f"IsolatedDetectionsConfig.min_neighbours must be an int >= 1, got {n!r}"
            )
        m = self.magnification_margin
        if not (isinstance(m, (int, float)) and math.isfinite(m) and m > 0):
            raise IsolatedDetectionsError(
                f"IsolatedDetectionsConfig.magnification_margin must be > 0, got {m!r}"
            )


def pattern_reach_px(design: Design, carm: CArm, magnification_margin: float = 1.25) -> float:
    """The reach (px) of :func:`isolated_detections` for ``design`` seen by ``carm``.

    The largest distance between two markers of one segment (mm, segment frame, design
    radius) times ``magnification_margin * max(fx, fy) / source_to_isocenter_mm``.
    """
    diameter_mm = 0.0
    for i in range(len(design.segments)):
        p = design.segment_markers_local(i)
        diameter_mm = max(diameter_mm, float(np.linalg.norm(p[:, None] - p[None], axis=-1).max()))
    magnification = float(np.max(carm.f_px)) / carm.source_to_isocenter_mm
    return diameter_mm * magnification * magnification_margin


def isolated_detections(uv_px: np.ndarray, reach_px: float, min_neighbours: int = 3) -> np.ndarray:
    """``(N,)`` bool: the detections with fewer than ``min_neighbours`` others within reach.

    Args:
        uv_px: ``(N, 2)`` finite detection centres (px).
        reach_px: the neighbourhood radius (px), > 0.
        min_neighbours: how many other detections a kept one needs within ``reach_px``.

    Raises:
        IsolatedDetectionsError: ``uv_px`` not an ``(N, 2)`` finite array, or
            ``reach_px`` not > 0.
    """
    uv = np.asarray(uv_px, dtype=float)
    if uv.ndim != 2 or uv.shape[1] != 2 or not np.isfinite(uv).all():
        raise IsolatedDetectionsError(f"uv_px must be an (N, 2) finite array, got shape {uv.shape}")
    if not (math.isfinite(reach_px) and reach_px > 0):
        raise IsolatedDetectionsError(f"reach_px must be > 0, got {reach_px!r}")
    if len(uv) == 0:
        return np.zeros(0, dtype=bool)
    close = cKDTree(uv).query_ball_point(uv, reach_px, return_length=True) - 1  # not itself
    return np.asarray(close) < min_neighbours
