"""The reference paper's evaluation protocol (§II-E, §III) on the simulator.

Protocol: each graft (iliac, fenestrated, thoracic) is deployed in several set-ups; each
set-up is seen from the paper's 13 views (primary angle -90..90 deg in 15 deg steps) plus
a few frames with motion. Every frame is solved twice, as in the paper:

- **manual**: the ground-truth marker centres with their ground-truth (segment, type);
- **automatic**: centres with detection-like noise (Gaussian, ``centre_noise_px``; more in
  motion frames), markers closer than ``merge_px`` merged into one detection as an image
  would, commercial distractor markers on the grafts that have them, and automatic
  classification.

With ``centres="detector"`` (``stent-instantiation evaluate --detector onnx|classical``)
the centres come from the marker detector instead: every frame is rendered by the
simulator (real-anatomy background, the dose of ``quanta``, motion frames blurred by
``motion_blur_px``) and detected; "manual" then uses the detections that lie within 1 mm
(at the isocentre) of a ground-truth marker, with that marker's correspondence, and
"automatic" all detections with automatic classification.

With ``false_positives = k`` (``evaluate --false-positives K``) every automatic frame
gets ``k`` false detections (:mod:`stent_instantiation.sim.false_detections`: blobs at
hole rims or the graft's silhouette, at stent-ring crossings, and noise), drawn from a
stream of their own so that the frame's other detections are those of the clean run;
every detection then has a score (synthetic centres: drawn per kind from overlapping
distributions; detected centres: the detector's, and for the false ones quantiles of
the frame's own scores). On a shape-coded design (``Design.shape_coded``) the automatic
mode also gives the classifier per-detection shape probabilities: the detector's shape
head when it has one, else :func:`stent_instantiation.sim.shape_evidence.synthetic_shape_probs`
from each detection's true shape (``shape_evidence=False``: none).

The measures (marker, angle and mesh distances, classification) are
:mod:`stent_instantiation.evaluation.metrics`; the JSON, Markdown and plots that
:func:`run_evaluation` writes are :mod:`stent_instantiation.evaluation.report`.
"""

from __future__ import annotations

import math
import sys
import zlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.evaluation.metrics import (
    FRAME_METRICS,
    MODES,
    FrameResult,
    angle_floor_deg,
    classification_counts,
    confidence_rows,
    frame_metrics,
)
from stent_instantiation.evaluation.report import write_evaluation
from stent_instantiation.geometry.carm import CArm, load_carm, paper_views
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.geometry.mesh import StentGraftMesh, build_mesh
from stent_instantiation.geometry.mesh_distance import MeshDistance
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.pipeline import Instantiation, Instantiator, InstantiatorConfig
from stent_instantiation.pose.radial_scale import RadialScaleConfig
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.progress import progress
from stent_instantiation.sim.detections import (
    SyntheticDetections,
    match_detections,
    synthetic_detections,
)
from stent_instantiation.sim.scene import Scene, SceneOptions, make_scene

#: Where the evaluated marker centres come from.
CENTRE_SOURCES = ("synthetic", "detector")
#: A detection explains a ground-truth marker within this distance (mm at the isocentre).
MATCH_GATE_MM = 1.0


