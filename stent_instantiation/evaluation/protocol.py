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

Metrics, as the paper defines them:

- **marker distance**: mean 3D distance (mm) between instantiated and ground-truth
  markers, raw and after aligning the two sets' centres (the paper's correction of the
  position displacement, §III);
- **angular error**: mean unsigned difference (deg) of each marker's angle theta around
  its segment's axis (in the ground-truth segment frame), instantiated (centres aligned)
  vs ground truth;
- **mesh distance**: mean unsigned distance (mm) from the instantiated graft's vertices
  to the ground-truth graft surface (cloud-to-mesh, as CloudCompare), raw and with
  centres aligned;
- **classification**: share of segments whose every marker was assigned the right
  (segment, type), and whether every wrong segment was flagged ambiguous/failed;
- per-segment status counts and time per stage.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import CArm, load_carm, paper_views
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.geometry.mesh import build_mesh
from stent_instantiation.geometry.mesh_distance import MeshDistance
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.pipeline import Instantiation, Instantiator, InstantiatorConfig
from stent_instantiation.pose.radial_scale import RadialScaleConfig
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import (
    SyntheticDetections,
    match_detections,
    segments_correct,
    synthetic_detections,
)
from stent_instantiation.sim.scene import Scene, SceneOptions, make_scene

MODES = ("manual", "automatic")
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
        deployment_preset: ``"rigid"``, ``"mild"`` or ``"paper"`` deformation.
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

    def __post_init__(self) -> None:
        if self.centres not in CENTRE_SOURCES:
            raise ValueError(f"centres must be one of {CENTRE_SOURCES}, got {self.centres!r}")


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
    # Half the paper's deformation and no marker drift: what the method does when the
    # markers sit where the design says (docs/pose.md#radial-scale).
    "mild": EvaluationPreset("mild", deployment_preset="mild", motion_frames=0),
}


@dataclass
class FrameResult:
    """Every number of one solved frame."""

    design: str
    setup: int
    frame: int
    view_deg: float
    motion: bool
    mode: str
    marker_error_mm: float
    marker_error_aligned_mm: float
    angular_error_deg: float
    mesh_distance_mm: float
    mesh_distance_aligned_mm: float
    segments_correct: int
    segments_total: int
    wrong_unflagged: int
    status_counts: dict[str, int]
    time_ms: dict[str, float] = field(default_factory=dict)
    radial_scale_error_pct: float = math.nan
    angular_error_floor_deg: float = math.nan
    instantiated: bool = True


