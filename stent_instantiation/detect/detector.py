"""Marker detection in a fluoroscopy frame: a Focal U-Net (onnxruntime) or a classical filter.

Both detectors return :class:`Detections`: sub-pixel marker centres with a score and an
area, the per-pixel marker probability and the binary marker mask. Pixels follow
DESIGN.md: ``(u, v)`` = (column, row), ``(0, 0)`` the centre of the top-left pixel.

Pipeline of :class:`MarkerDetector` (numpy, OpenCV and onnxruntime only; no torch):

1. :func:`validate_image` (2-D, non-empty, finite, numeric) and
   :func:`normalize_image`: ``x = (I - p50) / (p99.5 - p0.5)`` with the percentiles taken
   over every 4th pixel in each direction (``NORMALIZATION_ID``), then
   :func:`network_input`: channel 0 ``x``, channel 1 the local contrast of ``x`` (minus
   a grey opening) in units of the estimated noise. The training code calls these very
   functions, so training and inference see identical inputs.
2. Padding (edge replication) to a multiple of the network stride, one onnxruntime run
   (the sigmoid is inside the model), crop back: ``probability (H, W)`` and the marker
   ``density (H, W)``.
3. ``mask = probability > threshold`` (the marker mask, what the IoU is measured on);
   the markers come from the components of ``probability > detection_threshold`` (both
   thresholds and the counting rule are in the model's metadata, chosen on validation
   frames).
4. :func:`extract_markers`: 8-connected components; the markers in each are counted
   (from the density head, or from the background-subtracted intensity integral and the
   area relative to the frame's median component: overlapping markers add their
   attenuation; and from the separate maxima of the smoothed weights,
   :func:`weight_peaks`, the larger count wins) and a component holding several is split
   by a weighted k-means; each
   marker's centre is the centroid weighted by its background-subtracted intensity times
   its probability (:func:`component_weights`), its score the mean probability, its area
   the pixel count.

:class:`ClassicalDetector` replaces steps 2-3 by a white top-hat, Gaussian smoothing and
thresholds on the estimated noise level; steps 1 and 4 are the same.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stent_instantiation.errors import StentInstantiationError

#: Identifier of the input normalisation, stored in (and checked against) the model.
NORMALIZATION_ID = "robust-v1: (I - p50) / (p99.5 - p0.5), percentiles of I[::4, ::4]"
#: The shipped marker network.
DEFAULT_MODEL_PATH = Path(__file__).resolve().parents[1] / "models" / "marker_unet.onnx"
#: Pixel size at the isocentre of the default C-arm (flat_panel_512), mm/px; used when
#: no C-arm is given to scale the size-dependent parameters.
DEFAULT_MM_PER_PX = 0.7734375 * 785.0 / 1195.0
#: A frame whose pixel size at the isocentre differs from the network's by more than this
#: factor is resampled to the network's pixel size (:meth:`MarkerDetector.detect`).
RESAMPLE_TOLERANCE = 1.2


class DetectionError(StentInstantiationError):
    """The image handed to a detector is unusable (shape, dtype, values)."""


@dataclass(frozen=True)
class Detections:
    """Markers found in one image.

    Attributes:
        uv: ``(N, 2)`` float64 marker centres, pixels (column, row; (0, 0) = centre of
            the top-left pixel).
        score: ``(N,)`` float64 confidence in [0, 1] (network: mean marker probability
            over the marker's pixels; classical: peak SNR ``s`` mapped to ``s / (s + 6)``).
        area: ``(N,)`` int64 marker pixels (after splitting).
        probability: ``(H, W)`` float32 per-pixel marker probability (classical: a
            pseudo-probability from the SNR).
        mask: ``(H, W)`` bool marker mask (what the IoU is measured on).
        timings_ms: wall time of the stages (``normalize``, ``network`` or ``filter``,
            ``extract``, ``total``; ``resample``, inside ``normalize``, when the frame was
            resampled; the maps' way back is in ``extract``), ms.
        detector: ``"onnx"`` or ``"classical"``.
    """

    uv: np.ndarray
    score: np.ndarray
    area: np.ndarray
    probability: np.ndarray
    mask: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)
    detector: str = "onnx"

    def __len__(self) -> int:
        return len(self.uv)

    def to_json(self) -> dict[str, Any]:
        """The ``detect --json`` document: ``{"markers": [{"u", "v", "score", "area"}], ...}``."""
        return {
            "detector": self.detector,
            "markers": [
                {"u": float(u), "v": float(v), "score": float(s), "area": int(a)}
                for (u, v), s, a in zip(self.uv, self.score, self.area, strict=True)
            ],
            "image_size_px": [int(self.mask.shape[1]), int(self.mask.shape[0])],
            "timings_ms": {k: round(float(t), 3) for k, t in self.timings_ms.items()},
        }


# ---------------------------------------------------------------------- input


def validate_image(image: Any) -> np.ndarray:
    """The image as a 2-D array, checked: ``(H, W)`` integer or float, finite, non-empty.

    A ``(H, W, 1)`` array is accepted and squeezed.

    Raises:
        DetectionError: wrong ndim, empty, a non-numeric dtype, NaN or inf values.
    """
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise DetectionError(
            f"image must be a 2-D (H, W) single-channel array, got shape {arr.shape}"
        )
    if arr.size == 0 or min(arr.shape) < 8:
        raise DetectionError(f"image is empty or too small (need >= 8 x 8 px), got {arr.shape}")
    if arr.dtype == bool or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise DetectionError(f"image dtype must be an integer or float type, got {arr.dtype}")
    if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
        n_bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise DetectionError(f"image contains {n_bad} non-finite value(s) (NaN or inf)")
    return arr


#: How a frame's intensity shows attenuation: ``"bright"``: more attenuation is brighter (a
#: log-attenuation image, as the simulator writes it; radiograph display); ``"dark"``:
#: more attenuation is darker (a display with the markers dark on grey, its grey levels
#: roughly logarithmic); ``"transmission"``: proportional to the transmitted intensity
#: (raw, offset-corrected detector counts; markers dark), turned into log attenuation by
#: ``-log`` before the normalisation.
POLARITIES = ("bright", "dark", "transmission")


def check_polarity(polarity: str) -> str:
    """``polarity`` if it is one of :data:`POLARITIES`, else :class:`DetectionError`."""
    if polarity not in POLARITIES:
        raise DetectionError(f"polarity must be one of {POLARITIES}, got {polarity!r}")
    return polarity


def normalize_image(image: np.ndarray, polarity: str = "bright") -> np.ndarray:
    """``(H, W)`` float32 ``(I - p50) / (p99.5 - p0.5)`` (``NORMALIZATION_ID``), with the
    sign flipped for a ``"dark"`` image and ``I`` replaced by ``-log(max(I, floor))`` for a
    ``"transmission"`` one (:data:`POLARITIES`), so that markers are always bright in the
    result, as the network was trained.

    The percentiles are taken over ``I[::4, ::4]`` (fast; the markers, < 1 % of pixels, do
    not move them). A flat image (range 0) is divided by 1. A dark image normalised as
    ``"dark"`` equals its inverse (``c - I``) normalised as ``"bright"``; a transmission
    image ``c * exp(-a)`` normalised as ``"transmission"`` equals the log image ``a``
    normalised as ``"bright"``. The floor of a transmission image is half its smallest
    positive value in the sample (half a grey level of an integer image): zero and
    negative counts (offset-corrected noise) are taken as that.

    Raises:
        DetectionError: an unknown ``polarity``; a transmission image without a positive
            value.
    """
    check_polarity(polarity)
    x = np.asarray(image, dtype=np.float32)
    if polarity == "transmission":
        sample = x[::4, ::4]
        positive = sample[sample > 0]
        if positive.size == 0:
            raise DetectionError(
                "a transmission image needs positive values (transmitted intensity), got "
                f"none in {x.shape[1]} x {x.shape[0]} px (range {float(x.min()):g}.."
                f"{float(x.max()):g})"
            )
        x = np.log(np.maximum(x, np.float32(0.5 * float(positive.min()))))
        np.negative(x, out=x)
    lo, mid, hi = np.percentile(x[::4, ::4], [0.5, 50.0, 99.5])
    scale = float(hi - lo)
    if not scale > 0.0:
        scale = 1.0
    out = x - np.float32(mid)
    out *= np.float32((-1.0 if polarity == "dark" else 1.0) / scale)
    return out


#: Scale of the contrast channel: the network sees ``CONTRAST_SCALE * SNR``.
CONTRAST_SCALE = 0.1


def network_input(normalized: np.ndarray, channels: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The network's input ``(channels, H, W)`` float32 and the local background ``(H, W)``.

    Channel 0 is the normalised image (:func:`normalize_image`); channel 1 (when
    ``channels == 2``) its local contrast in units of the noise: ``(x - b - m) / σ *
    CONTRAST_SCALE`` with ``b`` = :func:`local_background`, ``m`` and ``σ`` the median and
    1.4826 x MAD of ``x - b`` over every 4th pixel. The contrast channel is dose- and
    scale-invariant; the network still sees the image itself for shape and context.
    The same function builds the training crops' input (on the full frame, before
    cropping) and the detector's input.
    """
    background = local_background(normalized)
    if channels == 1:
        return normalized[None], background
    contrast = normalized - background
    sample = contrast[::4, ::4]
    med = float(np.median(sample))
    sigma = 1.4826 * float(np.median(np.abs(sample - med)))
    if not sigma > 0.0:
        sigma = 1.0
    snr = contrast - np.float32(med)
    snr *= np.float32(CONTRAST_SCALE / sigma)
    return np.stack([normalized, snr]), background


def mm_per_px_at_isocenter(carm: Any | None) -> float:
    """Pixel size at the isocentre, mm/px: ``pixel_spacing_mm * SOD / SID`` (mean of u, v).

    ``carm`` None: the default C-arm's (:data:`DEFAULT_MM_PER_PX`).
    """
    if carm is None:
        return DEFAULT_MM_PER_PX
    spacing = float(np.mean(carm.pixel_spacing_mm))
    return spacing * float(carm.source_to_isocenter_mm) / float(carm.source_to_detector_mm)


def _check_carm(image: np.ndarray, carm: Any | None) -> None:
    if carm is None:
        return
    w, h = (int(s) for s in carm.image_size_px)
    if image.shape != (h, w):
        raise DetectionError(
            f"image is {image.shape[1]} x {image.shape[0]} px (width x height) but the C-arm "
            f"{getattr(carm, 'name', '') or ''} has image_size_px [{w}, {h}]"
        )


#: Largest ratio between a C-arm's pixel size and the detector's that is resampled; beyond
#: it the C-arm's pixel size is taken to be wrong (e.g. µm or m where mm are meant).
MAX_RESAMPLE_FACTOR = 64.0


def _iso_pixel_mm(carm: Any) -> tuple[float, float]:
    """``(su, sv)`` a C-arm's pixel width and height at the isocentre, mm."""
    to_iso = float(carm.source_to_isocenter_mm) / float(carm.source_to_detector_mm)
    su, sv = (float(v) * to_iso for v in carm.pixel_spacing_mm)
    return su, sv


def working_size(shape: tuple[int, int], carm: Any | None, mm_per_px: float) -> tuple[int, int]:
    """``(H, W)`` at which a frame of ``shape`` seen by ``carm`` is detected by a detector
    made for pixels of ``mm_per_px`` at the isocentre: the frame's own size, or, when its
    pixel width or height at the isocentre is off ``mm_per_px`` by more than
    :data:`RESAMPLE_TOLERANCE`, the size at which its pixels are ``mm_per_px``, square
    (at least 8 px per side). ``carm`` None: the frame's size (no scale known).

    Raises:
        DetectionError: a pixel size more than :data:`MAX_RESAMPLE_FACTOR` times off.
    """
    h, w = shape
    if carm is None:
        return h, w
    # Frame pixels per detector pixel along u (columns) and v (rows).
    fu, fv = (mm_per_px / s for s in _iso_pixel_mm(carm))
    lo, hi = 1.0 / RESAMPLE_TOLERANCE, RESAMPLE_TOLERANCE
    if lo <= fu <= hi and lo <= fv <= hi:
        return h, w
    worst = max(fu, fv, 1.0 / fu, 1.0 / fv)
    if worst > MAX_RESAMPLE_FACTOR:
        raise DetectionError(
            f"C-arm {getattr(carm, 'name', '') or ''} pixel_spacing_mm "
            f"{list(carm.pixel_spacing_mm)} gives pixels of {_iso_pixel_mm(carm)[0]:.3g} mm "
            f"at the isocentre, {worst:.0f} x off the detector's {mm_per_px:.3g} mm: check "
            "the units"
        )
    return max(8, round(h / fv)), max(8, round(w / fu))


def _resize(x: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``x (H, W)`` float at ``size`` ``(H', W')``, each axis by area averaging when it
    shrinks (which averages the noise as a coarser read-out would) and bilinearly when it
    grows (one axis shrinking and the other growing: two passes, as OpenCV's area mode is
    off-centre for a growing axis)."""
    h, w = x.shape
    (hn, wn) = size
    if (hn <= h) == (wn <= w):
        interp = cv2.INTER_AREA if hn <= h else cv2.INTER_LINEAR
        return cv2.resize(x, (wn, hn), interpolation=interp)
    rows = cv2.resize(x, (w, hn), interpolation=cv2.INTER_AREA if hn < h else cv2.INTER_LINEAR)
    return cv2.resize(rows, (wn, hn), interpolation=cv2.INTER_AREA if wn < w else cv2.INTER_LINEAR)


def _resample(
    x: np.ndarray,
    size: tuple[int, int],
    carm: Any | None,
    mm_per_px: float,
    timings: dict[str, float],
) -> tuple[np.ndarray, float]:
    """``x`` at ``size`` ``(H, W)`` (:func:`_resize`) and its pixel size at the isocentre
    (mm/px, the mean of width and height; ``mm_per_px`` without a C-arm);
    ``timings["resample"]`` when it resamples."""
    h, w = x.shape
    if carm is None:
        return x, mm_per_px
    su, sv = _iso_pixel_mm(carm)
    if size == (h, w):
        return x, 0.5 * (su + sv)
    t0 = time.perf_counter()
    out = _resize(x, size)
    _timed(timings, "resample", t0)
    return out, 0.5 * (su * w / size[1] + sv * h / size[0])


def _to_frame(
    uv: np.ndarray, area: np.ndarray, size: tuple[int, int], shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``(N, 2)`` and areas ``(N,)`` (at least 1 px) found at ``size`` in the
    pixels of the frame of ``shape`` (pixel centres at integer coordinates in both)."""
    if size == shape:
        return uv, area
    sx, sy = shape[1] / size[1], shape[0] / size[0]
    uv = (uv + 0.5) * np.array([sx, sy]) - 0.5
    return uv, np.maximum(np.round(area * (sx * sy)), 1).astype(np.int64)


def _upsample(a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A per-pixel map back at the frame's ``shape``: bilinear; a bool mask through its
    bilinear 0/1 map at 0.5 (pixel-centred, unlike OpenCV's nearest neighbour)."""
    if a.shape == shape:
        return a
    src = a.astype(np.float32) if a.dtype == bool else a
    out = cv2.resize(src, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return out >= 0.5 if a.dtype == bool else out


# ---------------------------------------------------------------------- centres


def local_background(image: np.ndarray, size_px: int = 11) -> np.ndarray:
    """``(H, W)`` float32 background under small bright objects: a grey opening with a
    ``size_px`` square (removes anything narrower than ``size_px``), then a 5 x 5 box mean.
    """
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (size_px, size_px))
    opened = cv2.morphologyEx(image.astype(np.float32, copy=False), cv2.MORPH_OPEN, kernel)
    return cv2.blur(opened, (5, 5))


def component_weights(
    image: np.ndarray, background: np.ndarray, probability: np.ndarray | None
) -> np.ndarray:
    """Centroid weights ``(H, W)`` float32: ``max(image - background, 0) * probability``.

    The background-subtracted intensity carries the partial-volume information (edge
    pixels half covered by a marker weigh half), the probability suppresses neighbouring
    structure that is not marker. ``probability`` None: the contrast alone.
    """
    w = image - background
    np.maximum(w, 0.0, out=w)
    if probability is not None:
        w *= probability
    return w


@dataclass(frozen=True)
class ExtractOptions:
    """Parameters of :func:`extract_markers` (lengths in px at the default pixel size).

    Attributes:
        min_area_px: components smaller than this are dropped.
        split: split components that hold several markers.
        max_markers_per_component: at most this many markers in one component.
        split_ratio: without a density map, a component is taken to hold ``k >= 2``
            markers when ``sqrt(integral_ratio * area_ratio) >= k - 1 + (split_ratio - 1)``,
            the ratios being to the frame's median component (most components are
            single markers; overlapping markers add their attenuation, so the
            background-subtracted integral counts them).
        min_components_for_ratio: the ratio rule needs at least this many components.
        kmeans_iterations: Lloyd iterations of the weighted k-means split.
        density_margin_px: with a density map, a component's count is the density summed
            over the component grown by this many pixels.
        density_round: the count is ``floor(sum + density_round)``.
        max_split_area_px: larger components (not marker-like) are never split.
        peak_split: also count the separate maxima of the smoothed centroid weights in a
            component (:func:`weight_peaks`); a component's count is the larger of the
            two rules. Two markers 1.5-3 mm apart in projection merge into one component
            whose integral can still look like one marker's, but they keep two maxima.
        peak_sigma_px: Gaussian smoothing of the weights before the maxima are taken.
        peak_min_distance_px: maxima closer than this to a stronger one are dropped.
        peak_min_relative: maxima weaker than this fraction of the component's strongest
            are dropped.
        peak_min_dip: two maxima count as two markers only when the smoothed weights dip
            between them (along the straight line) below ``1 - peak_min_dip`` of the
            weaker one; a flat-topped or noisy single marker has no such dip.
    """

    min_area_px: int = 3
    split: bool = True
    max_markers_per_component: int = 4
    split_ratio: float = 1.55
    min_components_for_ratio: int = 5
    kmeans_iterations: int = 10
    density_margin_px: int = 2
    density_round: float = 0.5
    max_split_area_px: int = 400
    peak_split: bool = True
    peak_sigma_px: float = 1.0
    peak_min_distance_px: float = 2.0
    peak_min_relative: float = 0.3
    peak_min_dip: float = 0.1

    def scaled(self, factor: float) -> ExtractOptions:
        """Options for a pixel ``factor`` times smaller (areas scale with ``factor**2``,
        lengths with ``factor``)."""
        if factor == 1.0:
            return self
        return replace(
            self,
            min_area_px=max(1, round(self.min_area_px * factor**2)),
            max_split_area_px=max(1, round(self.max_split_area_px * factor**2)),
            peak_sigma_px=self.peak_sigma_px * factor,
            peak_min_distance_px=self.peak_min_distance_px * factor,
        )


def _weighted_kmeans(
    rc: np.ndarray,
    wt: np.ndarray,
    k: int,
    iterations: int,
    init: np.ndarray | None = None,
) -> np.ndarray:
    """Owner ``(n,)`` in ``0..k-1`` of points ``rc (n, 2)`` with weights ``wt (n,)``.

    Initialised at ``init (k, 2)`` (row, column) when given, else along the weighted
    principal axis (centroid ± spread); then Lloyd iterations with weighted means.
    """
    w = np.maximum(wt, 1e-12)
    if init is not None and len(init) == k:
        centres = np.array(init, dtype=np.float64)
    else:
        mean = (rc * w[:, None]).sum(0) / w.sum()
        d = rc - mean
        cov = (d * w[:, None]).T @ d / w.sum()
        evals, evecs = np.linalg.eigh(cov)
        axis = evecs[:, -1] * math.sqrt(max(evals[-1], 1e-6))
        offsets = np.linspace(-1.0, 1.0, k) if k > 1 else np.zeros(1)
        centres = mean + offsets[:, None] * axis[None, :]
    owner = np.zeros(len(rc), dtype=np.int64)
    for _ in range(iterations):
        d2 = ((rc[:, None, :] - centres[None, :, :]) ** 2).sum(-1)
        new = np.argmin(d2, axis=1)
        if np.array_equal(new, owner) and _ > 0:
            break
        owner = new
        for j in range(k):
            sel = owner == j
            if sel.any():
                centres[j] = (rc[sel] * w[sel, None]).sum(0) / w[sel].sum()
    return owner


def _dips(image: np.ndarray, a: np.ndarray, b: np.ndarray, level: float) -> bool:
    """True when ``image`` falls below ``level`` somewhere on the segment from ``a`` to
    ``b`` (``(row, column)``; sampled every half pixel, nearest pixel)."""
    n = max(3, math.ceil(2.0 * math.hypot(*(b - a))) + 1)
    t = np.linspace(0.0, 1.0, n)[1:-1, None]
    rc = np.rint(a + t * (b - a)).astype(np.int64)
    return bool((image[rc[:, 0], rc[:, 1]] < level).any())


def weight_peaks(
    labels: np.ndarray,
    weights: np.ndarray,
    opts: ExtractOptions,
    pixels: np.ndarray | None = None,
) -> dict[int, np.ndarray]:
    """Separate maxima of the smoothed centroid weights in each component.

    The weights are smoothed by a Gaussian of ``opts.peak_sigma_px``; a pixel is a maximum
    when it is the largest of its 3 x 3 neighbourhood inside a component. Per component
    (strongest first) a maximum is kept when it reaches ``opts.peak_min_relative`` of the
    component's strongest and lies at least ``opts.peak_min_distance_px`` from every kept
    one (non-maximum suppression) and the weights dip by ``opts.peak_min_dip`` between it
    and each of them.

    ``pixels``: the flat indices of the labelled pixels, when the caller has them.

    Returns:
        ``{label: (k, 2) float64 (row, column) of the kept maxima}``, only for the
        components with ``k >= 2``.
    """
    ws = weights
    if opts.peak_sigma_px > 0:
        ws = cv2.GaussianBlur(weights, (0, 0), opts.peak_sigma_px)
    dil = cv2.dilate(ws, np.ones((3, 3), np.uint8))
    # Only the component pixels are tested (a full-image comparison costs ~1 ms).
    idx = np.flatnonzero(labels) if pixels is None else pixels
    wv = ws.ravel()[idx]
    idx = idx[(wv >= dil.ravel()[idx]) & (wv > 0)]
    rows, cols = np.divmod(idx, labels.shape[1])
    lab = labels.ravel()[idx]
    if len(lab) < 2:
        return {}
    per = np.bincount(lab)
    multi = np.flatnonzero(per >= 2)
    out: dict[int, np.ndarray] = {}
    min_d2 = opts.peak_min_distance_px**2
    for c in multi:
        sel = np.flatnonzero(lab == c)
        val = ws[rows[sel], cols[sel]]
        order = np.argsort(-val, kind="stable")
        pts = np.column_stack([rows[sel], cols[sel]]).astype(np.float64)[order]
        val = val[order]
        kept = [0]
        for j in range(1, len(pts)):
            if val[j] < opts.peak_min_relative * val[0]:
                break
            d2 = ((pts[kept] - pts[j]) ** 2).sum(1)
            if (d2 >= min_d2).all() and all(
                _dips(ws, pts[i], pts[j], (1.0 - opts.peak_min_dip) * val[j]) for i in kept
            ):
                kept.append(j)
        if len(kept) >= 2:
            out[int(c)] = pts[kept]
    return out


def _marker_counts(
    labels: np.ndarray,
    idx: np.ndarray,
    lab: np.ndarray,
    m: int,
    area: np.ndarray,
    weights: np.ndarray,
    density: np.ndarray | None,
    opts: ExtractOptions,
) -> np.ndarray:
    """``(m,)`` markers held by each component (``area (m,)`` its pixels) by the density
    or the integral and area ratios (:class:`ExtractOptions`); the peak rule is applied by
    the caller."""
    counts = np.ones(m, dtype=np.int64)
    if not opts.split:
        return counts
    kmax = opts.max_markers_per_component
    splittable = area <= opts.max_split_area_px
    if density is not None:
        # The density's Gaussian tails reach past the mask: count over the component
        # grown by ``density_margin_px`` (ring pixels go to the highest neighbouring label).
        size = 2 * opts.density_margin_px + 1
        grown = cv2.dilate(labels.astype(np.float32), np.ones((size, size), np.uint8))
        region = np.where(labels > 0, labels, grown.astype(np.int32)).ravel()
        sel = np.flatnonzero(region)
        total = np.bincount(
            region[sel], weights=density.ravel()[sel].astype(np.float64), minlength=m + 1
        )
        k = np.clip(np.floor(total[1:] + opts.density_round), 1, kmax).astype(np.int64)
        return np.where(splittable, k, 1)
    if m < opts.min_components_for_ratio:
        return counts
    integral = np.bincount(lab, weights=weights.ravel()[idx].astype(np.float64), minlength=m + 1)[
        1:
    ]
    ref_a, ref_i = np.median(area), np.median(integral)
    if not (ref_a > 0 and ref_i > 0):
        return counts
    ratio = np.sqrt(np.maximum(integral / ref_i, 0.0) * (area / ref_a))
    k = np.floor(ratio - (opts.split_ratio - 1.0)) + 1
    return np.where(splittable, np.clip(k, 1, kmax), 1).astype(np.int64)


def extract_markers(
    mask: np.ndarray,
    weights: np.ndarray,
    probability: np.ndarray | None = None,
    density: np.ndarray | None = None,
    options: ExtractOptions | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Marker centres from a binary mask and centroid weights, splitting merged markers.

    Args:
        mask: ``(H, W)`` bool marker mask.
        weights: ``(H, W)`` float32 non-negative centroid weights (e.g.
            :func:`component_weights`); a component whose weights sum to 0 falls back
            to its unweighted centroid.
        probability: ``(H, W)`` marker probability for the scores (None: score 1).
        density: ``(H, W)`` marker density (markers per pixel; sums to the number of
            markers over a component), from the network's second head; None: count by
            the integral and area ratios (:class:`ExtractOptions`).
        options: :class:`ExtractOptions`.

    Returns:
        ``uv (N, 2)`` float64 centres (px), ``score (N,)`` float64 (mean probability over
        the marker's pixels), ``area (N,)`` int64 (px), ``labels (H, W)`` int32 (0
        background, ``k + 1`` for marker ``k``; split components are relabelled).
    """
    opts = options or ExtractOptions()
    w = mask.shape[1]
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        mask.astype(np.uint8, copy=False), connectivity=8, ltype=cv2.CV_32S
    )
    areas = stats[:, cv2.CC_STAT_AREA]
    keep = np.zeros(n, dtype=bool)
    keep[1:] = areas[1:] >= opts.min_area_px
    remap = np.zeros(n, dtype=np.int32)
    m = int(keep.sum())
    remap[keep] = np.arange(1, m + 1, dtype=np.int32)
    labels = remap[labels]
    if m == 0:
        empty = np.zeros((0,), dtype=np.float64)
        return np.zeros((0, 2)), empty, np.zeros((0,), dtype=np.int64), labels
    flat = labels.ravel()
    idx = np.flatnonzero(flat)
    lab = flat[idx]
    area = areas[keep].astype(np.float64)  # per label 1..m, from the component stats
    counts = _marker_counts(labels, idx, lab, m, area, weights, density, opts)
    peaks: dict[int, np.ndarray] = {}
    if opts.split and opts.peak_split:
        peaks = {
            c: p[: opts.max_markers_per_component]
            for c, p in weight_peaks(labels, weights, opts, idx).items()
            if area[c - 1] <= opts.max_split_area_px
        }
        for c, p in peaks.items():
            counts[c - 1] = max(counts[c - 1], len(p))
    if (counts > 1).any():
        # Split: weighted k-means over each merged component's pixels.
        order = np.argsort(lab, kind="stable")
        starts = np.searchsorted(lab[order], np.arange(1, m + 2))
        wflat = weights.ravel()
        next_label = m + 1
        for comp in np.flatnonzero(counts > 1):
            sel = idx[order[starts[comp] : starts[comp + 1]]]
            k = int(counts[comp])
            if len(sel) < k:
                continue
            rc = np.column_stack([sel // w, sel % w]).astype(np.float64)
            init = peaks.get(int(comp) + 1)
            owner = _weighted_kmeans(
                rc, wflat[sel].astype(np.float64), k, opts.kmeans_iterations, init
            )
            new = np.where(owner == 0, comp + 1, next_label + owner - 1).astype(np.int32)
            flat[sel] = new
            next_label += k - 1
        m = next_label - 1
        lab = flat[idx]
    wt = weights.ravel()[idx].astype(np.float64)
    u = (idx % w).astype(np.float64)
    v = (idx // w).astype(np.float64)
    count = np.bincount(lab, minlength=m + 1)[1:]
    wsum = np.bincount(lab, weights=wt, minlength=m + 1)[1:]
    su = np.bincount(lab, weights=wt * u, minlength=m + 1)[1:]
    sv = np.bincount(lab, weights=wt * v, minlength=m + 1)[1:]
    mu = np.bincount(lab, weights=u, minlength=m + 1)[1:] / np.maximum(count, 1)
    mv = np.bincount(lab, weights=v, minlength=m + 1)[1:] / np.maximum(count, 1)
    ok = wsum > 0
    cu = np.where(ok, su / np.where(ok, wsum, 1.0), mu)
    cv_ = np.where(ok, sv / np.where(ok, wsum, 1.0), mv)
    if probability is not None:
        pr = probability.ravel()[idx].astype(np.float64)
        score = np.bincount(lab, weights=pr, minlength=m + 1)[1:] / np.maximum(count, 1)
    else:
        score = np.ones(m)
    present = count > 0
    return (
        np.column_stack([cu, cv_])[present],
        score[present],
        count[present].astype(np.int64),
        labels,
    )


# ---------------------------------------------------------------------- onnxruntime


def make_session(path: str | Path, intra_op_threads: int = 2, allow_spinning: bool = True) -> Any:
    """An onnxruntime CPU session tuned for one small model on a few cores.

    Sequential execution, ``intra_op_threads`` threads inside operators (2 on this
    project's 2-core machines), one thread between operators, all graph optimisations
    (conv + batch-norm + ReLU fusion, NCHWc layout). ``allow_spinning=False`` stops idle
    operator threads from busy-waiting: slower alone, but it leaves the cores to the other
    stages when the whole graph shares one process.
    """
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = int(intra_op_threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3
    if not allow_spinning:
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def _timed(timings: dict[str, float], key: str, t0: float) -> float:
    t1 = time.perf_counter()
    timings[key] = (t1 - t0) * 1e3
    return t1


class MarkerDetector:
    """The Focal U-Net marker detector (onnxruntime). Build it with :meth:`load`.

    Args:
        session: an onnxruntime ``InferenceSession`` of a model exported by
            :func:`stent_instantiation.train.export.export_onnx`.
        threshold: probability threshold of the marker mask, the one the IoU is measured
            on (default: the model's metadata ``threshold``, chosen on validation frames
            for the highest IoU).
        options: centre extraction options (at the default pixel size).
        model_path: where the model came from (for messages).
        detection_threshold: probability threshold of the components that become
            markers (default: metadata ``detection_threshold``, chosen on validation
            frames for recall; else ``threshold``).
        resample: run the network at its training pixel size (metadata
            ``mm_per_px_at_isocenter``, else :data:`DEFAULT_MM_PER_PX`) when a C-arm is
            given whose pixel size at the isocentre differs by more than
            :data:`RESAMPLE_TOLERANCE` (a 1024 x 1024 frame of the same field of view is
            run at 512 x 512; centres, areas, probability and mask are returned at the
            frame's own size).

    The model metadata ``count_by`` (``"density"`` or ``"ratio"``, chosen on validation
    frames) says how merged markers are counted (:func:`extract_markers`).
    """

    kind = "onnx"

    def __init__(
        self,
        session: Any,
        threshold: float | None = None,
        options: ExtractOptions | None = None,
        model_path: str | Path | None = None,
        detection_threshold: float | None = None,
        resample: bool = True,
    ) -> None:
        self.session = session
        meta = dict(session.get_modelmeta().custom_metadata_map)
        self.metadata: dict[str, str] = meta
        norm = meta.get("normalization")
        if norm is not None and norm != NORMALIZATION_ID:
            raise DetectionError(
                f"model {model_path} was trained with normalisation {norm!r}, this detector "
                f"applies {NORMALIZATION_ID!r}"
            )
        self.stride = int(meta.get("stride", "16"))
        self.threshold = float(meta.get("threshold", "0.5")) if threshold is None else threshold
        if detection_threshold is None:
            detection_threshold = float(meta.get("detection_threshold", self.threshold))
        self.detection_threshold = detection_threshold
        self.count_by = meta.get("count_by", "density")
        if self.count_by not in ("density", "ratio"):
            raise DetectionError(
                f"model metadata count_by must be density or ratio, got {self.count_by!r}"
            )
        self.options = options or ExtractOptions()
        self.model_path = Path(model_path) if model_path is not None else None
        self.resample = resample
        raw = meta.get("mm_per_px_at_isocenter", str(DEFAULT_MM_PER_PX))
        try:
            self.mm_per_px = float(raw)
        except ValueError:
            self.mm_per_px = math.nan
        if not (math.isfinite(self.mm_per_px) and self.mm_per_px > 0):
            raise DetectionError(
                f"model {model_path} metadata mm_per_px_at_isocenter must be a number > 0, "
                f"got {raw!r}"
            )
        self._input = session.get_inputs()[0].name
        self.channels = int(meta.get("input_channels", "1"))
        names = [o.name for o in session.get_outputs()]
        self._outputs = [n for n in ("probability", "density") if n in names] or names[:1]

    @classmethod
    def load(
        cls,
        model_path: str | Path | None = None,
        intra_op_threads: int = 2,
        threshold: float | None = None,
        fallback: bool = True,
        allow_spinning: bool = True,
        resample: bool = True,
    ) -> MarkerDetector | ClassicalDetector:
        """The detector of ``model_path`` (default: the shipped ``models/marker_unet.onnx``).

        ``intra_op_threads`` and ``allow_spinning`` go to :func:`make_session`;
        ``resample``: see the class.

        If the model file is missing (or onnxruntime is not installed) and ``fallback``
        is true, warns (``RuntimeWarning``) and returns a :class:`ClassicalDetector`;
        with ``fallback=False`` raises ``FileNotFoundError`` / ``ImportError``.
        """
        path = DEFAULT_MODEL_PATH if model_path is None else Path(model_path)
        problem: Exception | None = None
        if not path.is_file():
            problem = FileNotFoundError(f"marker model not found: {path}")
        else:
            try:
                import onnxruntime  # noqa: F401
            except ImportError as exc:
                problem = exc
        if problem is not None:
            if not fallback:
                raise problem
            warnings.warn(
                f"{problem}; falling back to the classical (top-hat) marker detector, "
                "which is less accurate (docs/detection.md)",
                RuntimeWarning,
                stacklevel=2,
            )
            return ClassicalDetector()
        session = make_session(path, intra_op_threads, allow_spinning)
        return cls(session, threshold=threshold, model_path=path, resample=resample)

    def predict(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Network outputs for its input ``(C, H, W)`` (:func:`network_input`):
        ``probability (H, W)`` float32 and, when the model has the second head,
        ``density (H, W)`` float32 (markers per pixel), else None. Pads (edge
        replication) to a multiple of the stride."""
        _, h, w = inputs.shape
        s = self.stride
        ph, pw = (-h) % s, (-w) % s
        x = inputs
        if ph or pw:
            x = np.pad(inputs, ((0, 0), (0, ph), (0, pw)), mode="edge")
        outs = self.session.run(self._outputs, {self._input: np.ascontiguousarray(x[None])})
        prob = np.ascontiguousarray(outs[0][0, 0, :h, :w], dtype=np.float32)
        density = None
        if len(outs) > 1:
            density = np.ascontiguousarray(outs[1][0, 0, :h, :w], dtype=np.float32)
        return prob, density

    def detection_size(self, shape: tuple[int, int], carm: Any | None) -> tuple[int, int]:
        """``(H, W)`` the network runs at for a frame of ``shape`` seen by ``carm``
        (:func:`working_size` at the model's pixel size; the frame's size when
        ``resample`` is off)."""
        return working_size(shape, carm, self.mm_per_px) if self.resample else shape

    def detect(
        self, image: np.ndarray, carm: Any | None = None, polarity: str = "bright"
    ) -> Detections:
        """Markers in ``image`` (``(H, W)`` uint8/uint16/float).

        Args:
            image: the frame, any size (padded internally to a multiple of the stride).
            carm: the C-arm geometry, optional; when given, the image size must match its
                ``image_size_px``, and its pixel size at the isocentre scales the
                size-dependent extraction parameters and decides whether the frame is
                resampled to the network's pixel size (:meth:`detection_size`; the
                ``timings_ms`` then have a ``resample`` entry, inside ``normalize``).
                Without one the frame is taken to have the network's pixel size.
            polarity: ``"bright"`` (more attenuation is brighter, as the simulator writes
                it) or ``"dark"`` (markers dark: a transmission / fluoroscopy display).

        Raises:
            DetectionError: a bad image (:func:`validate_image`), a size mismatch or an
                unknown polarity.
        """
        timings: dict[str, float] = {}
        start = time.perf_counter()
        arr = validate_image(image)
        _check_carm(arr, carm)
        x = normalize_image(arr, polarity)
        size = self.detection_size(x.shape, carm)
        x, mm_per_px = _resample(x, size, carm, self.mm_per_px, timings)
        inputs, background = network_input(x, self.channels)
        t0 = _timed(timings, "normalize", start)
        prob, density = self.predict(inputs)
        t0 = _timed(timings, "network", t0)
        seeds = prob > self.detection_threshold
        weights = component_weights(x, background, prob)
        opts = self.options.scaled(DEFAULT_MM_PER_PX / mm_per_px)
        dens = density if self.count_by == "density" else None
        uv, score, area, _ = extract_markers(seeds, weights, prob, dens, opts)
        uv, area = _to_frame(uv, area, size, arr.shape)
        if size == arr.shape and self.threshold == self.detection_threshold:
            mask = seeds  # the same threshold on the same map: no second pass
        else:
            prob = _upsample(prob, arr.shape)
            mask = prob > self.threshold
        _timed(timings, "extract", t0)
        timings["total"] = (time.perf_counter() - start) * 1e3
        return Detections(uv, score, area, prob, mask, timings, detector=self.kind)


# ---------------------------------------------------------------------- classical


class ClassicalDetector:
    """Top-hat blob detector, the baseline and the fallback when no model is available.

    On the normalised image: white top-hat with an ``tophat_px`` square (keeps bright
    objects narrower than it), Gaussian smoothing (``sigma_px``, a matched filter for a
    marker-sized blob), noise level ``σ`` = 1.4826 x MAD of the smoothed top-hat; a
    component of the pixels above ``low_snr σ`` and above ``relative`` times the local
    maximum (``peak_window_px`` square) is a marker when it holds a pixel above
    ``high_snr σ``, is not larger than ``max_area_px`` and not elongated like a wire or
    catheter (``max_elongation``); a rejected component is cut again at
    ``relative_retry`` (a marker sitting on a wire), keeping pieces of at least
    ``retry_min_area_px``. Its centre is the contrast-weighted centroid
    (:func:`extract_markers`, same splitting as the network detector).

    The pixel sizes are those of the default C-arm (:data:`DEFAULT_MM_PER_PX`); they are
    scaled to a C-arm's pixel size within :data:`RESAMPLE_TOLERANCE` of it, and a frame
    beyond is resampled to it (``resample``, as :class:`MarkerDetector`).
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
        """Pixels of the marker-like components of ``low`` and of the rejected ones
        (``high_snr``: the peak threshold, default the attribute)."""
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

    def detection_size(self, shape: tuple[int, int], carm: Any | None) -> tuple[int, int]:
        """``(H, W)`` the filters run at (as :meth:`MarkerDetector.detection_size`)."""
        return working_size(shape, carm, self.mm_per_px) if self.resample else shape

    def detect(
        self, image: np.ndarray, carm: Any | None = None, polarity: str = "bright"
    ) -> Detections:
        """Markers in ``image``; arguments, result and errors as :meth:`MarkerDetector.detect`."""
        timings: dict[str, float] = {}
        t0 = start = time.perf_counter()
        arr = validate_image(image)
        _check_carm(arr, carm)
        x = normalize_image(arr, polarity)
        work = self.detection_size(x.shape, carm)
        x, mm_per_px = _resample(x, work, carm, self.mm_per_px, timings)
        t0 = _timed(timings, "normalize", t0)
        factor = self.mm_per_px / mm_per_px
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
        prob = np.clip(snr / (2.0 * self.high_snr), 0.0, 1.0).astype(np.float32)
        t0 = _timed(timings, "filter", t0)
        weights = np.where(mask, np.maximum(contrast, 0.0), 0.0).astype(np.float32)
        uv, _, area_px, labels_m = extract_markers(
            mask, weights, None, None, self.options.scaled(factor)
        )
        sel = np.flatnonzero(labels_m)
        peaks = np.zeros(len(uv) + 1)
        np.maximum.at(peaks, labels_m.ravel()[sel], snr.ravel()[sel])
        score = peaks[1:] / (peaks[1:] + 6.0)
        uv, area_px = _to_frame(uv, area_px, work, arr.shape)
        prob, mask = _upsample(prob, arr.shape), _upsample(mask, arr.shape)
        _timed(timings, "extract", t0)
        timings["total"] = (time.perf_counter() - start) * 1e3
        return Detections(uv, score, area_px, prob, mask, timings, detector=self.kind)


def model_metadata(model_path: str | Path | None = None) -> Mapping[str, Any]:
    """The metadata of an ONNX marker model (default: the shipped one), JSON fields decoded."""
    import onnxruntime as ort

    path = DEFAULT_MODEL_PATH if model_path is None else Path(model_path)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    out: dict[str, Any] = {}
    for key, value in sess.get_modelmeta().custom_metadata_map.items():
        try:
            out[key] = json.loads(value)
        except (json.JSONDecodeError, TypeError):
            out[key] = value
    return out


def load_detector(
    kind: str = "onnx", model_path: str | Path | None = None, intra_op_threads: int = 2
) -> MarkerDetector | ClassicalDetector:
    """``kind`` ``"onnx"`` (:meth:`MarkerDetector.load`, falls back with a warning) or
    ``"classical"``."""
    if kind == "onnx":
        return MarkerDetector.load(model_path, intra_op_threads=intra_op_threads)
    if kind == "classical":
        return ClassicalDetector()
    raise ValueError(f"detector kind must be 'onnx' or 'classical', got {kind!r}")


__all__ = [
    "DEFAULT_MODEL_PATH",
    "NORMALIZATION_ID",
    "ClassicalDetector",
    "DetectionError",
    "Detections",
    "ExtractOptions",
    "MarkerDetector",
    "component_weights",
    "detect_file",
    "extract_markers",
    "load_detector",
    "local_background",
    "mm_per_px_at_isocenter",
    "network_input",
    "normalize_image",
    "read_image",
    "validate_image",
]


def read_image(path: str | Path) -> np.ndarray:
    """A single-channel 8/16-bit (or float TIFF) image file as an ``(H, W)`` array.

    Raises:
        DetectionError: the file cannot be read or is not single-channel.
    """
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DetectionError(f"cannot read image {path}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2:
        raise DetectionError(
            f"image {path} must be single-channel, got shape {img.shape} (convert it to grey)"
        )
    return img


def detect_file(
    image_path: str | Path,
    carm: Any | None = None,
    detector: str = "onnx",
    model_path: str | Path | None = None,
    intra_op_threads: int = 2,
    polarity: str = "bright",
) -> Detections:
    """Detect markers in an image file (the ``detect`` command): :func:`read_image`, then
    :func:`load_detector` (``"onnx"`` falls back to the classical detector with a warning
    when the model is missing) and ``detect(image, carm, polarity)``."""
    check_polarity(polarity)
    image = read_image(image_path)
    det = load_detector(detector, model_path, intra_op_threads)
    return det.detect(image, carm, polarity)