@dataclass(frozen=True)
class EvaluationPreset:
    """Conditions of an evaluation run.

    Attributes:
        name: preset name.
        designs: shipped design names (or paths).
        setups: deployments per design (the paper's set-ups).
        deployment_preset: ``"rigid"``, ``"mild"``, ``"paper"`` or ``"harsh_drift"``
            deformation (:meth:`~stent_instantiation.sim.deployment.DeploymentParams.random`).
        motion_frames: extra frames per set-up with motion (more centre noise).
        centre_noise_px: automatic mode's centre noise (std, px).
        motion_noise_px: centre noise in motion frames (std, px).
        merge_px: detections closer than this merge into one (px).
        distractors: designs whose scenes carry commercial distractor markers.
        mesh_stride: evaluate the mesh distance on every k-th graft vertex.
        seed: random seed.
        centres: ``"synthetic"`` (projected ground truth with the noise above) or
            ``"detector"`` (rendered images through the marker detector).
        detector: ``"onnx"``, ``"weighted"`` or ``"classical"`` (``centres="detector"``).
        quanta: dose of the rendered images (mean quanta per pixel behind the patient).
        motion_blur_px: motion blur length of the motion frames in rendered images (px).
        false_positives: false detections added to every automatic frame.
        shape_evidence: give the classifier shape probabilities on shape-coded designs.
    """

    name: str
    designs: tuple[str, ...] = ("iliac", "fenestrated", "thoracic")
    setups: int = 2
    deployment_preset: str = "paper"
    motion_frames: int = 3
    centre_noise_px: float = 0.5
    motion_noise_px: float = 1.0
    merge_px: float = 1.5
    distractors: tuple[str, ...] = ("fenestrated",)
    mesh_stride: int = 4
    seed: int = 0
    centres: str = "synthetic"
    detector: str = "onnx"
    quanta: float = 400.0
    motion_blur_px: float = 5.0
    false_positives: int = 0
    shape_evidence: bool = True

    def __post_init__(self) -> None:
        if self.centres not in CENTRE_SOURCES:
            raise ValueError(f"centres must be one of {CENTRE_SOURCES}, got {self.centres!r}")
        if not isinstance(self.false_positives, int) or self.false_positives < 0:
            raise ValueError(f"false_positives must be an int >= 0, got {self.false_positives!r}")


PRESETS: dict[str, EvaluationPreset] = {
    "paper": EvaluationPreset("paper"),
    "rigid": EvaluationPreset(
        "rigid",
        deployment_preset="rigid",
        motion_frames=0,
        centre_noise_px=0.0,
        motion_noise_px=0.0,
        merge_px=0.0,
        distractors=(),
        mesh_stride=1,
    ),
    "quick": EvaluationPreset("quick", setups=1, motion_frames=1),
    # The stress preset: the paper's deformation with the isotropic 0.5-1.5 mm marker
    # drift of earlier versions (docs/evaluation.md, "Marker drift").
    "harsh_drift": EvaluationPreset("harsh_drift", deployment_preset="harsh_drift"),
    # Half the paper's deformation and no marker drift: what the method does when the
    # markers sit where the design says (docs/pose.md#radial-scale).
    "mild": EvaluationPreset("mild", deployment_preset="mild", motion_frames=0),
}


class _DetectedCentres:
    """``centres="detector"``: render each frame and run the marker detector on it.

    Args:
        preset: the run's conditions (detector kind, dose, motion blur).
        carm: the C-arm (the 1 mm matching gate in its pixels at the isocentre).
    """

    def __init__(self, preset: EvaluationPreset, carm: CArm) -> None:
        from stent_instantiation.detect import mm_per_px_at_isocenter
        from stent_instantiation.evaluation.detection import make_detector
        from stent_instantiation.sim.background import load_bank

        self.preset = preset
        self.detector = make_detector(preset.detector)
        # Shape-coded designs: the shipped network with the shape classifier after it
        # (its detections carry shape probabilities), made when first needed.
        self._coded_detector: Any = None
        self.bank = load_bank()
        self.gate_px = MATCH_GATE_MM / mm_per_px_at_isocenter(carm)

    def _detector_for(self, design: Design) -> Any:
        """The run's detector; for a shape-coded design and ``onnx``, the ``shapes`` one."""
        if not (getattr(design, "shape_coded", False) and self.preset.detector == "onnx"):
            return self.detector
        if self._coded_detector is None:
            from stent_instantiation.evaluation.detection import make_detector

            self._coded_detector = make_detector("shapes")
        return self._coded_detector

    def detect(
        self, design: Design, scene: Scene, view: CArm, motion: bool, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray | None]:
        """Render one frame and detect its markers.

        Returns:
            ``(uv (N, 2) px, scores (N,), markers_uv (n, m, 2) px, detection time ms,
            shape probabilities (N, K) or None)``; ``markers_uv`` are the projected
            ground-truth marker centres.
        """
        from stent_instantiation.sim.simulator import RenderOptions, Simulator

        opts = RenderOptions(
            quanta_behind_patient=self.preset.quanta,
            background="bank",
            motion_px=self.preset.motion_blur_px if motion else 0.0,
        )
        frame = Simulator(design, view, render_options=opts, bank=self.bank).render(
            scene, view, rng
        )
        det = self._detector_for(design).detect(frame.image, view)
        n, m = scene.deployment.marker_positions.shape[:2]
        ms = float(det.timings_ms.get("total", math.nan))
        shape_probs = getattr(det, "shape_probs", None)
        return det.uv, det.score, frame.marker_uv.reshape(n, m, 2), ms, shape_probs


