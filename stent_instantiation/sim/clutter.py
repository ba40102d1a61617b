"""Random clutter of real FEVAR fluoroscopy for training data: devices, anatomy, artefacts.

Two entry points, both driven by one :class:`ClutterOptions` (a probability per frame of
each family, plus sizes):

- :func:`draw_scene_clutter`: the physical families of one C-arm view, in its X-ray
  source frame (mm): guidewires, sheaths / delivery systems, ECG electrodes and leads,
  surgical clips, sternal wires (:class:`~stent_instantiation.sim.xray.Boxes` and
  :class:`~stent_instantiation.sim.xray.Tubes` for the renderer), calcified plaque (an
  extra cortical-bone path map) and contrast-filled branch vessels (an extra iodine path
  map). Sizes, materials and their sources: :mod:`.clutter_devices` (solids) and
  :mod:`.clutter_anatomy` (maps); placement: :mod:`.clutter_geometry`.
- :func:`apply_detector_artefacts`: what the detector and the display add to a rendered
  ``uint16`` frame: collimator edges, image-intensifier vignetting, anti-scatter grid
  lines, detector lag, display edge enhancement and dead pixels
  (:mod:`.clutter_artefacts`).

Materials used (all in :data:`~stent_instantiation.sim.materials.MATERIALS`):
``steel_316l``, ``nitinol``, ``catheter_polymer``, ``polyethylene``,
``platinum_iridium``, ``copper``, and the renderer's ``bone_cortical`` (plaque map) and
contrast (iodine map). Missing, and stood in for: titanium (clips: steel of equal
attenuation), silver (ECG sensor ring: steel).

Randomness: each family draws from its own generator, seeded from one draw of ``rng``,
so switching one family on or off does not change what the others draw; a family of
probability 0 draws nothing, and with every probability 0 (:meth:`ClutterOptions.none`)
``rng`` is not used at all. Equal seeds give equal clutter.

May import: ``geometry.carm``, ``sim.materials``, ``sim.xray``, numpy, scipy and OpenCV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from stent_instantiation.geometry.carm import CArm
from stent_instantiation.sim import clutter_anatomy as anatomy
from stent_instantiation.sim import clutter_artefacts as artefacts
from stent_instantiation.sim import clutter_devices as devices
from stent_instantiation.sim import xray
from stent_instantiation.sim.clutter_devices import CLUTTER_LABEL_BASE
from stent_instantiation.sim.clutter_geometry import ViewGeometry

__all__ = [
    "CLUTTER_LABEL_BASE",
    "DETECTOR_FAMILIES",
    "SCENE_FAMILIES",
    "ClutterOptions",
    "SceneClutter",
    "apply_detector_artefacts",
    "draw_scene_clutter",
]

#: The physical families, in drawing order (option ``p_<name>``).
SCENE_FAMILIES = ("guidewire", "sheath", "ecg", "clips", "sternal_wires", "plaque", "vessels")
#: The detector / display families, in the order they act on a frame.
DETECTOR_FAMILIES = ("collimator", "vignetting", "grid", "lag", "edge_enhance", "dead_pixels")

_RANGES = (
    "guidewire_diameter_mm",
    "sheath_diameter_mm",
    "clip_length_mm",
    "sternal_wire_diameter_mm",
    "vessel_diameter_mm",
    "plaque_size_mm",
    "lag_fraction",
    "edge_gain",
    "edge_kernel_px",
)


@dataclass(frozen=True)
class ClutterOptions:
    """Probability per frame of each clutter family, and the families' sizes.

    The default is no clutter at all (:meth:`none`); :meth:`training` is the mix for
    training data.

    Attributes:
        p_guidewire, p_sheath, p_ecg, p_clips, p_sternal_wires, p_plaque, p_vessels:
            probability that a frame gets the physical family (:func:`draw_scene_clutter`).
        p_collimator, p_vignetting, p_grid, p_dead_pixels, p_lag, p_edge_enhance:
            probability of each detector / display artefact (:func:`apply_detector_artefacts`).
        max_count: at most this many guidewires, sheaths, electrodes, clip groups or
            vessel trees of a drawn family (at least one).
        guidewire_diameter_mm: ``(low, high)`` guidewire diameter, mm.
        sheath_diameter_mm: ``(low, high)`` sheath outer diameter, mm.
        clip_length_mm: ``(low, high)`` surgical clip leg length, mm.
        sternal_wire_diameter_mm: ``(low, high)`` sternal wire diameter, mm.
        vessel_diameter_mm: ``(low, high)`` branch vessel diameter at its root, mm.
        plaque_size_mm: ``(low, high)`` length of a calcified plaque patch, mm.
        slab_half_depth_mm: devices, clips, plaque and vessels lie within this depth of
            the isocenter (along the beam), mm; ECG electrodes and sternal wires lie on
            the body's surface instead.
        keep_out_mm: no physical object comes nearer than this (projected, at the
            isocenter's scale) to a keep-out pixel (a stent marker), mm.
        lag_fraction: ``(low, high)`` fraction of the previous frame that lags into this one.
        edge_kernel_px: ``(low, high)`` odd unsharp-mask kernel size, px.
        edge_gain: ``(low, high)`` unsharp-mask gain.
        grey_per_attenuation: grey levels of the stored image per unit attenuation (the
            renderer's ``XrayParams.scale``: 4096 at 16 bits).
    """

    p_guidewire: float = 0.0
    p_sheath: float = 0.0
    p_ecg: float = 0.0
    p_clips: float = 0.0
    p_sternal_wires: float = 0.0
    p_plaque: float = 0.0
    p_vessels: float = 0.0
    p_collimator: float = 0.0
    p_vignetting: float = 0.0
    p_grid: float = 0.0
    p_dead_pixels: float = 0.0
    p_lag: float = 0.0
    p_edge_enhance: float = 0.0
    max_count: int = 3
    guidewire_diameter_mm: tuple[float, float] = (0.36, 0.89)
    sheath_diameter_mm: tuple[float, float] = (4.0, 8.0)
    clip_length_mm: tuple[float, float] = (3.0, 9.0)
    sternal_wire_diameter_mm: tuple[float, float] = (0.7, 1.0)
    vessel_diameter_mm: tuple[float, float] = (2.0, 8.0)
    plaque_size_mm: tuple[float, float] = (1.0, 8.0)
    slab_half_depth_mm: float = 150.0
    keep_out_mm: float = 4.0
    lag_fraction: tuple[float, float] = (0.05, 0.3)
    edge_kernel_px: tuple[int, int] = (3, 15)
    edge_gain: tuple[float, float] = (0.3, 1.5)
    grey_per_attenuation: float = 4096.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.startswith("p_"):
                ok = isinstance(value, (int, float)) and 0.0 <= value <= 1.0
                if not ok:
                    raise ValueError(f"ClutterOptions.{f.name} must be in [0, 1], got {value!r}")
            elif f.name in _RANGES:
                try:
                    lo, hi = (float(x) for x in value)
                except (TypeError, ValueError):
                    lo, hi = math.nan, math.nan
                if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
                    raise ValueError(
                        f"ClutterOptions.{f.name} must be (low, high) with 0 < low <= high, "
                        f"got {value!r}"
                    )
        ek = self.edge_kernel_px
        if not all(float(k).is_integer() and int(k) % 2 == 1 for k in ek):
            raise ValueError(f"ClutterOptions.edge_kernel_px must be odd integers, got {ek!r}")
        if not (isinstance(self.max_count, int) and self.max_count >= 1):
            raise ValueError(
                f"ClutterOptions.max_count must be an int >= 1, got {self.max_count!r}"
            )
        for name in ("slab_half_depth_mm", "keep_out_mm", "grey_per_attenuation"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"ClutterOptions.{name} must be > 0, got {value!r}")
        if self.lag_fraction[1] >= 1.0:
            raise ValueError(f"ClutterOptions.lag_fraction must be < 1, got {self.lag_fraction!r}")

    @classmethod
    def none(cls) -> ClutterOptions:
        """No clutter (every probability 0)."""
        return cls()

    @classmethod
    def training(cls) -> ClutterOptions:
        """The training mix: each family in 20–50 % of the frames."""
        return cls(
            p_guidewire=0.5,
            p_sheath=0.35,
            p_ecg=0.25,
            p_clips=0.25,
            p_sternal_wires=0.2,
            p_plaque=0.4,
            p_vessels=0.35,
            p_collimator=0.35,
            p_vignetting=0.3,
            p_grid=0.3,
            p_dead_pixels=0.2,
            p_lag=0.3,
            p_edge_enhance=0.4,
        )

    def probability(self, family: str) -> float:
        """The probability of ``family`` (a name in the FAMILIES tuples)."""
        if family not in SCENE_FAMILIES + DETECTOR_FAMILIES:
            raise ValueError(f"unknown clutter family {family!r}")
        return float(getattr(self, f"p_{family}"))


@dataclass(frozen=True, eq=False)
class SceneClutter:
    """The physical clutter of one view, X-ray source frame (mm).

    Attributes:
        boxes: box sets (surgical clips), labels >= :data:`CLUTTER_LABEL_BASE`.
        tubes: tube sets (wires, sheaths, electrodes, leads); tubes carry no label.
        bone_mm: ``(H, W)`` float32 extra cortical-bone path (calcified plaque), mm, or None.
        iodine_mm: ``(H, W)`` float32 extra path through contrast-filled blood (branch
            vessels), mm, or None.
        families: the families drawn, in drawing order.
    """

    boxes: tuple[xray.Boxes, ...] = ()
    tubes: tuple[xray.Tubes, ...] = ()
    bone_mm: np.ndarray | None = None
    iodine_mm: np.ndarray | None = None
    families: tuple[str, ...] = ()


def _family_rngs(
    rng: np.random.Generator, options: ClutterOptions, names: tuple[str, ...], salt: int
) -> list[tuple[str, np.random.Generator]]:
    """The families that occur this frame, each with its own generator.

    Draws once from ``rng`` unless every probability is 0.
    """
    probs = [options.probability(n) for n in names]
    if not any(p > 0 for p in probs):
        return []
    base = int(rng.integers(0, 2**63 - 1))
    out = []
    for k, (name, p) in enumerate(zip(names, probs, strict=True)):
        if p <= 0:
            continue
        frng = np.random.default_rng([base, salt, k])
        if frng.random() < p:
            out.append((name, frng))
    return out


def draw_scene_clutter(
    view: CArm,
    rng: np.random.Generator,
    options: ClutterOptions,
    keep_out_uv: np.ndarray | None = None,
) -> SceneClutter:
    """Draw the physical clutter of one view (module docstring).

    Args:
        view: the C-arm view (image size, intrinsics, angles).
        rng: random generator (one draw; see the module docstring).
        options: the families' probabilities and sizes.
        keep_out_uv: ``(k, 2)`` pixels (the stent markers) that no object may come within
            ``options.keep_out_mm`` of (projected, at the isocenter's scale).

    Returns:
        The :class:`SceneClutter`; a family that could not be placed clear of the
        keep-out pixels is left out of it.
    """
    geo = ViewGeometry.of(view, keep_out_uv, options.keep_out_mm)
    boxes: list[xray.Boxes] = []
    tubes: list[xray.Tubes] = []
    bone = iodine = None
    drawn: list[str] = []
    slab, count = options.slab_half_depth_mm, options.max_count
    for name, frng in _family_rngs(rng, options, SCENE_FAMILIES, 0):
        new_tubes: list[xray.Tubes] = []
        new_boxes: list[xray.Boxes] = []
        if name == "guidewire":
            new_tubes = devices.guidewires(frng, geo, count, options.guidewire_diameter_mm, slab)
        elif name == "sheath":
            new_tubes = devices.sheaths(frng, geo, count, options.sheath_diameter_mm, slab)
        elif name == "ecg":
            new_tubes = devices.ecg_electrodes(frng, geo, count)
        elif name == "clips":
            new_boxes = devices.surgical_clips(
                frng, geo, count, options.clip_length_mm, slab, CLUTTER_LABEL_BASE
            )
        elif name == "sternal_wires":
            new_tubes = devices.sternal_wires(frng, geo, options.sternal_wire_diameter_mm)
        elif name == "plaque":
            bone = anatomy.plaque_map(frng, geo, options.plaque_size_mm, slab)
        elif name == "vessels":
            iodine = anatomy.vessel_map(frng, geo, count, options.vessel_diameter_mm, slab)
        got_map = (name == "plaque" and bone is not None) or (
            name == "vessels" and iodine is not None
        )
        if new_tubes or new_boxes or got_map:
            drawn.append(name)
        tubes += new_tubes
        boxes += new_boxes
    return SceneClutter(tuple(boxes), tuple(tubes), bone, iodine, tuple(drawn))


def apply_detector_artefacts(
    image: np.ndarray,
    rng: np.random.Generator,
    options: ClutterOptions,
    previous: np.ndarray | None = None,
    *,
    keep_out_uv: np.ndarray | None = None,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Add the detector and display artefacts of one frame (module docstring).

    Args:
        image: ``(H, W)`` uint16 simulator image (brighter = more attenuation, log domain,
            ``options.grey_per_attenuation`` grey levels per unit attenuation).
        rng: random generator (one draw; see the module docstring).
        options: the families' probabilities and ranges.
        previous: ``(H, W)`` uint16 previous frame of the stream, for the lag (None: the
            lag is of a slightly shifted copy of this frame).
        keep_out_uv: ``(k, 2)`` pixels a collimator blade must leave in the open field.

    Returns:
        ``(new uint16 image (H, W), the families applied in order)``; with none applied the
        image is an unchanged copy.
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint16:
        raise ValueError(f"image must be a 2-D uint16 array, got {img.dtype} {img.shape}")
    if previous is not None:
        prev = np.asarray(previous)
        if prev.shape != img.shape or prev.dtype != np.uint16:
            raise ValueError(
                f"previous must be uint16 of shape {img.shape}, got {prev.dtype} {prev.shape}"
            )
    chosen = _family_rngs(rng, options, DETECTOR_FAMILIES, 1)
    if not chosen:
        return img.copy(), ()
    g = float(options.grey_per_attenuation)
    top = int(np.iinfo(np.uint16).max)
    att = img.astype(np.float64) / g
    applied: list[str] = []
    for name, frng in chosen:
        if name == "collimator":
            att = artefacts.collimate(att, frng, keep_out_uv)
        elif name == "vignetting":
            att = artefacts.vignette(att, frng)
        elif name == "grid":
            att = artefacts.grid_lines(att, frng)
        elif name == "lag":
            prev_att = None if previous is None else np.asarray(previous, np.float64) / g
            att = artefacts.lag(att, frng, prev_att, options.lag_fraction)
        elif name == "edge_enhance":
            kernel = (int(options.edge_kernel_px[0]), int(options.edge_kernel_px[1]))
            att = artefacts.edge_enhance(att, frng, kernel, options.edge_gain)
        applied.append(name)
    out = np.clip(np.rint(att * g), 0, top).astype(np.uint16)
    if "dead_pixels" in applied:
        frng = dict(chosen)["dead_pixels"]
        out = artefacts.dead_pixels(out, frng, top)
    return out, tuple(applied)
