"""The acquisition and detector parameters of one frame (:class:`XrayParams`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from stent_instantiation.sim.materials import Spectrum
from stent_instantiation.sim.xray.primitives import _Error


@dataclass(frozen=True)
class XrayParams:
    """Acquisition and detector parameters of :func:`render`.

    Attributes:
        photons_per_pixel: N0, expected detected quanta per pixel of the unattenuated
            beam (flat field, no patient), all energies together. Dose scales with it.
        aec_quanta: if set, automatic exposure control: N0 is chosen per frame so that
            the mean expected primary quanta over the central half of the image (in each
            direction) equals this value; the N0 used is ``RenderResult.n0``. With a
            ~200 mm water patient a fixed N0 of 400 leaves only ~5 quanta behind the
            patient, so a realistic low-dose frame is e.g. ``aec_quanta=400``.
        spectrum: energy bins and weights (:meth:`Spectrum.default`: 3 bins, 80 kVp).
        scatter_fraction: scatter-to-primary ratio (SPR) of a uniform patient; the
            scatter image is ``SPR · G_σ * primary``. Added only when a background
            (patient) is given. Default 0.5: abdomen with an anti-scatter grid.
        scatter_sigma_px: standard deviation of the scatter kernel, px.
        detector_blur_sigma_px: Gaussian standard deviation of the scintillator/pixel
            blur, px (applied to the quanta, after the noise).
        electronic_noise_sigma: additive Gaussian read noise, quanta (after the blur).
        bits: bit depth of the stored image, 8..16.
        log_scale: grey levels per unit attenuation; ``None`` = ``2 ** (bits − 4)``
            (attenuation 0..16 spans the full range: 4096 per unit at 16 bits).
        supersample: ``s``; each pixel is the mean of ``s²`` rays where objects are.
        marker_supersample: ``s`` in the pixels that a box (marker) can reach, for every
            object there (default 8: 64 rays; sub-pixel marker centres to ~0.01 px rms).
        supersample_pattern: ``"lattice"`` (default) or ``"grid"``
            (see :func:`supersample_offsets`).
        gaussian_above_quanta: pixels whose expected quanta exceed this value get the
            Gaussian approximation ``λ + √λ · z`` of Poisson noise (same mean and
            variance, ~4× faster); below it, exact Poisson. ``None``: always Poisson.
        iodine_mg_per_ml: iodine concentration of the contrast-filled blood in the
            ``iodine_mm`` map, mg I per mL.
        motion_includes_background: motion shifts move the patient background too
            (table or whole-patient motion); ``False``: only the objects and the iodine
            map move (respiratory motion of the aorta over a still spine).
        motion_full_sampling: under motion, trace every supersample ray at every
            sub-exposure shift (cost × S); ``False`` (default): each supersample ray
            gets one shift (cost of a static frame; see :func:`render`).
        min_quanta: floor of the detector signal before the logarithm, quanta.
    """

    photons_per_pixel: float = 400.0
    aec_quanta: float | None = None
    spectrum: Spectrum = field(default_factory=Spectrum.default)
    scatter_fraction: float = 0.5
    scatter_sigma_px: float = 40.0
    detector_blur_sigma_px: float = 0.6
    electronic_noise_sigma: float = 0.0
    bits: int = 16
    log_scale: float | None = None
    supersample: int = 4
    marker_supersample: int = 8
    supersample_pattern: str = "lattice"
    gaussian_above_quanta: float | None = 50.0
    iodine_mg_per_ml: float = 20.0
    motion_includes_background: bool = True
    motion_full_sampling: bool = False
    min_quanta: float = 0.5

    def __post_init__(self) -> None:
        def check(name: str, ok: bool) -> None:
            if not ok:
                raise _Error(f"XrayParams.{name}: invalid value {getattr(self, name)!r}")

        check("photons_per_pixel", _pos(self.photons_per_pixel))
        check("aec_quanta", self.aec_quanta is None or _pos(self.aec_quanta))
        check("spectrum", isinstance(self.spectrum, Spectrum))
        check("scatter_fraction", _nonneg(self.scatter_fraction))
        check("scatter_sigma_px", _nonneg(self.scatter_sigma_px))
        check("detector_blur_sigma_px", _nonneg(self.detector_blur_sigma_px))
        check("electronic_noise_sigma", _nonneg(self.electronic_noise_sigma))
        check("bits", isinstance(self.bits, int) and 8 <= self.bits <= 16)
        check("log_scale", self.log_scale is None or _pos(self.log_scale))
        check("supersample", isinstance(self.supersample, int) and 1 <= self.supersample <= 16)
        check(
            "marker_supersample",
            isinstance(self.marker_supersample, int) and 1 <= self.marker_supersample <= 16,
        )
        check("supersample_pattern", self.supersample_pattern in ("lattice", "grid"))
        check(
            "gaussian_above_quanta",
            self.gaussian_above_quanta is None or _nonneg(self.gaussian_above_quanta),
        )
        check("iodine_mg_per_ml", _nonneg(self.iodine_mg_per_ml))
        check("min_quanta", _pos(self.min_quanta))

    @property
    def scale(self) -> float:
        """Grey levels per unit attenuation (``log_scale`` or ``2 ** (bits − 4)``)."""
        return float(self.log_scale) if self.log_scale is not None else float(2 ** (self.bits - 4))


def _pos(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def _nonneg(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x >= 0