def evaluate(
    preset: EvaluationPreset,
    carm: CArm,
    log: TextIO | None = sys.stderr,
    config: InstantiatorConfig | None = None,
) -> list[FrameResult]:
    """Run the protocol (module docstring) and return every frame's numbers.

    Args:
        preset: the conditions (designs, set-ups, noise, centre source, seed).
        carm: the C-arm; its views are the paper's 13 (:func:`paper_views`).
        log: the progress bar's stream (None: quiet; no bar off a terminal).
        config: the instantiation options (default: :class:`InstantiatorConfig`'s).

    Returns:
        Per frame, one :class:`FrameResult` per mode (:data:`MODES` order).
    """
    # Scenes and views draw from one stream, centres (noise, rendering) from another: the
    # same seed gives the same deployments whichever source the centres come from.
    scene_rng = np.random.default_rng([preset.seed, 0])
    rng = np.random.default_rng([preset.seed, 1])
    views = paper_views(carm)
    results: list[FrameResult] = []
    designs = [load_design(resolve_design(name)) for name in preset.designs]
    total = sum(preset.setups * (len(views) + preset.motion_frames) for _ in designs)
    detected = _DetectedCentres(preset, carm) if preset.centres == "detector" else None
    bar = progress(desc="evaluate", total=total, file=log, unit="frame")
    for design in designs:
        reference = build_mesh(design)
        solver = Instantiator(design, carm, config, reference_mesh=_solver_mesh(design, reference))
        opts = SceneOptions(
            deployment_preset=preset.deployment_preset,
            distractors=design.name in preset.distractors,
        )
        frame_no = 0
        for setup in range(preset.setups):
            scene = make_scene(design, scene_rng, opts, reference_mesh=reference)
            frames = [(v, False) for v in views]
            for _ in range(preset.motion_frames):
                angle = float(scene_rng.uniform(-45, 45))
                frames.append((carm.with_angles(angle, 0.0), True))
            for view, motion in frames:
                case = _FrameCase(design, scene, view, motion, setup, frame_no, preset.seed)
                results.extend(_solve_frame(case, solver, preset, rng, detected))
                frame_no += 1
                bar.update(1)
    bar.close()
    return results


def _solver_mesh(design: Design, reference: StentGraftMesh) -> StentGraftMesh:
    """The reference mesh the instantiation draws: the design's, with plain markers.

    The shape stage draws every marker as one box of the same vertex count; a
    shape-coded design's markers (unions of boxes) are drawn as plain bars instead.
    The evaluated distances use the graft surface only, which is the same.
    """
    if design.plain_markers:
        return reference
    plain = replace(design, markers=tuple(replace(m, shape="bar") for m in design.markers))
    return build_mesh(plain)


@dataclass(frozen=True)
class _FrameCase:
    """What one evaluated frame shows."""

    design: Design
    scene: Scene
    view: CArm
    motion: bool
    setup: int
    frame_no: int
    seed: int = 0

    def extra_rng(self) -> np.random.Generator:
        """The frame's own stream for false detections and shape evidence."""
        return np.random.default_rng(
            [self.seed, 2, zlib.crc32(self.design.name.encode()), self.frame_no]
        )


#: ``(uv (N, 2), known (N, 2) or None, scores (N,) or None, truth, shape probs or None)``.
_Inputs = tuple[
    np.ndarray, np.ndarray | None, np.ndarray | None, SyntheticDetections, np.ndarray | None
]


