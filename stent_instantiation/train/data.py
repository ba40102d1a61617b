"""Training data for the marker network: simulated frames, a per-epoch cache, augmentation.

Frames come from :class:`stent_instantiation.sim.simulator.Simulator` with conditions
drawn per frame (:class:`FrameConditions`): one of the three shipped experimental grafts
(uniformly), C-arm primary angle U(-90°, 90°) and secondary U(-25°, 25°), a "paper" or
"mild" deployment, a dose of 150-800 quanta per pixel behind the patient (log-uniform),
distractor markers on half of the scenes (they exist where the graft has holes: the
fenestrated graft, so on half of its frames), motion blur on 15 % of the frames,
real-anatomy ("bank") or procedural backgrounds, contrast-filled aorta and a delivery
catheter sometimes.

Rendering costs ~30-130 ms a frame, so each epoch renders ``frames_per_epoch`` new frames
once (:class:`FrameCache`, seeded by ``[TRAIN_SEED_TAG, seed, epoch]``) and every batch
draws crops from that cache with the paper's augmentation: rotation in 15° steps and
horizontal / vertical flips. Right-angle rotations and flips are exact; the other 15°
steps resample the image bilinearly and the labels by nearest neighbour, which blurs the
noise and bends the label convention slightly, so they are drawn for a fraction
``p_oblique`` of the crops only.

Targets per crop:

- ``target (C, C)`` uint8: 1 stent-marker pixel (label mask 1..999), 0 anything else;
  distractor pixels are background (the network must learn to reject them);
  ``is_distractor`` marks them for analysis;
- ``density (C, C)`` float32: markers per pixel, a unit-mass Gaussian (σ =
  ``DENSITY_SIGMA_PX``) at every stent marker's exact projected centre, rendered from the
  transformed centres (exact under every augmentation). Summed over a marker component
  it counts the markers in it (:func:`stent_instantiation.detect.extract_markers`).

- ``shapes (C, C)`` uint8, for the shapes network (``train_unet --shapes``): ``1 + k`` on
  the pixels of a stent marker whose shape class is ``k``
  (:data:`~stent_instantiation.geometry.marker_shapes.MARKER_SHAPES`), 0 elsewhere
  (distractor pixels included); it follows the labels through every augmentation.

The network input is computed on the full frame with
:func:`stent_instantiation.detect.normalize_image` and
:func:`stent_instantiation.detect.network_input` before cropping, exactly as at
inference.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, TextIO

import cv2
import numpy as np

from stent_instantiation.detect import network_input, normalize_image
from stent_instantiation.geometry.carm import CArm, load_carm
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.io.onnx_model import model_metadata
from stent_instantiation.io.resources import (
    DEFAULT_CARM,
    DEFAULT_MODEL_PATH,
    resolve_carm,
    resolve_design,
)
from stent_instantiation.progress import progress
from stent_instantiation.sim.anatomy_texture import TextureOptions
from stent_instantiation.sim.background import BackgroundBank, load_bank
from stent_instantiation.sim.clutter import ClutterOptions
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import (
    DISTRACTOR_LABEL_BASE,
    Frame,
    RenderOptions,
    Simulator,
)

#: Seed-sequence tags of the training and validation streams (the held-out test set of
#: :mod:`stent_instantiation.evaluation.detection` uses another).
TRAIN_SEED_TAG = 7_001
VAL_SEED_TAG = 7_002
#: Standard deviation of the density target's Gaussian, px.
DENSITY_SIGMA_PX = 1.0
#: The grafts trained on.
TRAIN_GRAFTS = ("iliac", "fenestrated", "thoracic")
#: The shape-coded grafts the shapes network is trained on.
CODED_GRAFTS = ("iliac_coded", "fenestrated_coded", "thoracic_coded")


@dataclass(frozen=True)
class FrameConditions:
    """How training frames are drawn (probabilities per frame; ranges inclusive).

    Attributes:
        grafts: design names.
        graft_weights: their probabilities (None: uniform).
        primary_deg: primary (LAO/RAO) angle range, degrees.
        secondary_deg: secondary (CRAN/CAUD) angle range, degrees.
        presets: deployment presets, drawn uniformly. The default draws the isotropic
            0.5-1.5 mm marker drift (``"harsh_drift"``): what every shipped model was
            trained with (it was the ``"paper"`` preset before the drift was calibrated,
            docs/evaluation.md "Marker drift"), and for a detector a wider variety of
            marker placements than the calibrated preset.
        quanta: dose range (quanta per pixel behind the patient), drawn log-uniformly.
        p_distractors: scenes with distractor markers (they exist where the graft has
            holes: the fenestrated graft).
        p_motion: frames with motion blur of ``motion_px`` (uniform) length.
        motion_px: motion blur length range, px.
        p_procedural: procedural instead of real-anatomy background.
        p_contrast: contrast-filled aorta.
        p_catheter: a delivery catheter in the scene.
        p_texture: frames whose background gets random vessels, dots and mottle
            (:func:`~stent_instantiation.sim.anatomy_texture.add_anatomy_texture`).
        p_window: frames whose background contrast is scaled by a factor drawn in
            ``window_gain`` (:func:`~stent_instantiation.sim.anatomy_texture.vary_window`).
        window_gain: that factor's range (log-uniform).
        p_clutter: frames with the clutter families of
            :meth:`~stent_instantiation.sim.clutter.ClutterOptions.training` (devices,
            plaque, branch vessels, detector and display artefacts).
        p_marker_form: frames whose stent markers are drawn as one of ``marker_forms``
            (spheres, cylinders: other manufacturers' markers) of a diameter drawn in
            ``marker_diameter_mm`` instead of the design's shapes.
        drift_calibrated: ``"paper"`` in ``presets`` means the calibrated drift (always
            true for conditions made by this version; model metadata written before the
            calibration lacks the key, and :func:`conditions_from_metadata` reads its
            ``"paper"`` as ``"harsh_drift"``).
    """

    grafts: tuple[str, ...] = TRAIN_GRAFTS
    graft_weights: tuple[float, ...] | None = None
    primary_deg: tuple[float, float] = (-90.0, 90.0)
    secondary_deg: tuple[float, float] = (-25.0, 25.0)
    presets: tuple[str, ...] = ("harsh_drift", "mild")
    quanta: tuple[float, float] = (150.0, 800.0)
    p_distractors: float = 0.5
    p_motion: float = 0.15
    motion_px: tuple[float, float] = (1.0, 6.0)
    p_procedural: float = 0.35
    p_contrast: float = 0.2
    p_catheter: float = 0.3
    drift_calibrated: bool = True
    p_texture: float = 0.0
    p_window: float = 0.0
    window_gain: tuple[float, float] = (0.5, 2.5)
    p_clutter: float = 0.0
    p_marker_form: float = 0.0
    marker_forms: tuple[str, ...] = ("sphere", "cylinder")
    marker_diameter_mm: tuple[float, float] = (0.8, 3.0)


#: The families added for real anatomy, and the value that switches each off.
_FAMILY_SWITCHES = ("p_texture", "p_window", "p_clutter", "p_marker_form")
_FAMILY_FIELDS = {
    "p_texture": ("p_texture",),
    "p_window": ("p_window", "window_gain"),
    "p_clutter": ("p_clutter",),
    "p_marker_form": ("p_marker_form", "marker_forms", "marker_diameter_mm"),
}


def conditions_metadata(c: FrameConditions) -> dict[str, Any]:
    """``asdict(c)`` without the fields of the families that are off.

    A recipe without the real-anatomy families writes the same metadata as before they
    existed, so its model files stay reproducible byte for byte;
    :func:`conditions_from_metadata` restores the defaults.
    """
    out = asdict(c)
    for switch, names in _FAMILY_FIELDS.items():
        if getattr(c, switch) == 0.0:
            for name in names:
                out.pop(name)
    return out


def conditions_from_metadata(fields: dict[str, Any]) -> FrameConditions:
    """:class:`FrameConditions` from a model's ``conditions`` metadata (decoded JSON).

    Lists become tuples. Metadata written before the marker drift was calibrated has no
    ``drift_calibrated`` key; its ``"paper"`` preset drew what is now ``"harsh_drift"``.
    """
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    if "drift_calibrated" not in values:
        presets = values.get("presets", FrameConditions.presets)
        values["presets"] = tuple("harsh_drift" if p == "paper" else p for p in presets)
    values["drift_calibrated"] = True
    return FrameConditions(**values)


def network_conditions(network_path: Any = DEFAULT_MODEL_PATH) -> FrameConditions:
    """The conditions a network was trained under (its ``conditions`` metadata).

    :class:`FrameConditions`' defaults for a model without that metadata. The second-stage
    models trained on a network's detections start from these.
    """
    meta = model_metadata(network_path)
    return (
        conditions_from_metadata(meta["conditions"]) if "conditions" in meta else FrameConditions()
    )


@dataclass
class SampleFrame:
    """One training frame, ready to crop.

    Attributes:
        image: ``(H, W)`` float32 normalised image.
        inputs: ``(H, W, C)`` float32 network input (channels last, for warping):
            :func:`stent_instantiation.detect.network_input` of ``image``.
        labels: ``(H, W)`` uint8: 0 background, 1 stent marker, 2 distractor.
        marker_uv: ``(N, 2)`` exact stent-marker centres, px.
        design: graft name.
        shapes: ``(H, W)`` uint8: ``1 + shape class`` on stent-marker pixels, 0 elsewhere.
        marker_shape: ``(N,)`` shape class of each stent marker (in ``marker_uv`` order).
    """

    image: np.ndarray
    inputs: np.ndarray
    labels: np.ndarray
    marker_uv: np.ndarray
    design: str
    shapes: np.ndarray | None = None
    marker_shape: np.ndarray | None = None


class FrameSource:
    """Draws simulated frames under :class:`FrameConditions` (simulators built once).

    Args:
        conditions: what to draw.
        input_channels: channels of the network input (1 or 2).
        carm: the C-arm (default: the shipped flat panel, 512 x 512).
        bank: the background bank (default: the shipped one).
        contrast_noise: the contrast channel's noise level
            (:data:`~stent_instantiation.detect.preprocessing.CONTRAST_NOISE_MODES`).
    """

    def __init__(
        self,
        conditions: FrameConditions | None = None,
        input_channels: int = 2,
        carm: CArm | None = None,
        bank: BackgroundBank | None = None,
        contrast_noise: str = "mad",
    ) -> None:
        self.conditions = conditions or FrameConditions()
        self.contrast_noise = contrast_noise
        self.input_channels = input_channels
        self.carm = carm or load_carm(resolve_carm(DEFAULT_CARM))
        self.bank = bank or load_bank()
        self.designs: dict[str, Design] = {
            g: load_design(resolve_design(g)) for g in self.conditions.grafts
        }
        self._sims: dict[str, Simulator] = {}

    def _simulator(self, graft: str) -> Simulator:
        if graft not in self._sims:
            self._sims[graft] = Simulator(self.designs[graft], self.carm, bank=self.bank)
        return self._sims[graft]

    def draw(self, rng: np.random.Generator) -> SampleFrame:
        """One frame with freshly drawn conditions."""
        frame, graft = self.draw_frame(rng)
        lm = frame.label_mask
        labels = np.zeros(lm.shape, dtype=np.uint8)
        labels[(lm > 0) & (lm < DISTRACTOR_LABEL_BASE)] = 1
        labels[lm >= DISTRACTOR_LABEL_BASE] = 2
        image = normalize_image(frame.image)
        inputs = np.ascontiguousarray(
            network_input(image, self.input_channels, noise=self.contrast_noise)[0].transpose(
                1, 2, 0
            )
        )
        shapes, marker_shape = marker_shape_maps(self.designs[graft], lm, frame.marker_type)
        return SampleFrame(
            image, inputs, labels, frame.marker_uv.copy(), graft, shapes, marker_shape
        )

    def draw_frame(self, rng: np.random.Generator) -> tuple[Frame, str]:
        """One simulated frame with freshly drawn conditions, and its graft's name."""
        c = self.conditions
        if c.graft_weights is None:
            graft = c.grafts[int(rng.integers(len(c.grafts)))]
        else:
            p = np.asarray(c.graft_weights, dtype=float)
            graft = c.grafts[int(rng.choice(len(c.grafts), p=p / p.sum()))]
        sim = self._simulator(graft)
        sim.scene_options = SceneOptions(
            deployment_preset=c.presets[int(rng.integers(len(c.presets)))],
            distractors=bool(rng.random() < c.p_distractors),
            catheter=bool(rng.random() < c.p_catheter),
        )
        motion = float(rng.uniform(*c.motion_px)) if rng.random() < c.p_motion else 0.0
        sim.render_options = RenderOptions(
            quanta_behind_patient=float(math.exp(rng.uniform(*np.log(c.quanta)))),
            background="procedural" if rng.random() < c.p_procedural else "bank",
            motion_px=motion,
            contrast=bool(rng.random() < c.p_contrast),
            # drawn only when enabled: the shipped models' random streams stay as they were
            texture=TextureOptions() if _chance(rng, c.p_texture) else None,
            window_gain=c.window_gain if _chance(rng, c.p_window) else None,
            clutter=ClutterOptions.training() if _chance(rng, c.p_clutter) else None,
            **_marker_form(rng, c),
        )
        view = self.carm.with_angles(
            float(rng.uniform(*c.primary_deg)), float(rng.uniform(*c.secondary_deg))
        )
        scene = sim.scene(rng)
        return sim.render(scene, view, rng), graft


def _marker_form(rng: np.random.Generator, c: FrameConditions) -> dict[str, Any]:
    """The ``RenderOptions`` marker form of one frame (``{}``: the design's)."""
    if not _chance(rng, c.p_marker_form):
        return {}
    form = c.marker_forms[int(rng.integers(len(c.marker_forms)))]
    diameter = float(rng.uniform(*c.marker_diameter_mm))
    return {
        "marker_form": form,
        "marker_diameter_mm": diameter,
        "marker_length_mm": float(rng.uniform(1.0, 3.0)) * max(diameter, 1.0),
    }


def _chance(rng: np.random.Generator, p: float) -> bool:
    """True with probability ``p``; draws from ``rng`` only when ``p > 0``."""
    return p > 0.0 and bool(rng.random() < p)


def marker_shape_maps(
    design: Design, label_mask: np.ndarray, marker_type: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The shape targets of a frame of ``design``.

    Args:
        design: the frame's design.
        label_mask: ``(H, W)`` simulator labels (``1 + segment * n_types + type``).
        marker_type: ``(N,)`` type of each stent marker of the frame.

    Returns:
        ``shapes (H, W)`` uint8 (``1 + shape class`` on stent-marker pixels, else 0) and
        ``marker_shape (N,)`` int64, the shape class of each marker.
    """
    ids = np.asarray(design.marker_shape_ids, dtype=np.int64)
    lut = np.zeros(DISTRACTOR_LABEL_BASE, dtype=np.uint8)
    n_types = len(ids)
    lut[1:] = 1 + ids[(np.arange(1, DISTRACTOR_LABEL_BASE) - 1) % n_types]
    lm = np.asarray(label_mask)
    shapes = np.where(lm < DISTRACTOR_LABEL_BASE, lut[np.minimum(lm, DISTRACTOR_LABEL_BASE - 1)], 0)
    return shapes.astype(np.uint8), ids[np.asarray(marker_type, dtype=np.int64)]


def render_frames(
    source: FrameSource,
    rng: np.random.Generator,
    n: int,
    log: TextIO | None = sys.stderr,
    label: str = "render",
) -> list[SampleFrame]:
    """``n`` frames from ``source`` with a progress bar on ``log`` (None: quiet)."""
    return [source.draw(rng) for _ in progress(range(n), desc=label, file=log, unit="frame")]


def density_map(
    uv: np.ndarray, shape: tuple[int, int], sigma_px: float = DENSITY_SIGMA_PX
) -> np.ndarray:
    """``(H, W)`` float32: a unit-mass Gaussian at each ``uv (N, 2)`` centre (px)."""
    h, w = shape
    out = np.zeros((h, w), dtype=np.float32)
    r = math.ceil(4 * sigma_px)
    norm = 1.0 / (2.0 * math.pi * sigma_px**2)
    for u, v in np.asarray(uv, dtype=float).reshape(-1, 2):
        c0, r0 = math.floor(u) - r, math.floor(v) - r
        c1, r1 = c0 + 2 * r + 2, r0 + 2 * r + 2
        if c1 <= 0 or r1 <= 0 or c0 >= w or r0 >= h:
            continue
        cc = np.arange(max(c0, 0), min(c1, w))
        rr = np.arange(max(r0, 0), min(r1, h))
        gu = np.exp(-((cc - u) ** 2) / (2 * sigma_px**2))
        gv = np.exp(-((rr - v) ** 2) / (2 * sigma_px**2))
        out[rr[0] : rr[-1] + 1, cc[0] : cc[-1] + 1] += (norm * gv[:, None] * gu[None, :]).astype(
            np.float32
        )
    return out


@dataclass(frozen=True)
class AugmentOptions:
    """Crop sampling and augmentation.

    Attributes:
        crop_px: crop side (multiple of the network stride).
        p_near_marker: crops centred near a random stent marker (else anywhere).
        near_jitter_px: the crop centre is within this of that marker (uniform; None:
            0.4 x ``crop_px``, so the marker stays inside the crop).
        p_oblique: crops rotated by a 15° step that is not a right angle.
        flips: random horizontal and vertical flips.
    """

    crop_px: int = 192
    p_near_marker: float = 0.85
    near_jitter_px: float | None = None
    p_oblique: float = 0.25
    flips: bool = True


def sample_crop(
    frame: SampleFrame, rng: np.random.Generator, opts: AugmentOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One augmented crop of side ``S`` (``opts.crop_px``) of ``frame``.

    Returns:
        ``(inputs (K, S, S) float32, labels (S, S) uint8 (0/1/2), density (S, S)
        float32)``: the network input, the labels and the density target.
    """
    inputs, labels, density, _ = sample_crop_with_shapes(frame, rng, opts)
    return inputs, labels, density


def sample_crop_with_shapes(
    frame: SampleFrame, rng: np.random.Generator, opts: AugmentOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`sample_crop` and the crop's shape target ``(S, S)`` uint8 (zeros without one).

    Draws the same random numbers as :func:`sample_crop`, so both give the same crops.
    """
    h, w = frame.image.shape
    c = opts.crop_px
    if len(frame.marker_uv) and rng.random() < opts.p_near_marker:
        jitter = 0.4 * c if opts.near_jitter_px is None else opts.near_jitter_px
        centre = frame.marker_uv[int(rng.integers(len(frame.marker_uv)))] + rng.uniform(
            -jitter, jitter, size=2
        )
    else:
        centre = rng.uniform([0, 0], [w - 1, h - 1])
    if rng.random() < opts.p_oblique:
        k = int(rng.choice([j for j in range(24) if j % 6]))
        angle = math.radians(15.0 * k)
        cos, sin = math.cos(angle), math.sin(angle)
    else:
        k = int(rng.integers(4))
        cos, sin = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[k]
    rot = np.array([[cos, -sin], [sin, cos]])
    if opts.flips:
        rot = rot @ np.diag([rng.choice([-1.0, 1.0]), rng.choice([-1.0, 1.0])])
    # Source pixel = rot @ (dst - c_dst) + centre, with pixel centres at integers.
    c_dst = np.array([(c - 1) / 2.0, (c - 1) / 2.0])
    centre = np.round(centre - c_dst) + c_dst  # right-angle maps stay on the pixel grid
    M = np.hstack([rot, (centre - rot @ c_dst)[:, None]])
    flags = cv2.WARP_INVERSE_MAP
    image = cv2.warpAffine(
        frame.inputs, M, (c, c), flags=flags | cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101
    )
    labels = cv2.warpAffine(
        frame.labels, M, (c, c), flags=flags | cv2.INTER_NEAREST, borderMode=cv2.BORDER_REFLECT_101
    )
    if frame.shapes is not None:
        shapes = cv2.warpAffine(
            frame.shapes,
            M,
            (c, c),
            flags=flags | cv2.INTER_NEAREST,
            borderMode=cv2.BORDER_REFLECT_101,
        )
    else:
        shapes = np.zeros((c, c), dtype=np.uint8)
    # Marker centres into the crop: dst = rot^T (src - centre) + c_dst.
    uv = (frame.marker_uv - centre) @ rot + c_dst
    near = np.all((uv > -5) & (uv < c + 4), axis=1)
    if image.ndim == 2:
        image = image[:, :, None]
    inputs = np.ascontiguousarray(image.transpose(2, 0, 1))
    return inputs, labels, density_map(uv[near], (c, c)), shapes


class FrameCache:
    """One epoch's rendered frames and a batch sampler over them.

    Args:
        frames: the epoch's frames.
        augment: crop and augmentation options.
    """

    def __init__(self, frames: Sequence[SampleFrame], augment: AugmentOptions) -> None:
        if not frames:
            raise ValueError("FrameCache needs at least one frame")
        self.frames = list(frames)
        self.augment = augment

    def batch(
        self, rng: np.random.Generator, size: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``inputs (B, K, S, S)`` float32, ``labels (B, S, S)`` uint8, ``density (B, S, S)``."""
        imgs, labs, dens = [], [], []
        for _ in range(size):
            f = self.frames[int(rng.integers(len(self.frames)))]
            i, lab, d = sample_crop(f, rng, self.augment)
            imgs.append(i)
            labs.append(lab)
            dens.append(d)
        return np.stack(imgs), np.stack(labs), np.stack(dens)

    def batch_with_shapes(
        self, rng: np.random.Generator, size: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`batch` (the same crops for the same ``rng``) and ``shapes (B, S, S)`` uint8."""
        imgs, labs, dens, shps = [], [], [], []
        for _ in range(size):
            f = self.frames[int(rng.integers(len(self.frames)))]
            i, lab, d, sh = sample_crop_with_shapes(f, rng, self.augment)
            imgs.append(i)
            labs.append(lab)
            dens.append(d)
            shps.append(sh)
        return np.stack(imgs), np.stack(labs), np.stack(dens), np.stack(shps)
