"""One fluoroscopy frame: :func:`render` and what it returns (:class:`RenderResult`).

The stages, each timed in ``RenderResult.timings_ms``: ``background`` (the patient's
transmission per energy, :func:`_background_transmission`), ``windows``, ``chords`` and
``transmission`` (the objects, :mod:`.objects`), ``scatter``, ``noise``, ``blur`` and
``log_quantise`` (:mod:`.detector`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from stent_instantiation.geometry.carm import CArm
from stent_instantiation.sim.materials import get_material, mu_per_mm
from stent_instantiation.sim.xray.detector import (
    _detect,
    _flat_field_quanta,
    _primary_and_scatter,
)
from stent_instantiation.sim.xray.objects import _render_objects
from stent_instantiation.sim.xray.params import XrayParams
from stent_instantiation.sim.xray.primitives import BackgroundLike, Balls, Boxes, Tubes, _Error
from stent_instantiation.sim.xray.sampling import _shift_mean
from stent_instantiation.stopwatch import Stopwatch


@dataclass(frozen=True, eq=False)
class RenderResult:
    """One rendered frame; all arrays ``(H, W)`` in pixel ``(row v, column u)`` order.

    Attributes:
        image: uint16 stored image, ``round(clip(A · log_scale, 0, 2^bits − 1))`` of the
            (noisy, if an rng was given) attenuation ``A = −ln(max(I, min_quanta) / n0)``;
            brighter = more attenuation.
        attenuation: float64 noise-free attenuation ``−ln(I / n0)`` after scatter and
            detector blur.
        label_mask: int32; at each pixel the label of the marker (box, ball or labelled
            tube piece) with the largest pixel-averaged chord, where that chord is > 0
            (any supersample ray hits); 0 elsewhere. Under motion: at the
            exposure-midpoint position.
        marker_chord_mm: float32 pixel-averaged chord (mm) of that marker (0 elsewhere).
        primary: float32 expected primary quanta (before noise and blur).
        scatter: float32 expected scatter quanta.
        counts: float32 detected quanta with quantum noise, before the detector blur
            (``None`` without rng).
        path_mm: per material, float32 pixel-averaged path length (mm) through the
            objects of that material (averaged over the exposure under motion).
        n0: flat-field quanta per pixel used (``photons_per_pixel`` or the AEC value).
        log_scale: grey levels per unit attenuation used for ``image``.
        timings_ms: wall time of each stage, ms.
    """

    image: np.ndarray
    attenuation: np.ndarray
    label_mask: np.ndarray
    marker_chord_mm: np.ndarray
    primary: np.ndarray
    scatter: np.ndarray
    counts: np.ndarray | None
    path_mm: Mapping[str, np.ndarray]
    n0: float
    log_scale: float
    timings_ms: Mapping[str, float]


def _map(value: Any, shape: tuple[int, int], name: str) -> np.ndarray:
    """The checked float32 path length map ``(H, W)`` mm of ``value`` (a view if it is one)."""
    a = np.asarray(value)
    if a.shape != shape:
        raise _Error(f"{name} must have shape {shape} (height, width), got {a.shape}")
    a = a.astype(np.float32, copy=False)
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise _Error(f"{name} must be finite and >= 0 (mm)")
    return a


def _background_transmission(
    shape: tuple[int, int],
    energies: np.ndarray,
    background: BackgroundLike | None,
    iodine_mm: np.ndarray | None,
    params: XrayParams,
    shifts: np.ndarray | None,
) -> list[np.ndarray | None]:
    """Per energy, the ``(H, W)`` float32 transmission of the background and iodine.

    Averaged over the motion shifts that apply to it; ``None`` = 1 everywhere.
    """
    exps: list[np.ndarray | None] = [None] * energies.size
    if background is not None:
        water = _map(background.water_mm, shape, "background.water_mm")
        bone = _map(background.bone_mm, shape, "background.bone_mm")
        mu_w = mu_per_mm("water", energies)
        mu_b = mu_per_mm("bone_cortical", energies)
        for i in range(energies.size):
            exps[i] = water * np.float32(mu_w[i]) + bone * np.float32(mu_b[i])
    iod = None
    mu_i = np.zeros(energies.size)
    if iodine_mm is not None:
        iod = _map(iodine_mm, shape, "iodine_mm")
        # (μ/ρ) cm²/g × c mg/cm³ × 1e-3 g/mg / 10 mm/cm = 1/mm
        mu_i = get_material("iodine").mass_attenuation_cm2_g(energies)
        mu_i = mu_i * params.iodine_mg_per_ml * 1e-4
    move_bg = shifts is not None and params.motion_includes_background
    trans: list[np.ndarray | None] = []
    for i in range(energies.size):
        x = exps[i]
        if iod is not None and (shifts is None or move_bg):
            x = iod * np.float32(mu_i[i]) if x is None else x + iod * np.float32(mu_i[i])
        tr = None if x is None else np.exp(-x)
        if move_bg and tr is not None:
            assert shifts is not None
            tr = _shift_mean(tr, shifts)
        if shifts is not None and iod is not None and not move_bg:
            ti = _shift_mean(np.exp(-iod * np.float32(mu_i[i])), shifts)
            tr = ti if tr is None else tr * ti
        trans.append(tr)
    return trans


def _motion_shifts(motion_shifts_px: np.ndarray | None) -> np.ndarray | None:
    """The checked ``(S, 2)`` float shifts (px), or None without motion."""
    if motion_shifts_px is None:
        return None
    shifts = np.asarray(motion_shifts_px, dtype=float).reshape(-1, 2)
    if shifts.shape[0] == 0 or not np.all(np.isfinite(shifts)):
        raise _Error("motion_shifts_px must be a non-empty finite (S, 2) array")
    return shifts


def _check_objects(
    boxes: Sequence[Boxes], tubes: Sequence[Tubes], balls: Sequence[Balls] = ()
) -> None:
    """Raise unless ``boxes``, ``tubes`` and ``balls`` hold only their own class."""
    for b in boxes:
        if not isinstance(b, Boxes):
            raise _Error(f"boxes must hold Boxes, got {type(b).__name__}")
    for t in tubes:
        if not isinstance(t, Tubes):
            raise _Error(f"tubes must hold Tubes, got {type(t).__name__}")
    for s in balls:
        if not isinstance(s, Balls):
            raise _Error(f"balls must hold Balls, got {type(s).__name__}")


def _relative_primary(
    trans: list[np.ndarray | None], shape: tuple[int, int], weights: np.ndarray
) -> np.ndarray:
    """``(H, W)`` float32 ``p_rel = Σ_E w_E B_E`` (1 where no background)."""
    if all(t is None for t in trans):
        return np.ones(shape, np.float32)
    p_rel = np.zeros(shape, np.float32)
    for i, tr in enumerate(trans):
        p_rel += weights[i] * (np.float32(1.0) if tr is None else tr)
    return p_rel


def render(
    carm: CArm,
    *,
    boxes: Sequence[Boxes] = (),
    tubes: Sequence[Tubes] = (),
    background: BackgroundLike | None = None,
    iodine_mm: np.ndarray | None = None,
    params: XrayParams | None = None,
    rng: np.random.Generator | None = None,
    motion_shifts_px: np.ndarray | None = None,
    balls: Sequence[Balls] = (),
) -> RenderResult:
    """Render one fluoroscopy frame (the model: :mod:`stent_instantiation.sim.xray`).

    Args:
        carm: the C-arm (image size, intrinsics); objects are in its X-ray source frame.
        boxes: box sets (markers), X-ray source frame, mm.
        tubes: tube sets (stent wires, catheters; labelled tubes: cylindrical markers),
            X-ray source frame, mm.
        background: object with ``water_mm`` and ``bone_mm`` ``(H, W)`` path length maps
            (mm); ``None`` = air (and then no scatter).
        iodine_mm: ``(H, W)`` path length (mm) through contrast-filled blood at
            ``params.iodine_mg_per_ml`` (the blood itself belongs in ``water_mm``).
        params: acquisition parameters (default :class:`XrayParams`).
        rng: random generator for the quantum and electronic noise; ``None`` = the
            noise-free expectation.
        motion_shifts_px: ``(S, 2)`` image-plane displacements ``(du, dv)`` (px) of the
            scene at ``S`` equally long sub-exposures; the primary transmission is their
            average (:func:`motion_shifts_from_velocity` makes them from a velocity).
            The objects and the iodine map move, the background too unless
            ``params.motion_includes_background`` is off. In object pixels the
            background's shift-average multiplies the objects' shift-average (exact for a
            background that is smooth over the motion range). The label mask is at the
            exposure midpoint (the middle shift, or the mean of the two middle ones).
        balls: ball sets (spherical markers), X-ray source frame, mm; traced and
            labelled like the boxes.

    Returns:
        The :class:`RenderResult`.
    """
    watch = Stopwatch()
    params = XrayParams() if params is None else params
    H, W = carm.height, carm.width
    energies = params.spectrum.energies_kev
    weights = params.spectrum.weights.astype(np.float32)
    shifts = _motion_shifts(motion_shifts_px)
    _check_objects(boxes, tubes, balls)

    # Relative primary transmission p_rel = Σ_E w_E B_E <T_objects,E>.
    trans = _background_transmission((H, W), energies, background, iodine_mm, params, shifts)
    p_rel = _relative_primary(trans, (H, W), weights)
    watch.lap("background")
    obj = _render_objects(carm, boxes, tubes, params, shifts, trans, p_rel, watch, balls)

    # Dose (fixed N0 or automatic exposure control) and scatter.
    n0 = _flat_field_quanta(p_rel, params)
    primary, scatter, expected = _primary_and_scatter(p_rel, n0, background is not None, params)
    watch.lap("scatter")

    # Quantum noise, detector blur, electronic noise, log, quantisation.
    image, attenuation, counts = _detect(expected, n0, params, rng, watch)
    return RenderResult(
        image=image,
        attenuation=attenuation,
        label_mask=obj.label_mask,
        marker_chord_mm=obj.marker_chord_mm,
        primary=primary,
        scatter=scatter,
        counts=counts,
        path_mm=obj.path_mm,
        n0=n0,
        log_scale=params.scale,
        timings_ms=dict(watch.ms),
    )