def _frame_inputs(
    case: _FrameCase,
    preset: EvaluationPreset,
    rng: np.random.Generator,
    detected: _DetectedCentres | None,
) -> tuple[dict[str, _Inputs], float | None]:
    """Per mode, what to solve and how to judge it.

    Returns:
        ``({mode: (uv (N, 2) px, known (N, 2) or None, scores (N,) or None, ground
        truth)}, detection time ms)``; the time is None for synthetic centres.
    """
    dep, scene, view = case.scene.deployment, case.scene, case.view
    shapes = case.design.marker_shape_ids
    extra = case.extra_rng()
    if detected is not None:
        uv, scores, markers_uv, detect_ms, probs = detected.detect(
            case.design, scene, view, case.motion, rng
        )
        truth = match_detections(uv, markers_uv, detected.gate_px, shapes)
        keep = truth.labels[:, 0] >= 0
        manual = match_detections(uv[keep], markers_uv, detected.gate_px, shapes)
        uv_a, sc_a, truth_a = add_false_positives(
            uv, scores, truth, scene, view, preset.false_positives, extra
        )
        if probs is not None and preset.false_positives:
            probs = None  # the injected blobs have no network output: all synthetic
        probs_a = (
            (probs if probs is not None else synthetic_probs(case.design, truth_a, extra))
            if preset.shape_evidence
            else None
        )
        inputs = {
            "manual": (manual.uv, manual.labels, scores[keep], manual, None),
            "automatic": (uv_a, None, sc_a, truth_a, probs_a),
        }
        return inputs, detect_ms
    manual = synthetic_detections(dep.marker_positions, view, rng, 0.0, merge_px=0.0)
    auto = synthetic_detections(
        dep.marker_positions,
        view,
        rng,
        preset.motion_noise_px if case.motion else preset.centre_noise_px,
        scene.distractor_positions if len(scene.distractor_positions) else None,
        merge_px=preset.merge_px,
        marker_shapes=shapes,
    )
    uv_a, sc_a, truth_a = add_false_positives(
        auto.uv, None, auto, scene, view, preset.false_positives, extra
    )
    probs_a = synthetic_probs(case.design, truth_a, extra) if preset.shape_evidence else None
    inputs = {
        "manual": (manual.uv, manual.labels, None, manual, None),
        "automatic": (uv_a, None, sc_a, truth_a, probs_a),
    }
    return inputs, None


def add_false_positives(
    uv: np.ndarray,
    scores: np.ndarray | None,
    truth: SyntheticDetections,
    scene: Scene,
    view: CArm,
    n: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray | None, SyntheticDetections]:
    """``n`` false detections added to a frame's detections, and every detection scored.

    ``n = 0``: the frame unchanged. Otherwise the false ones
    (:func:`~stent_instantiation.sim.false_detections.false_detections`) are appended
    with ground truth "no marker" and the detections shuffled. Scores: without detector
    scores (synthetic centres), the true markers' are drawn from the ``"marker"``
    distribution, the distractors' from the ``"rim"`` one
    (:func:`~stent_instantiation.sim.false_detections.detection_attributes`); with them,
    a false detection's score is the frame's own score quantile at ``Beta(2, 3)`` (a
    typical false blob scores like the frame's weaker markers).

    Returns:
        ``(uv (N + n, 2), scores (N + n,) or None, truth)``.
    """
    if n <= 0:
        return uv, scores, truth
    from stent_instantiation.sim.false_detections import detection_attributes, false_detections

    fd = false_detections(scene, view, n, rng)
    if scores is None:
        sc = detection_attributes("marker", len(uv), rng).score
        other = truth.labels[:, 0] < 0
        sc[other] = detection_attributes("rim", int(other.sum()), rng).score
        fp_sc = fd.attributes.score
    else:
        sc = np.asarray(scores, float)
        fp_sc = np.quantile(sc, rng.beta(2.0, 3.0, n)) if len(sc) else fd.attributes.score
    all_uv = np.vstack([uv, fd.uv])
    all_sc = np.concatenate([sc, fp_sc])
    perm = rng.permutation(len(all_uv))
    inv = np.argsort(perm)
    gt = np.where(truth.gt >= 0, inv[np.maximum(truth.gt, 0)], -1)
    pad = np.full((n, 2), -1, dtype=np.int64)
    shape_index = truth.shape_index
    if len(shape_index) == len(uv):
        shape_index = np.concatenate([shape_index, np.full(n, -1, dtype=np.int64)])[perm]
    new = SyntheticDetections(
        all_uv[perm],
        gt,
        np.concatenate([truth.merged, np.zeros(n, bool)])[perm],
        np.vstack([truth.labels, pad])[perm],
        shape_index,
    )
    return all_uv[perm], all_sc[perm], new


