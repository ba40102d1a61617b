"""Frame checks, polarity and normalisation: from any frame to the network's input.

Step 1 of both detectors: :func:`validate_image` (2-D, non-empty, finite, numeric),
:func:`check_image_size` (the frame matches its C-arm), :func:`normalize_image`
(``x = (I - p50) / (p99.5 - p0.5)``, percentiles of ``I[::4, ::4]``,
:data:`NORMALIZATION_ID`; markers made bright whatever the frame's :data:`POLARITIES`),
then :func:`network_input`: channel 0 ``x``, channel 1 the local contrast of ``x`` (minus
:func:`local_background`, a grey opening) in units of the estimated noise. The training
code calls these very functions, so training and inference see identical inputs.

Cost (issue #17): the percentiles by one sort of the sample (:func:`sample_percentiles`,
hand-written because ``np.percentile`` of several percentiles partitions the sample at
every neighbouring index, about three sorts' worth; same values), the medians by one
``partition`` each, and the results written into arrays the detector reuses
(``out=``, :mod:`.workspace`). The outputs are those of the earlier ``np.percentile`` /
``np.median`` / ``np.stack`` code bit for bit (test/detect/test_fast_path.py).
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from stent_instantiation.errors import DetectionError

#: Identifier of the input normalisation, stored in (and checked against) the model.
NORMALIZATION_ID = "robust-v1: (I - p50) / (p99.5 - p0.5), percentiles of I[::4, ::4]"

#: How a frame's intensity shows attenuation: ``"bright"``: more attenuation is brighter (a
#: log-attenuation image, as the simulator writes it; radiograph display); ``"dark"``:
#: more attenuation is darker (a display with the markers dark on grey, its grey levels
#: roughly logarithmic); ``"transmission"``: proportional to the transmitted intensity
#: (raw, offset-corrected detector counts; markers dark), turned into log attenuation by
#: ``-log`` before the normalisation.
POLARITIES = ("bright", "dark", "transmission")

#: Scale of the contrast channel: the network sees ``CONTRAST_SCALE * SNR``.
CONTRAST_SCALE = 0.1
#: The contrast channel's noise level: ``"mad"`` (every shipped model): 1.4826 x MAD of the
#: local contrast itself, which texture inflates (docs/detection.md, "Real anatomy");
#: ``"diff"``: ``DIFF_NOISE_SCALE`` x 1.4826 x MAD of neighbouring-pixel differences / sqrt 2,
#: which texture hardly moves. A model's metadata ``contrast_noise`` says which (absent:
#: ``"mad"``).
CONTRAST_NOISE_MODES = ("mad", "diff")
#: Scale of the ``"diff"`` noise level: the CT bank's median ratio of the two estimates
#: (``bench/contrast_noise.py``: 0.80), so that the channel keeps its scale on such frames.
DIFF_NOISE_SCALE = 0.8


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


def check_image_size(image: np.ndarray, carm: Any | None) -> None:
    """Check that ``image (H, W)`` has the C-arm's ``image_size_px`` ``[W, H]``.

    ``carm`` None: nothing to check.

    Raises:
        DetectionError: the sizes differ (the message gives both, width x height).
    """
    if carm is None:
        return
    w, h = (int(s) for s in carm.image_size_px)
    if image.shape != (h, w):
        raise DetectionError(
            f"image is {image.shape[1]} x {image.shape[0]} px (width x height) but the C-arm "
            f"{getattr(carm, 'name', '') or ''} has image_size_px [{w}, {h}]"
        )


def check_polarity(polarity: str) -> str:
    """``polarity`` if it is one of :data:`POLARITIES`, else :class:`DetectionError`."""
    if polarity not in POLARITIES:
        raise DetectionError(f"polarity must be one of {POLARITIES}, got {polarity!r}")
    return polarity


def sample_percentiles(sample: np.ndarray, q: tuple[float, ...]) -> np.ndarray:
    """``np.percentile(sample, q)`` (linear method) by one sort: ``(len(q),)`` float64.

    Written out because ``np.percentile`` of several ``q`` partitions the sample at every
    neighbouring index, which costs about three sorts of it (numpy 2.x); one SIMD sort and
    the same interpolation give the same values, bit for bit (the tests compare them):
    ``a + (b - a) * g``, or ``b - (b - a) * (1 - g)`` for ``g >= 0.5``, with ``a``, ``b``
    the order statistics around the virtual index ``(n - 1) q / 100``, ``b - a`` in the
    sample's dtype and the rest in float64. ``sample`` has no NaN.
    """
    s = np.sort(sample, axis=None)
    n = s.size
    virtual = (n - 1) * np.true_divide(np.asarray(q, dtype=np.float64), 100)
    below = np.floor(virtual)
    lo = below.astype(np.intp)
    hi = lo + 1
    top = virtual >= n - 1
    lo[top] = hi[top] = n - 1
    gamma = virtual - lo
    a, b = s[lo], s[hi]
    diff = b - a
    out = a + diff * gamma
    upper = gamma >= 0.5
    out[upper] = (b - diff * (1 - gamma))[upper]
    return out


def normalize_image(
    image: np.ndarray, polarity: str = "bright", out: np.ndarray | None = None
) -> np.ndarray:
    """The frame normalised so that markers are bright: ``(H, W)`` float32.

    ``(I - p50) / (p99.5 - p0.5)`` (:data:`NORMALIZATION_ID`), with the sign flipped for a
    ``"dark"`` image and ``I`` replaced by ``-log(max(I, floor))`` for a
    ``"transmission"`` one (:data:`POLARITIES`), so that markers are always bright in the
    result, as the network was trained.

    The percentiles are taken over ``I[::4, ::4]`` (fast; the markers, < 1 % of pixels, do
    not move them). A flat image (range 0) is divided by 1. A dark image normalised as
    ``"dark"`` equals its inverse (``c - I``) normalised as ``"bright"``; a transmission
    image ``c * exp(-a)`` normalised as ``"transmission"`` equals the log image ``a``
    normalised as ``"bright"``. The floor of a transmission image is half its smallest
    positive value in the sample (half a grey level of an integer image): zero and
    negative counts (offset-corrected noise) are taken as that.

    ``out``: a ``(H, W)`` float32 array to write the result into (and return), reused
    between frames; it must not overlap ``image``. None: a new array.

    Raises:
        DetectionError: an unknown ``polarity``; a transmission image without a positive
            value.
    """
    return normalize_with_range(image, polarity, out)[0]


def normalize_with_range(
    image: np.ndarray, polarity: str = "bright", out: np.ndarray | None = None
) -> tuple[np.ndarray, tuple[float, float]]:
    """:func:`normalize_image` and the frame's ``(p0.5, p99.5)`` of ``I[::4, ::4]``.

    The percentiles are float64 in input units (of the image as given, before the ``-log`` of a
    transmission image), what an ingest check of a usable dynamic range needs; for
    ``"bright"`` and ``"dark"`` it is the normalisation's own (one percentile pass).
    """
    check_polarity(polarity)
    x = np.asarray(image)
    if polarity == "transmission":
        raw = x[::4, ::4].astype(np.float32)
        lo_in, hi_in = sample_percentiles(raw, (0.5, 99.5))
        positive = raw[raw > 0]
        if positive.size == 0:
            x = x.astype(np.float32, copy=False)
            raise DetectionError(
                "a transmission image needs positive values (transmitted intensity), got "
                f"none in {x.shape[1]} x {x.shape[0]} px (range {float(x.min()):g}.."
                f"{float(x.max()):g})"
            )
        floor = np.float32(0.5 * float(positive.min()))
        x = np.log(np.maximum(x.astype(np.float32, copy=False), floor))
        np.negative(x, out=x)
    sample = x[::4, ::4].astype(np.float32, copy=False)
    lo, mid, hi = sample_percentiles(sample, (0.5, 50.0, 99.5))
    if polarity != "transmission":
        lo_in, hi_in = lo, hi
    scale = float(hi - lo)
    if not scale > 0.0:
        scale = 1.0
    if out is None:
        out = np.empty(x.shape, dtype=np.float32)
    # (x - mid) * s in float32, as (x.astype(float32) - float32(mid)) * float32(s)
    np.subtract(x, np.float32(mid), out=out, dtype=np.float32, casting="unsafe")
    out *= np.float32((-1.0 if polarity == "dark" else 1.0) / scale)
    return out, (lo_in, hi_in)


def local_background(
    image: np.ndarray, size_px: int = 11, out: np.ndarray | None = None
) -> np.ndarray:
    """The background under small bright objects: ``(H, W)`` float32.

    A grey opening with a ``size_px`` square (removes anything narrower than
    ``size_px``), then a 5 x 5 box mean. ``out``: a ``(H, W)`` float32 array to write
    it into (reused between frames), not overlapping ``image``.
    """
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (size_px, size_px))
    src = image.astype(np.float32, copy=False)
    if out is None:
        opened = cv2.morphologyEx(src, cv2.MORPH_OPEN, kernel)
        return cv2.blur(opened, (5, 5))
    cv2.morphologyEx(src, cv2.MORPH_OPEN, kernel, dst=out)
    return cv2.blur(out, (5, 5), dst=out)  # OpenCV's box filter works in place


def _median(sample: np.ndarray) -> float:
    """``float(np.median(sample))`` of a float array: one copy, partitioned in place."""
    flat = sample.flatten()
    n = flat.size
    k = n // 2
    if n % 2:
        flat.partition(k)
        return float(flat[k])
    flat.partition((k - 1, k))
    # np.median's mean of the two middle values, in the array's dtype
    return float(np.mean(flat[k - 1 : k + 1]))


def network_input(
    normalized: np.ndarray,
    channels: int = 2,
    out: np.ndarray | None = None,
    background: np.ndarray | None = None,
    noise: str = "mad",
) -> tuple[np.ndarray, np.ndarray]:
    """The network's input ``(channels, H, W)`` float32 and the local background ``(H, W)``.

    Channel 0 is the normalised image (:func:`normalize_image`); channel 1 (when
    ``channels == 2``) its local contrast in units of the noise: ``(x - b - m) / σ *
    CONTRAST_SCALE`` with ``b`` = :func:`local_background`, ``m`` and ``σ`` the median and
    1.4826 x MAD of ``x - b`` over every 4th pixel. The contrast channel is dose- and
    scale-invariant; the network still sees the image itself for shape and context.
    The same function builds the training crops' input (on the full frame, before
    cropping) and the detector's input. ``noise``: how ``σ`` is estimated
    (:data:`CONTRAST_NOISE_MODES`; ``"diff"``: from neighbouring-pixel differences).

    ``out`` ``(2, H, W)`` and ``background`` ``(H, W)``: float32 arrays to write the
    results into (the detector reuses them between frames); ``normalized`` may be
    ``out[0]`` itself (no copy then). None: new arrays.
    """
    if noise not in CONTRAST_NOISE_MODES:
        raise DetectionError(
            f"network_input noise must be one of {CONTRAST_NOISE_MODES}, got {noise!r}"
        )
    background = local_background(normalized, out=background)
    if channels == 1:
        return normalized[None], background
    if out is None:
        out = np.empty((2, *normalized.shape), dtype=np.float32)
    snr = out[1]
    np.subtract(normalized, background, out=snr)  # the contrast
    sample = snr[::4, ::4]
    med = _median(sample)
    dev = np.abs(sample - med)
    sigma = 1.4826 * _median(dev)
    if noise == "diff":
        # pairs (0, 1), (4, 5), ... of every 4th row: neighbouring-pixel differences
        diff = normalized[::4, 1::4] - normalized[::4, 0:-1:4]
        diff = diff * np.float32(1.0 / math.sqrt(2.0))
        dmed = _median(diff)
        sigma = DIFF_NOISE_SCALE * 1.4826 * _median(np.abs(diff - np.float32(dmed)))
    if not sigma > 0.0:
        sigma = 1.0
    snr -= np.float32(med)
    snr *= np.float32(CONTRAST_SCALE / sigma)
    if normalized.ctypes.data != out[0].ctypes.data:  # not out[0] itself
        out[0] = normalized
    return out, background