def _angles_in_frame(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Angle theta (rad) of camera-frame points ``(n, m, 3)`` around each segment axis."""
    local = np.einsum("nji,nmj->nmi", R, points - t[:, None, :])
    return np.arctan2(local[..., 1], local[..., 0])


#: The per-frame errors :func:`frame_metrics` returns (NaN for a frame not instantiated).
_FRAME_METRICS = (
    "radial_scale_error_pct",
    "marker_error_mm",
    "marker_error_aligned_mm",
    "angular_error_deg",
    "mesh_distance_mm",
    "mesh_distance_aligned_mm",
)


def frame_metrics(
    result: Instantiation,
    gt_markers: np.ndarray,
    gt_R: np.ndarray,
    gt_t: np.ndarray,
    gt_mesh: MeshDistance,
    mesh_stride: int,
    gt_radial_scale: np.ndarray | None = None,
) -> dict[str, float]:
    """Marker, angle and mesh errors of one instantiation against the ground truth, and
    (given ``gt_radial_scale (n,)``) the mean relative error of the segments' radial
    scales, %."""
    est = np.array([s.markers_mm for s in result.segments])
    diff = np.linalg.norm(est - gt_markers, axis=-1)
    shift = gt_markers.reshape(-1, 3).mean(axis=0) - est.reshape(-1, 3).mean(axis=0)
    diff_aligned = np.linalg.norm(est + shift - gt_markers, axis=-1)
    # Angles after the same centre alignment as the paper's distances: a raw RPnP depth
    # error of a few cm would otherwise turn into a meaningless angle.
    d_theta = _angles_in_frame(est + shift, gt_R, gt_t) - _angles_in_frame(gt_markers, gt_R, gt_t)
    d_theta = np.abs((d_theta + np.pi) % (2 * np.pi) - np.pi)
    verts = result.mesh.graft.vertices[::mesh_stride]
    scale_err = math.nan
    if gt_radial_scale is not None:
        est_scale = np.array([s.radial_scale for s in result.segments])
        scale_err = float(100.0 * np.mean(np.abs(est_scale / gt_radial_scale - 1.0)))
    return {
        "radial_scale_error_pct": scale_err,
        "marker_error_mm": float(diff.mean()),
        "marker_error_aligned_mm": float(diff_aligned.mean()),
        "angular_error_deg": float(np.degrees(d_theta.mean())),
        "mesh_distance_mm": float(gt_mesh(verts).mean()),
        "mesh_distance_aligned_mm": float(gt_mesh(verts + shift).mean()),
    }


def _angle_floor_deg(
    design: Design, dep: Any, gt_R: np.ndarray, gt_t: np.ndarray, gt_markers: np.ndarray
) -> float:
    """The angular error (deg) of the *true* segment poses and deformations with the
    design's (undrifted) markers: what marker drift alone costs any pose solver."""
    local = np.stack([design.segment_markers_local(i) for i in range(len(design.segments))])
    local[..., :2] = np.einsum(
        "nij,nmj->nmi", np.array([d.in_plane for d in dep.deformations]), local[..., :2]
    )
    est = np.einsum("nij,nmj->nmi", gt_R, local) + gt_t[:, None, :]
    shift = gt_markers.reshape(-1, 3).mean(axis=0) - est.reshape(-1, 3).mean(axis=0)
    d = _angles_in_frame(est + shift, gt_R, gt_t) - _angles_in_frame(gt_markers, gt_R, gt_t)
    return float(np.degrees(np.abs((d + np.pi) % (2 * np.pi) - np.pi).mean()))


def _classification_counts(
    result: Instantiation, truth: SyntheticDetections
) -> tuple[int, int, int, dict[str, int]]:
    """(correct segments, total, wrong but not flagged, status counts).

    A segment is right when it got exactly its ground-truth detections
    (:func:`~stent_instantiation.sim.detections.segments_correct`, the same rule as the
    classification benchmark); wrong and not flagged when it is not right yet ``ok``.
    """
    cls = result.classification.segments
    right = segments_correct(
        [s.detections for s in cls], [s.status == SegmentStatus.FAILED for s in cls], truth
    )
    counts: dict[str, int] = {s.value: 0 for s in SegmentStatus}
    unflagged = 0
    for seg, ok in zip(result.segments, right, strict=True):
        counts[seg.status.value] += 1
        if not ok and seg.status == SegmentStatus.OK:
            unflagged += 1
    return int(right.sum()), len(right), unflagged, counts


class _DetectedCentres:
    """``centres="detector"``: render each frame and run the marker detector on it."""

    def __init__(self, preset: EvaluationPreset, carm: CArm) -> None:
        from stent_instantiation.detect.detector import mm_per_px_at_isocenter
        from stent_instantiation.evaluation.detection import make_detector
        from stent_instantiation.sim.background import load_bank

        self.preset = preset
        self.detector = make_detector(preset.detector)
        self.bank = load_bank()
        self.gate_px = MATCH_GATE_MM / mm_per_px_at_isocenter(carm)

    def detect(
        self, design: Design, scene: Scene, view: CArm, motion: bool, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """``(uv (N, 2), scores (N,), markers_uv (n, m, 2), detection time ms)`` of one
        frame; ``markers_uv`` are the projected ground-truth marker centres."""
        from stent_instantiation.sim.simulator import RenderOptions, Simulator

        opts = RenderOptions(
            quanta_behind_patient=self.preset.quanta,
            background="bank",
            motion_px=self.preset.motion_blur_px if motion else 0.0,
        )
        frame = Simulator(design, view, render_options=opts, bank=self.bank).render(
            scene, view, rng
        )
        det = self.detector.detect(frame.image, view)
        n, m = scene.deployment.marker_positions.shape[:2]
        ms = float(det.timings_ms.get("total", math.nan))
        return det.uv, det.score, frame.marker_uv.reshape(n, m, 2), ms


def evaluate(
    preset: EvaluationPreset,
    carm: CArm,
    log: TextIO = sys.stderr,
    config: InstantiatorConfig | None = None,
) -> list[FrameResult]:
    """Run the protocol (module docstring) and return every frame's numbers.

    ``config``: the instantiation options (default: :class:`InstantiatorConfig`'s).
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
    done = 0
    for design in designs:
        reference = build_mesh(design)
        solver = Instantiator(design, carm, config, reference_mesh=reference)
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
                case = _FrameCase(design, scene, view, motion, setup, frame_no)
                results.extend(_solve_frame(case, solver, preset, rng, detected))
                frame_no += 1
                done += 1
                print(
                    f"\revaluate [{'#' * (30 * done // total):<30}] {done}/{total}",
                    end="",
                    file=log,
                    flush=True,
                )
    print("", file=log)
    return results


@dataclass(frozen=True)
class _FrameCase:
    """What one evaluated frame shows."""

    design: Design
    scene: Scene
    view: CArm
    motion: bool
    setup: int
    frame_no: int


_Inputs = tuple[np.ndarray, np.ndarray | None, np.ndarray | None, SyntheticDetections]


def _frame_inputs(
    case: _FrameCase,
    preset: EvaluationPreset,
    rng: np.random.Generator,
    detected: _DetectedCentres | None,
) -> tuple[dict[str, _Inputs], float | None]:
    """Per mode ``(uv, known, scores, ground truth)`` to solve and judge, and the
    detection time (ms; None for synthetic centres)."""
    dep, scene, view = case.scene.deployment, case.scene, case.view
    if detected is not None:
        uv, scores, markers_uv, detect_ms = detected.detect(
            case.design, scene, view, case.motion, rng
        )
        truth = match_detections(uv, markers_uv, detected.gate_px)
        keep = truth.labels[:, 0] >= 0
        manual = match_detections(uv[keep], markers_uv, detected.gate_px)
        inputs = {
            "manual": (manual.uv, manual.labels, scores[keep], manual),
            "automatic": (uv, None, scores, truth),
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
    )
    inputs = {
        "manual": (manual.uv, manual.labels, None, manual),
        "automatic": (auto.uv, None, None, auto),
    }
    return inputs, None


def _solve_frame(
    case: _FrameCase,
    solver: Instantiator,
    preset: EvaluationPreset,
    rng: np.random.Generator,
    detected: _DetectedCentres | None,
) -> list[FrameResult]:
    R_ci, t_ci = case.view.camera_from_isocenter()
    dep = case.scene.deployment
    markers_cam = dep.marker_positions @ R_ci.T + t_ci
    gt_R, gt_t = dep.in_camera(R_ci, t_ci)
    gt_graft = case.scene.mesh.graft.vertices @ R_ci.T + t_ci
    gt_mesh = MeshDistance(gt_graft, case.scene.mesh.graft.faces)
    solver.carm = case.view  # the classifier's head prior uses the view's angles
    inputs, detect_ms = _frame_inputs(case, preset, rng, detected)
    out = []
    # The same for both modes: the true radial scales and the drift's angle floor.
    gt_scale = np.array([d.radial_scale for d in dep.deformations])
    floor = _angle_floor_deg(case.design, dep, gt_R, gt_t, markers_cam)
    for mode in MODES:
        uv, known, scores, truth = inputs[mode]
        try:
            result = solver.solve(uv, known=known, scores=scores)
        except StentInstantiationError:
            result = None
        if result is not None:
            metrics = frame_metrics(
                result, markers_cam, gt_R, gt_t, gt_mesh, preset.mesh_stride, gt_scale
            )
            correct, total, unflagged, counts = _classification_counts(result, truth)
            times = dict(result.timings_ms)
        else:
            # No segment could be posed: a frame the pipeline reports and skips. Its
            # errors are NaN (left out of the means) and every segment counts as failed.
            metrics = dict.fromkeys(_FRAME_METRICS, math.nan)
            n = len(case.design.segments)
            correct, total, unflagged, times = 0, n, 0, {}
            counts = {s.value: (n if s == SegmentStatus.FAILED else 0) for s in SegmentStatus}
        if detect_ms is not None:
            times["detect"] = detect_ms
        out.append(
            FrameResult(
                design=case.design.name,
                setup=case.setup,
                frame=case.frame_no,
                view_deg=case.view.primary_angle_deg,
                motion=case.motion,
                mode=mode,
                segments_correct=correct,
                segments_total=total,
                wrong_unflagged=unflagged,
                status_counts=counts,
                time_ms=times,
                angular_error_floor_deg=floor,
                instantiated=result is not None,
                **metrics,
            )
        )
    return out


# ------------------------------------------------------------------------ reports
def _mean(rows: Sequence[FrameResult], key: str) -> float:
    """Mean of ``key`` over the rows where it is finite (frames that could not be
    instantiated carry NaN errors and are counted apart)."""
    vals = np.array([getattr(r, key) for r in rows], dtype=float)
    vals = vals[np.isfinite(vals)]
    return float(vals.mean()) if len(vals) else math.nan


def summary_table(results: Sequence[FrameResult]) -> str:
    """A Markdown table laid out like the paper's Table II (plus our extra rows)."""
    columns = []
    for design in dict.fromkeys(r.design for r in results):
        for setup in sorted({r.setup for r in results if r.design == design}):
            rows = [r for r in results if r.design == design and r.setup == setup]
            frames = sorted({r.frame for r in rows})
            columns.append((f"{design} {setup + 1}", f"{frames[0] + 1}-{frames[-1] + 1}", rows))
    header = "| | " + " | ".join(c[0] for c in columns) + " | all |"
    lines = [header, "|---" * (len(columns) + 2) + "|"]
    lines.append("| frames | " + " | ".join(c[1] for c in columns) + " | |")

    def row(label: str, mode: str, key: str, fmt: str = "{:.2f}") -> str:
        cells = [fmt.format(_mean([r for r in c[2] if r.mode == mode], key)) for c in columns]
        cells.append(fmt.format(_mean([r for r in results if r.mode == mode], key)))
        return f"| {label} | " + " | ".join(cells) + " |"

    lines += [
        row("Angle (A) deg", "automatic", "angular_error_deg"),
        row("Angle (M) deg", "manual", "angular_error_deg"),
        row("Angle floor, true poses deg", "manual", "angular_error_floor_deg"),
        row("Mesh distance (A) mm", "automatic", "mesh_distance_aligned_mm"),
        row("Mesh distance (M) mm", "manual", "mesh_distance_aligned_mm"),
        row("Mesh distance raw (A) mm", "automatic", "mesh_distance_mm"),
        row("Marker distance (A) mm", "automatic", "marker_error_aligned_mm"),
        row("Marker distance (M) mm", "manual", "marker_error_aligned_mm"),
        row("Marker distance raw (A) mm", "automatic", "marker_error_mm"),
        row("Radial scale error (M) %", "manual", "radial_scale_error_pct", "{:.1f}"),
    ]
    cls = []
    for c in columns:
        auto = [r for r in c[2] if r.mode == "automatic"]
        ok = sum(r.segments_correct for r in auto)
        tot = sum(r.segments_total for r in auto)
        cls.append(f"{100.0 * ok / max(tot, 1):.1f}")
    auto = [r for r in results if r.mode == "automatic"]
    ok, tot = sum(r.segments_correct for r in auto), sum(r.segments_total for r in auto)
    cls.append(f"{100.0 * ok / max(tot, 1):.1f}")
    lines.append("| Classification (A) % | " + " | ".join(cls) + " |")
    unflagged = [
        str(sum(r.wrong_unflagged for r in c[2] if r.mode == "automatic")) for c in columns
    ]
    unflagged.append(str(sum(r.wrong_unflagged for r in auto)))
    lines.append("| Wrong and not flagged (A) | " + " | ".join(unflagged) + " |")
    if any(not r.instantiated for r in results):
        failed = [
            str(sum(not r.instantiated for r in c[2] if r.mode == "automatic")) for c in columns
        ]
        failed.append(str(sum(not r.instantiated for r in auto)))
        lines.append("| Frames not instantiated (A) | " + " | ".join(failed) + " |")
    return "\n".join(lines) + "\n"


def per_design(results: Sequence[FrameResult]) -> dict[str, dict[str, Any]]:
    """Means per design and mode, status counts and timing percentiles."""
    out: dict[str, dict[str, Any]] = {}
    for design in dict.fromkeys(r.design for r in results):
        d: dict[str, Any] = {}
        for mode in MODES:
            rows = [r for r in results if r.design == design and r.mode == mode]
            counts: dict[str, int] = {}
            for r in rows:
                for k, v in r.status_counts.items():
                    counts[k] = counts.get(k, 0) + v
            totals = [r.time_ms["total"] for r in rows if "total" in r.time_ms]
            d[mode] = {
                key: _mean(rows, key)
                for key in (
                    "marker_error_mm",
                    "marker_error_aligned_mm",
                    "angular_error_deg",
                    "mesh_distance_mm",
                    "mesh_distance_aligned_mm",
                    "radial_scale_error_pct",
                    "angular_error_floor_deg",
                )
            }
            d[mode]["classification_pct"] = (
                100.0
                * sum(r.segments_correct for r in rows)
                / max(sum(r.segments_total for r in rows), 1)
            )
            d[mode]["wrong_unflagged"] = sum(r.wrong_unflagged for r in rows)
            d[mode]["frames_not_instantiated"] = sum(not r.instantiated for r in rows)
            d[mode]["status_counts"] = counts
            d[mode]["time_ms_p50"] = float(np.median(totals)) if totals else math.nan
            d[mode]["time_ms_p90"] = float(np.percentile(totals, 90)) if totals else math.nan
        out[design] = d
    return out


def write_plots(results: Sequence[FrameResult], out_dir: Path) -> list[Path]:
    """Per-view plots like the paper's Fig. 5-6 (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    designs = list(dict.fromkeys(r.design for r in results))
    for key, ylabel, name in (
        ("angular_error_deg", "angular error (deg)", "angular_error"),
        ("mesh_distance_aligned_mm", "mesh distance (mm)", "mesh_distance"),
        ("marker_error_aligned_mm", "3D marker distance (mm)", "marker_error"),
    ):
        fig, axes = plt.subplots(len(designs), 1, figsize=(9, 2.6 * len(designs)), squeeze=False)
        for ax, design in zip(axes[:, 0], designs, strict=True):
            for mode, marker in (("manual", "o"), ("automatic", "x")):
                rows = [r for r in results if r.design == design and r.mode == mode]
                ax.plot(
                    [r.frame + 1 for r in rows],
                    [getattr(r, key) for r in rows],
                    marker,
                    label=mode,
                    markersize=4,
                )
            ax.set_title(design, fontsize=9)
            ax.set_ylabel(ylabel, fontsize=8)
            ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        axes[-1, 0].set_xlabel("frame (13 views per set-up, then motion frames)")
        fig.tight_layout()
        path = out_dir / f"{name}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths


def run_evaluation(
    preset_name: str,
    out_dir: str | Path,
    carm_path: str | Path | None = None,
    seed: int | None = None,
    setups: int | None = None,
    log: TextIO = sys.stderr,
    detector: str | None = None,
    radial_scale: bool = True,
) -> dict[str, Any]:
    """``stent-instantiation evaluate``: run a preset, write JSON, Markdown and plots.

    ``detector`` (``"onnx"``, ``"weighted"`` or ``"classical"``): take the centres from that
    detector on rendered frames (module docstring) instead of the synthetic centres.
    ``radial_scale`` False: rigid segment poses (design radius), for comparison.
    """
    if preset_name not in PRESETS:
        raise ValueError(f"unknown preset {preset_name!r}; known: {', '.join(PRESETS)}")
    preset = PRESETS[preset_name]
    changes = {}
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
    if changes:
        preset = EvaluationPreset(**{**asdict(preset), **changes})
    carm = load_carm(carm_path or resolve_carm(DEFAULT_CARM))
    config = InstantiatorConfig(radial_scale=RadialScaleConfig(enabled=radial_scale))
    results = evaluate(preset, carm, log=log, config=config)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = summary_table(results)
    doc = {
        "preset": asdict(preset),
        "radial_scale": radial_scale,
        "carm": carm.to_dict(),
        "per_design": per_design(results),
        "frames": [asdict(r) for r in results],
    }
    (out / "evaluation.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    plots = write_plots(results, out)
    source = (
        f"centres from the `{preset.detector}` detector on rendered frames"
        if preset.centres == "detector"
        else "synthetic centres"
    )
    if not radial_scale:
        source += ", rigid segments (no radial scale)"
    md = [f"# Evaluation, preset `{preset.name}` (seed {preset.seed}, {source})", "", table, ""]
    md += [f"![{p.stem}]({p.name})" for p in plots]
    (out / "evaluation.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    print(table, file=log)
    return doc