def synthetic_probs(
    design: Design, truth: SyntheticDetections, rng: np.random.Generator
) -> np.ndarray | None:
    """Shape probabilities of a frame's detections on a shape-coded design, else None.

    From each detection's true shape class (``truth.shape_index``, -1: no stent marker)
    by :func:`stent_instantiation.sim.shape_evidence.synthetic_shape_probs`.
    """
    if not design.shape_coded:
        return None
    from stent_instantiation.sim.shape_evidence import synthetic_shape_probs

    index = truth.shape_index
    if len(index) != len(truth.uv):
        shapes = np.asarray(design.marker_shape_ids, dtype=np.int64)
        index = np.where(truth.labels[:, 0] >= 0, shapes[np.maximum(truth.labels[:, 1], 0)], -1)
    return synthetic_shape_probs(index, rng)


@dataclass(frozen=True)
class _Truth:
    """A frame's ground truth in the view's camera frame (mm), the same for both modes.

    Attributes:
        markers: ``(n, m, 3)`` the true markers.
        R: ``(n, 3, 3)`` the true segment rotations.
        t: ``(n, 3)`` the true segment translations.
        mesh: distance to the true graft surface.
        radial_scale: ``(n,)`` the true radial scales.
        angle_floor_deg: the angular error that marker drift alone costs.
    """

    markers: np.ndarray
    R: np.ndarray
    t: np.ndarray
    mesh: MeshDistance
    radial_scale: np.ndarray
    angle_floor_deg: float


def _frame_truth(case: _FrameCase) -> _Truth:
    """The ground truth of ``case`` in its view's camera frame."""
    R_ci, t_ci = case.view.camera_from_isocenter()
    dep = case.scene.deployment
    markers_cam = dep.marker_positions @ R_ci.T + t_ci
    gt_R, gt_t = dep.in_camera(R_ci, t_ci)
    gt_graft = case.scene.mesh.graft.vertices @ R_ci.T + t_ci
    gt_mesh = MeshDistance(gt_graft, case.scene.mesh.graft.faces)
    gt_scale = np.array([d.radial_scale for d in dep.deformations])
    floor = angle_floor_deg(case.design, dep, gt_R, gt_t, markers_cam)
    return _Truth(markers_cam, gt_R, gt_t, gt_mesh, gt_scale, floor)


def _solve_frame(
    case: _FrameCase,
    solver: Instantiator,
    preset: EvaluationPreset,
    rng: np.random.Generator,
    detected: _DetectedCentres | None,
) -> list[FrameResult]:
    """Solve one frame in both modes and judge each against the ground truth."""
    gt = _frame_truth(case)
    solver.carm = case.view  # the classifier's head prior uses the view's angles
    inputs, detect_ms = _frame_inputs(case, preset, rng, detected)
    out = []
    for mode in MODES:
        uv, known, scores, truth, shape_probs = inputs[mode]
        try:
            extra = {} if shape_probs is None else {"shape_probs": shape_probs}
            result = solver.solve(uv, known=known, scores=scores, **extra)
        except StentInstantiationError:
            result = None
        numbers = _judge(result, truth, gt, preset.mesh_stride, len(case.design.segments))
        if detect_ms is not None:
            numbers["time_ms"]["detect"] = detect_ms
        out.append(
            FrameResult(
                design=case.design.name,
                setup=case.setup,
                frame=case.frame_no,
                view_deg=case.view.primary_angle_deg,
                motion=case.motion,
                mode=mode,
                angular_error_floor_deg=gt.angle_floor_deg,
                instantiated=result is not None,
                **numbers,
            )
        )
    return out


