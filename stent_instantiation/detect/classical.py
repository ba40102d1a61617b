"""The classical marker detector (white top-hat and SNR thresholds): :class:`ClassicalDetector`.

The baseline the network is measured against, and the fallback when no model (or no
onnxruntime) is available. It replaces the network's steps by filters on the normalised
frame; the input checks, normalisation, resampling and centre extraction are the
network detector's (:mod:`.preprocessing`, :mod:`.resampling`, :mod:`.components`).
"""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np

from stent_instantiation.detect.components import ExtractOptions, extract_markers
from stent_instantiation.detect.preprocessing import (
    check_image_size,
    local_background,
    normalize_image,
    validate_image,
)
from stent_instantiation.detect.resampling import (
    DEFAULT_MM_PER_PX,
    resample,
    to_frame,
    upsample,
    working_size,
)
from stent_instantiation.detect.results import Detections
from stent_instantiation.stopwatch import Stopwatch, elapsed_ms


class ClassicalDetector:
    """Top-hat blob detector, the baseline and the fallback when no model is available.

    On the normalised image: white top-hat with an ``tophat_px`` square (keeps bright
    objects narrower than it), Gaussian smoothing (``sigma_px``, a matched filter for a
    marker-sized blob), noise level ``σ`` = 1.4826 x MAD of the smoothed top-hat; a
    component of the pixels above ``low_snr σ`` and above ``relative`` times the local
    maximum (``peak_window_px`` square) is a marker when it holds a pixel above
    ``high_snr σ`` (and, in the normalised image's units, above ``min_contrast``), is not
    larger than ``max_area_px`` and not elongated like a wire or catheter
    (``max_elongation``); a rejected component is cut again at ``relative_retry`` (a
    marker sitting on a wire), keeping pieces of at least ``retry_min_area_px``. Its
    centre is the contrast-weighted centroid (:func:`extract_markers`, same splitting as
    the network detector, ``options``).

    The pixel sizes are those of the default C-arm (:data:`DEFAULT_MM_PER_PX`); they are
    scaled to a C-arm's pixel size within
    :data:`~stent_instantiation.detect.resampling.RESAMPLE_TOLERANCE` of it, and a frame
    beyond is resampled to it (``resample``, as
    :class:`~stent_instantiation.detect.MarkerDetector`).
    """

    kind = "classical"
    #: Pixel size at the isocentre the parameters are given at (mm/px).
    mm_per_px = DEFAULT_MM_PER_PX

    def __init__(
        self,
        tophat_px: int = 11,
        sigma_px: float = 0.8,
        low_snr: float = 3.0,
        high_snr: float = 7.0,
        max_area_px: int = 80,
        max_elongation: float = 4.0,
        relative: float = 0.45,
        relative_retry: float = 0.6,
        retry_min_area_px: float = 6.0,
        peak_window_px: int = 7,
        options: ExtractOptions | None = None,
        resample: bool = True,
        min_contrast: float = 0.04,
    ) -> None:
        self.resample = resample
        self.min_contrast = min_contrast
        self.relative = relative
        self.relative_retry = relative_retry
        self.retry_min_area_px = retry_min_area_px
        self.peak_window_px = peak_window_px
        self.tophat_px = tophat_px
        self.sigma_px = sigma_px
        self.low_snr = low_snr
        self.high_snr = high_snr
        self.max_area_px = max_area_px
        self.max_elongation = max_elongation
        self.options = options or ExtractOptions()

    def _marker_components(
        self,
        low: np.ndarray,
        snr: np.ndarray,
        factor: float,
        min_area_px: float = 0.0,
        high_snr: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(H, W)`` bool of the marker-like components of ``low`` and of the rejected.

        A component is marker-like when its peak ``snr`` passes ``high_snr`` (default
        the attribute) and its area and elongation pass the limits (areas scaled by
        ``factor**2``, at least ``min_area_px``); rejected: bright enough, wrong shape.
        """
        n, labels, stats, _ = cv2.connectedComponentsWithStats(low.astype(np.uint8), connectivity=8)
        sel = np.flatnonzero(low)
        peak = np.zeros(n)
        np.maximum.at(peak, labels.ravel()[sel], snr.ravel()[sel])
        area = stats[:, cv2.CC_STAT_AREA].astype(float)
        extent = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]).astype(float)
        elongation = extent**2 / np.maximum(area, 1.0)
        bright = peak > (self.high_snr if high_snr is None else high_snr)
        shaped = (area <= self.max_area_px * factor**2) & (elongation <= self.max_elongation)
        shaped &= area >= min_area_px
        good = bright & shaped
        bad = bright & ~shaped
        good[0] = bad[0] = False
        return good[labels], bad[labels]

    def _filter(self, x: np.ndarray, factor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The filter stage on the normalised frame ``x (H, W)`` at pixel ``factor``.

        Returns the top-hat contrast ``(H, W)`` float32, the SNR of its smoothed version
        ``(H, W)`` and the marker mask ``(H, W)`` bool (the two passes of the class
        description).
        """
        size = max(3, round(self.tophat_px * factor) | 1)
        background = local_background(x, size)
        contrast = x - background
        smooth = cv2.GaussianBlur(contrast, (0, 0), self.sigma_px * factor)
        sample = smooth[::2, ::2]
        med = float(np.median(sample))
        sigma = 1.4826 * float(np.median(np.abs(sample - med)))
        sigma = sigma if sigma > 0 else 1e-6
        snr = (smooth - med) / sigma
        # The peak must pass the SNR and (in the normalised image's units) the contrast.
        high_snr = max(self.high_snr, (self.min_contrast - med) / sigma)
        # Relative to the local peak: a marker's own pixels, not the wire it sits on.
        window = max(3, round(self.peak_window_px * factor) | 1)
        local_peak = cv2.dilate(smooth, np.ones((window, window), np.uint8))
        mask = np.zeros(smooth.shape, dtype=bool)
        candidates = snr > self.low_snr
        # Pass 1 keeps marker-like components; pass 2 cuts the rejected ones (a marker
        # joined to a stent wire or the catheter) at a higher relative level.
        for k, relative in enumerate((self.relative, self.relative_retry)):
            low = candidates & (smooth > relative * local_peak)
            min_area = 0.0 if k == 0 else self.retry_min_area_px * factor**2
            good_pixels, rejected = self._marker_components(low, snr, factor, min_area, high_snr)
            mask |= good_pixels
            candidates = rejected
            if not candidates.any():
                break
        return contrast, snr, mask

    def _markers(
        self, mask: np.ndarray, contrast: np.ndarray, snr: np.ndarray, factor: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centres ``(N, 2)``, scores ``(N,)`` and areas ``(N,)`` of the mask's markers.

        Centres weighted by the positive contrast (:func:`extract_markers`); a marker's
        score is its peak SNR ``s`` mapped to ``s / (s + 6)``.
        """
        weights = np.where(mask, np.maximum(contrast, 0.0), 0.0).astype(np.float32)
        uv, _, area_px, labels_m = extract_markers(
            mask, weights, None, None, self.options.scaled(factor)
        )
        sel = np.flatnonzero(labels_m)
        peaks = np.zeros(len(uv) + 1)
        np.maximum.at(peaks, labels_m.ravel()[sel], snr.ravel()[sel])
        score = peaks[1:] / (peaks[1:] + 6.0)
        return uv, score, area_px

    def detection_size(self, shape: tuple[int, int], carm: Any | None) -> tuple[int, int]:
        """``(H, W)`` the filters run at (as :meth:`MarkerDetector.detection_size`)."""
        return working_size(shape, carm, self.mm_per_px) if self.resample else shape

    def detect(
        self, image: np.ndarray, carm: Any | None = None, polarity: str = "bright"
    ) -> Detections:
        """Markers in ``image``; arguments, result and errors as :meth:`MarkerDetector.detect`."""
        watch = Stopwatch()
        start = time.perf_counter()
        with watch.stage("normalize"):
            arr = validate_image(image)
            check_image_size(arr, carm)
            x = normalize_image(arr, polarity)
            work = self.detection_size(x.shape, carm)
            x, mm_per_px = resample(x, work, carm, self.mm_per_px, watch)
        factor = self.mm_per_px / mm_per_px
        contrast, snr, mask = self._filter(x, factor)
        prob = np.clip(snr / (2.0 * self.high_snr), 0.0, 1.0).astype(np.float32)
        watch.lap("filter")
        uv, score, area_px = self._markers(mask, contrast, snr, factor)
        uv, area_px = to_frame(uv, area_px, work, arr.shape)
        prob, mask = upsample(prob, arr.shape), upsample(mask, arr.shape)
        watch.lap("extract")
        watch.ms["total"] = elapsed_ms(start)
        return Detections(uv, score, area_px, prob, mask, watch.ms, detector=self.kind)
