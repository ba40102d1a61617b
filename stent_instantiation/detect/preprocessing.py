"""Frame checks, polarity and normalisation: from any frame to the network's input.

Step 1 of both detectors: :func:`validate_image` (2-D, non-empty, finite, numeric),
:func:`check_image_size` (the frame matches its C-arm), :func:`normalize_image`
(``x = (I - p50) / (p99.5 - p0.5)``, percentiles of ``I[::4, ::4]``,
:data:`NORMALIZATION_ID`; markers made bright whatever the frame's :data:`POLARITIES`),
then :func:`network_input`: channel 0 ``x``, channel 1 the local contrast of ``x`` (minus
:func:`local_background`, a grey opening) in units of the estimated noise. The training
code calls these very functions, so training and inference see identical inputs.
"""

from __future__ import annotations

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


def normalize_image(image: np.ndarray, polarity: str = "bright") -> np.ndarray:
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


def local_background(image: np.ndarray, size_px: int = 11) -> np.ndarray:
    """The background under small bright objects: ``(H, W)`` float32.

    A grey opening with a ``size_px`` square (removes anything narrower than
    ``size_px``), then a 5 x 5 box mean.
    """
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (size_px, size_px))
    opened = cv2.morphologyEx(image.astype(np.float32, copy=False), cv2.MORPH_OPEN, kernel)
    return cv2.blur(opened, (5, 5))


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