def _judge(
    result: Instantiation | None,
    truth: SyntheticDetections,
    gt: _Truth,
    mesh_stride: int,
    n_segments: int,
) -> dict[str, Any]:
    """The :class:`FrameResult` numbers of one solved mode (None: nothing could be posed).

    Returns the errors (:data:`~.metrics.FRAME_METRICS`), ``segments_correct``,
    ``segments_total``, ``wrong_unflagged``, ``status_counts`` and ``time_ms``.
    """
    if result is not None:
        metrics = frame_metrics(
            result, gt.markers, gt.R, gt.t, gt.mesh, mesh_stride, gt.radial_scale
        )
        correct, total, unflagged, counts = classification_counts(result, truth)
        right_ok, right, p_right = confidence_rows(result, truth)
        times = dict(result.timings_ms)
    else:
        # No segment could be posed: a frame the pipeline reports and skips. Its
        # errors are NaN (left out of the means) and every segment counts as failed.
        metrics = dict.fromkeys(FRAME_METRICS, math.nan)
        n = n_segments
        correct, total, unflagged, times = 0, n, 0, {}
        counts = {s.value: (n if s == SegmentStatus.FAILED else 0) for s in SegmentStatus}
        right_ok, right, p_right = 0, [False] * n, [math.nan] * n
    return {
        **metrics,
        "segments_correct": correct,
        "segments_total": total,
        "wrong_unflagged": unflagged,
        "status_counts": counts,
        "time_ms": times,
        "right_ok": right_ok,
        "segment_right": right,
        "segment_p_right": p_right,
    }


def _preset_for_run(
    preset_name: str,
    seed: int | None,
    setups: int | None,
    detector: str | None,
    false_positives: int = 0,
    designs: tuple[str, ...] | None = None,
) -> EvaluationPreset:
    """The named preset with the command line's overrides.

    Raises:
        ValueError: unknown preset, ``setups < 1``, unknown detector,
            ``false_positives < 0`` or an empty ``designs``.
    """
    if preset_name not in PRESETS:
        raise ValueError(f"unknown preset {preset_name!r}; known: {', '.join(PRESETS)}")
    preset = PRESETS[preset_name]
    changes: dict[str, Any] = {}
    if seed is not None:
        changes["seed"] = seed
    if setups is not None:
        if setups < 1:
            raise ValueError(f"--setups must be >= 1, got {setups}")
        changes["setups"] = setups
    if detector is not None:
        from stent_instantiation.evaluation.detection import DETECTOR_KINDS

        if detector not in DETECTOR_KINDS:
            raise ValueError(f"--detector must be one of {DETECTOR_KINDS}, got {detector!r}")
        changes.update(centres="detector", detector=detector)
    if false_positives:
        changes["false_positives"] = false_positives
    if designs is not None:
        if not designs:
            raise ValueError("designs must name at least one design")
        changes["designs"] = tuple(designs)
        # Designs named "<graft>_coded" keep their graft's distractors.
        changes["distractors"] = tuple(
            d for d in designs if d.removesuffix("_coded") in preset.distractors
        )
    if changes:
        preset = EvaluationPreset(**{**asdict(preset), **changes})
    return preset


def run_evaluation(
    preset_name: str,
    out_dir: str | Path,
    carm_path: str | Path | None = None,
    seed: int | None = None,
    setups: int | None = None,
    log: TextIO | None = sys.stderr,
    detector: str | None = None,
    radial_scale: bool = True,
    false_positives: int = 0,
    designs: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """``stent-instantiation evaluate``: run a preset, write JSON, Markdown and plots.

    Args:
        preset_name: a :data:`PRESETS` name.
        out_dir: the output folder (:func:`~.report.write_evaluation`).
        carm_path: the C-arm file (default: the shipped one).
        seed: overrides the preset's seed.
        setups: overrides the preset's set-ups per design (>= 1).
        log: the progress bar's and the summary table's stream (None: quiet).
        detector: ``"onnx"``, ``"weighted"`` or ``"classical"``: take the centres from
            that detector on rendered frames (module docstring) instead of the
            synthetic centres.
        radial_scale: False: rigid segment poses (design radius), for comparison.
        false_positives: false detections added to every automatic frame.
        designs: designs instead of the preset's (names or paths).

    Returns:
        The ``evaluation.json`` document.

    Raises:
        ValueError: unknown preset or detector, or ``setups < 1``.
    """
    preset = _preset_for_run(preset_name, seed, setups, detector, false_positives, designs)
    carm = load_carm(carm_path or resolve_carm(DEFAULT_CARM))
    config = InstantiatorConfig(radial_scale=RadialScaleConfig(enabled=radial_scale))
    results = evaluate(preset, carm, log=log, config=config)
    doc, table = write_evaluation(out_dir, preset, radial_scale, carm, results)
    if log is not None:
        print(table, file=log)
    return doc
