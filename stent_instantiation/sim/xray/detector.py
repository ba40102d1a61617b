"""The detector of a frame: dose, scatter, quantum noise, blur, read noise, log, quantisation.

From the relative primary transmission ``p_rel`` of every pixel::

    flat field      N0      = photons_per_pixel, or chosen by automatic exposure control
    primary         P       = N0 · p_rel
    scatter         S       = SPR · G_σs * P                (only with a patient background)
    detected quanta counts  ~ Poisson(P + S)                (rng=None: the expectation)
    signal          I       = G_σd * counts + electronic noise
    stored image    value   = round(clip(−ln(max(I, min_quanta) / N0) · log_scale, 0,
                                          2^bits − 1))      (uint16)
"""

from __future__ import annotations

import cv2
import numpy as np

from stent_instantiation.sim.xray.params import XrayParams
from stent_instantiation.stopwatch import Stopwatch


def _flat_field_quanta(p_rel: np.ndarray, params: XrayParams) -> float:
    """N0, the flat-field quanta per pixel of the frame.

    ``photons_per_pixel``, or under automatic exposure control the value that puts a mean
    of ``aec_quanta`` expected primary quanta behind the central half of the image.
    """
    H, W = p_rel.shape
    if params.aec_quanta is not None:
        region = p_rel[H // 4 : H - H // 4, W // 4 : W - W // 4]
        return params.aec_quanta / max(float(region.mean()), 1e-12)
    return float(params.photons_per_pixel)


def _primary_and_scatter(
    p_rel: np.ndarray, n0: float, with_scatter: bool, params: XrayParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(primary, scatter, expected)`` ``(H, W)`` float32 quanta (``expected`` = their sum).

    ``with_scatter``: a patient is in the beam (no scatter from air).
    """
    primary = p_rel * np.float32(n0)
    if with_scatter and params.scatter_fraction > 0:
        scatter = _broad_blur(primary, params.scatter_sigma_px)
        scatter *= np.float32(params.scatter_fraction)
        expected = primary + scatter
    else:
        scatter = np.zeros_like(primary)
        expected = primary
    return primary, scatter, expected


def _detect(
    expected: np.ndarray,
    n0: float,
    params: XrayParams,
    rng: np.random.Generator | None,
    watch: Stopwatch,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The detector's response to ``expected (H, W)`` quanta.

    Args:
        expected: float32 expected quanta (primary and scatter).
        n0: flat-field quanta per pixel.
        params: the detector parameters.
        rng: random generator of the quantum and electronic noise; None: no noise.
        watch: books ``noise`` and ``blur`` (with an rng) and ``log_quantise``.

    Returns:
        ``(image uint16, attenuation float64 (noise-free), counts float32 or None)``.
    """
    floor = np.float32(params.min_quanta)
    clean = _gauss(expected, params.detector_blur_sigma_px)
    # float32 log (relative error ~1e-7), returned as float64
    attenuation = (-np.log(np.maximum(clean, floor) * np.float32(1.0 / n0))).astype(np.float64)
    counts = None
    if rng is not None:
        counts = _quantum_noise(expected, rng, params.gaussian_above_quanta)
        watch.lap("noise")
        signal = _gauss(counts, params.detector_blur_sigma_px)
        if params.electronic_noise_sigma > 0:
            read = rng.standard_normal(signal.shape, dtype=np.float32)
            signal = signal + read * np.float32(params.electronic_noise_sigma)
        watch.lap("blur")
        att_img = -np.log(np.maximum(signal, floor) * np.float32(1.0 / n0))
    else:
        att_img = attenuation
    top = np.float32(2**params.bits - 1)
    image = np.rint(np.clip(att_img * params.scale, 0.0, top)).astype(np.uint16)
    watch.lap("log_quantise")
    return image, attenuation, counts


def _quantum_noise(
    expected: np.ndarray, rng: np.random.Generator, gaussian_above: float | None
) -> np.ndarray:
    """Detected quanta ``(H, W)`` float32 for the expected quanta ``expected``.

    Exact Poisson where ``expected < gaussian_above`` (everywhere if ``None``), the
    Gaussian ``λ + √λ · z`` (same mean and variance, clipped at 0) elsewhere.
    """
    if gaussian_above is None:
        return rng.poisson(expected).astype(np.float32)
    z = rng.standard_normal(expected.shape, dtype=np.float32)
    counts = np.sqrt(expected)
    counts *= z
    counts += expected
    np.maximum(counts, 0.0, out=counts)
    low = np.flatnonzero(expected < gaussian_above)
    if low.size:
        counts.reshape(-1)[low] = rng.poisson(expected.reshape(-1)[low])
    return counts


def _gauss(img: np.ndarray, sigma: float) -> np.ndarray:
    if sigma <= 0:
        return img
    return cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)


def _broad_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur with a broad kernel, computed on a downsampled copy."""
    h, w = img.shape
    f = int(min(16, max(1, sigma // 4)))
    if f == 1:
        return _gauss(img, sigma)
    small = cv2.resize(img, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA)
    small = _gauss(small, sigma / f)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
