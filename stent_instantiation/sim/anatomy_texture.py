"""Domain-randomised anatomy texture added to a background: vessels, nodules, fine structure.

The CT bank is one patient at one reconstruction's resolution (0.7 x 0.7 x 2.5 mm voxels
smooth away everything finer than ~2 mm), and the procedural backgrounds are smooth
shapes. Real radiographs are full of fine structure the network never saw: branching
lung vessels (bright lines of 1-5 mm tapering outward), their crossings and end-on
vessels (small round dots, the look-alikes of a marker), nodules, and a fine mottled
texture. :func:`add_anatomy_texture` draws such structure at random into a
:class:`~stent_instantiation.sim.background.Background`'s ``water_mm`` (the soft-tissue
contrast of a vessel in air-filled lung is a few millimetres of water) so that the
detector learns that a small bright blob of *soft-tissue* contrast is not a marker. Also
:func:`vary_window`: a random gain of the whole background around its median, the
dynamic range (window) variation between patients and body parts.

Texture, not anatomy: the structures are not placed in 3D; they are drawn in the image
plane in millimetres at the isocentre (the C-arm's pixel size), which is what matters for
a detector. Used for training only (``train.data.FrameConditions.p_texture``).

May import: ``geometry.carm``, ``sim.background``, numpy and OpenCV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from stent_instantiation.geometry.carm import CArm
from stent_instantiation.sim.background import Background, _px_per_mm_at_isocenter

__all__ = ["TextureOptions", "add_anatomy_texture", "vary_window"]


@dataclass(frozen=True)
class TextureOptions:
    """How much texture :func:`add_anatomy_texture` draws (ranges inclusive, uniform).

    Attributes:
        vessel_trees: number of branching vessel trees.
        vessel_width_mm: width of a tree's root vessel, mm (branches taper).
        vessel_contrast_mm: water-equivalent thickness at a vessel's centre line per mm
            of its width, mm/mm (a round vessel of width w has about w of water).
        dots: number of end-on vessels / nodules (small round blobs).
        dot_diameter_mm: their diameter, mm.
        mottle_mm: amplitude (water mm) of the band-pass mottle.
        mottle_scale_mm: its spatial scale (the band-pass centre), mm.
    """

    vessel_trees: tuple[int, int] = (2, 8)
    vessel_width_mm: tuple[float, float] = (1.5, 6.0)
    vessel_contrast_mm: tuple[float, float] = (0.8, 3.0)
    dots: tuple[int, int] = (0, 40)
    dot_diameter_mm: tuple[float, float] = (1.0, 6.0)
    mottle_mm: tuple[float, float] = (0.0, 6.0)
    mottle_scale_mm: tuple[float, float] = (1.0, 6.0)

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            lo, hi = getattr(self, name)
            if not (0 <= lo <= hi) or not math.isfinite(hi):
                raise ValueError(
                    f"TextureOptions.{name} must be a range 0 <= lo <= hi, got {(lo, hi)}"
                )


def _tree(
    canvas: np.ndarray, rng: np.random.Generator, px_per_mm: float, opts: TextureOptions
) -> None:
    """Draw one branching vessel tree into ``canvas`` (water mm, float32, in place)."""
    H, W = canvas.shape
    width = float(rng.uniform(*opts.vessel_width_mm))
    gain = float(rng.uniform(*opts.vessel_contrast_mm))
    stack = [
        (
            np.array([rng.uniform(0, W), rng.uniform(0, H)]),
            float(rng.uniform(0, 2 * math.pi)),
            width,
            0,
        )
    ]
    while stack:
        p, heading, w_mm, depth = stack.pop()
        length_px = float(rng.uniform(15.0, 60.0)) * px_per_mm * (0.7**depth)
        n = max(3, int(length_px / 3.0))
        pts = [p]
        for _ in range(n):
            heading += float(rng.normal(0.0, 0.15))
            pts.append(pts[-1] + (length_px / n) * np.array([math.cos(heading), math.sin(heading)]))
        thick = max(1, round(w_mm * px_per_mm))
        layer = np.zeros_like(canvas)
        cv2.polylines(
            layer, [np.round(np.array(pts) * 4).astype(np.int32)], False, 1.0, thick, cv2.LINE_AA, 2
        )
        # a round vessel: blur the flat stroke to a rounded profile
        layer = cv2.GaussianBlur(layer, (0, 0), sigmaX=max(0.5, thick / 3.0))
        canvas += np.float32(gain * w_mm) * layer
        if depth < 4 and w_mm > 0.8:
            end = pts[-1]
            for sign in (-1.0, 1.0):
                if rng.random() < 0.8:
                    stack.append(
                        (end, heading + sign * float(rng.uniform(0.3, 0.9)), w_mm * 0.7, depth + 1)
                    )


def add_anatomy_texture(
    background: Background,
    carm: CArm,
    rng: np.random.Generator,
    options: TextureOptions | None = None,
) -> Background:
    """``background`` with random vessels, dots and mottle added to ``water_mm``.

    Args:
        background: the background to add to (not changed).
        carm: its C-arm (for the pixel size at the isocentre).
        rng: the random generator; the only source of randomness.
        options: the amounts (default :class:`TextureOptions`).

    Returns:
        A new :class:`Background` (``bone_mm`` and ``aorta_mm`` kept); ``water_mm`` stays
        >= 0.
    """
    opts = options or TextureOptions()
    px_per_mm = float(np.mean(_px_per_mm_at_isocenter(carm)))
    H, W = background.shape
    extra = np.zeros((H, W), np.float32)
    for _ in range(int(rng.integers(opts.vessel_trees[0], opts.vessel_trees[1] + 1))):
        _tree(extra, rng, px_per_mm, opts)
    n_dots = int(rng.integers(opts.dots[0], opts.dots[1] + 1))
    if n_dots:
        dots = np.zeros((H, W), np.float32)
        for _ in range(n_dots):
            d_mm = float(rng.uniform(*opts.dot_diameter_mm))
            r_px = max(0.5, 0.5 * d_mm * px_per_mm)
            centre = (int(rng.integers(0, W) * 4), int(rng.integers(0, H) * 4))
            layer = np.zeros((H, W), np.float32)
            cv2.circle(layer, centre, round(r_px * 4), 1.0, -1, cv2.LINE_AA, 2)
            # a sphere's chord profile ~ a blurred disc; contrast ~ its diameter in water
            layer = cv2.GaussianBlur(layer, (0, 0), sigmaX=max(0.5, r_px / 2.0))
            dots += np.float32(d_mm * rng.uniform(0.5, 1.0)) * layer
        extra += dots
    amp = float(rng.uniform(*opts.mottle_mm))
    if amp > 0:
        s = float(rng.uniform(*opts.mottle_scale_mm)) * px_per_mm
        noise = rng.standard_normal((H, W)).astype(np.float32)
        band = cv2.GaussianBlur(noise, (0, 0), sigmaX=s / 2) - cv2.GaussianBlur(
            noise, (0, 0), sigmaX=s
        )
        band *= np.float32(amp / (float(band.std()) + 1e-6))
        extra += band
    water = np.maximum(background.water_mm + extra, 0.0)
    return Background(
        water, background.bone_mm, background.aorta_mm, background.description + " + texture"
    )


def vary_window(
    background: Background, rng: np.random.Generator, gain: tuple[float, float]
) -> Background:
    """``background`` with its water and bone maps scaled about their medians.

    ``water' = median + g · (water − median)`` (the same ``g``, drawn log-uniformly in
    ``gain``, for bone about its own median): a patient or body part with more or less
    contrast between thin and thick parts, the dynamic range the detector's normalisation
    divides by. Path lengths stay >= 0.
    """
    lo, hi = gain
    if not (0 < lo <= hi):
        raise ValueError(f"vary_window: gain must be a range 0 < lo <= hi, got {gain}")
    g = np.float32(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    w_med = np.float32(np.median(background.water_mm))
    b_med = np.float32(np.median(background.bone_mm))
    water = np.maximum(w_med + g * (background.water_mm - w_med), 0.0)
    bone = np.maximum(b_med + g * (background.bone_mm - b_med), 0.0)
    return Background(
        water, bone, background.aorta_mm, background.description + f" x{float(g):.2f}"
    )
