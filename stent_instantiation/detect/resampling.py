"""Pixel size: running a detector at the pixel size it was made for, and mapping back.

A detector is made for pixels of one size at the isocentre (the shipped network's
``mm_per_px_at_isocenter``; the classical filters': :data:`DEFAULT_MM_PER_PX`). A frame
whose pixels at the isocentre are within :data:`RESAMPLE_TOLERANCE` of it is detected as
it is (the size-dependent parameters are scaled); one beyond is resampled to it
(:func:`working_size`, :func:`resample`), and the results are brought back to the
frame's own pixels (:func:`to_frame` for centres and areas, :func:`upsample` for the
per-pixel maps). DESIGN.md, "Image size and pixel size"; docs/detection.md, "Other pixel
sizes".
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from stent_instantiation.errors import DetectionError
from stent_instantiation.stopwatch import Stopwatch

#: Pixel size at the isocentre of the default C-arm (flat_panel_512), mm/px; used when
#: no C-arm is given to scale the size-dependent parameters.
DEFAULT_MM_PER_PX = 0.7734375 * 785.0 / 1195.0
#: A frame whose pixel size at the isocentre differs from the network's by more than this
#: factor is resampled to the network's pixel size (:meth:`MarkerDetector.detect`).
RESAMPLE_TOLERANCE = 1.2
#: Largest ratio between a C-arm's pixel size and the detector's that is resampled; beyond
#: it the C-arm's pixel size is taken to be wrong (e.g. µm or m where mm are meant).
MAX_RESAMPLE_FACTOR = 64.0


def mm_per_px_at_isocenter(carm: Any | None) -> float:
    """Pixel size at the isocentre, mm/px: ``pixel_spacing_mm * SOD / SID`` (mean of u, v).

    ``carm`` None: the default C-arm's (:data:`DEFAULT_MM_PER_PX`).
    """
    if carm is None:
        return DEFAULT_MM_PER_PX
    spacing = float(np.mean(carm.pixel_spacing_mm))
    return spacing * float(carm.source_to_isocenter_mm) / float(carm.source_to_detector_mm)


def iso_pixel_mm(carm: Any) -> tuple[float, float]:
    """``(su, sv)`` a C-arm's pixel width and height at the isocentre, mm."""
    to_iso = float(carm.source_to_isocenter_mm) / float(carm.source_to_detector_mm)
    su, sv = (float(v) * to_iso for v in carm.pixel_spacing_mm)
    return su, sv


def working_size(shape: tuple[int, int], carm: Any | None, mm_per_px: float) -> tuple[int, int]:
    """The size ``(H, W)`` at which a detector made for ``mm_per_px`` detects a frame.

    For a frame of ``shape`` seen by ``carm``, with a detector made for pixels of
    ``mm_per_px`` at the isocentre: the frame's own size, or, when its pixel width or
    height at the isocentre is off ``mm_per_px`` by more than :data:`RESAMPLE_TOLERANCE`,
    the size at which its pixels are ``mm_per_px``, square (at least 8 px per side).
    ``carm`` None: the frame's size (no scale known).

    Raises:
        DetectionError: a pixel size more than :data:`MAX_RESAMPLE_FACTOR` times off.
    """
    h, w = shape
    if carm is None:
        return h, w
    # Frame pixels per detector pixel along u (columns) and v (rows).
    fu, fv = (mm_per_px / s for s in iso_pixel_mm(carm))
    lo, hi = 1.0 / RESAMPLE_TOLERANCE, RESAMPLE_TOLERANCE
    if lo <= fu <= hi and lo <= fv <= hi:
        return h, w
    worst = max(fu, fv, 1.0 / fu, 1.0 / fv)
    if worst > MAX_RESAMPLE_FACTOR:
        raise DetectionError(
            f"C-arm {getattr(carm, 'name', '') or ''} pixel_spacing_mm "
            f"{list(carm.pixel_spacing_mm)} gives pixels of {iso_pixel_mm(carm)[0]:.3g} mm "
            f"at the isocentre, {worst:.0f} x off the detector's {mm_per_px:.3g} mm: check "
            "the units"
        )
    return max(8, round(h / fv)), max(8, round(w / fu))


def resize(x: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``x (H, W)`` float at ``size`` ``(H', W')``.

    Each axis by area averaging when it shrinks (which averages the noise as a coarser
    read-out would) and bilinearly when it grows (one axis shrinking and the other
    growing: two passes, as OpenCV's area mode is off-centre for a growing axis).
    """
    h, w = x.shape
    (hn, wn) = size
    if (hn <= h) == (wn <= w):
        interp = cv2.INTER_AREA if hn <= h else cv2.INTER_LINEAR
        return cv2.resize(x, (wn, hn), interpolation=interp)
    rows = cv2.resize(x, (w, hn), interpolation=cv2.INTER_AREA if hn < h else cv2.INTER_LINEAR)
    return cv2.resize(rows, (wn, hn), interpolation=cv2.INTER_AREA if wn < w else cv2.INTER_LINEAR)


def resample(
    x: np.ndarray,
    size: tuple[int, int],
    carm: Any | None,
    mm_per_px: float,
    stopwatch: Stopwatch | None = None,
) -> tuple[np.ndarray, float]:
    """``x`` at ``size`` ``(H, W)`` (:func:`resize`) and its pixel size at the isocentre.

    The pixel size is in mm/px, the mean of width and height (``mm_per_px`` without a
    C-arm). When it resamples, the time goes to ``stopwatch`` stage ``"resample"``.
    """
    h, w = x.shape
    if carm is None:
        return x, mm_per_px
    su, sv = iso_pixel_mm(carm)
    if size == (h, w):
        return x, 0.5 * (su + sv)
    if stopwatch is None:
        out = resize(x, size)
    else:
        with stopwatch.stage("resample"):
            out = resize(x, size)
    return out, 0.5 * (su * w / size[1] + sv * h / size[0])


def to_frame(
    uv: np.ndarray, area: np.ndarray, size: tuple[int, int], shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``(N, 2)`` and areas ``(N,)`` found at ``size`` in the frame's pixels.

    ``shape`` is the frame's ``(H, W)``; pixel centres are at integer coordinates in both
    grids; an area stays at least 1 px.
    """
    if size == shape:
        return uv, area
    sx, sy = shape[1] / size[1], shape[0] / size[0]
    uv = (uv + 0.5) * np.array([sx, sy]) - 0.5
    return uv, np.maximum(np.round(area * (sx * sy)), 1).astype(np.int64)


def upsample(a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A per-pixel map back at the frame's ``shape`` ``(H, W)``.

    Bilinear; a bool mask through its bilinear 0/1 map at 0.5 (pixel-centred, unlike
    OpenCV's nearest neighbour).
    """
    if a.shape == shape:
        return a
    src = a.astype(np.float32) if a.dtype == bool else a
    out = cv2.resize(src, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return out >= 0.5 if a.dtype == bool else out
