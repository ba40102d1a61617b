"""The evaluation protocol's measures, per frame and per design (the paper's §III).

Per frame (:class:`FrameResult`), against the simulator's ground truth in the X-ray
source frame:

- **marker distance**: mean 3D distance (mm) between instantiated and ground-truth
  markers, raw and after aligning the two sets' centres (the paper's correction of the
  position displacement, §III);
- **angular error**: mean unsigned difference (deg) of each marker's angle theta around
  its segment's axis (in the ground-truth segment frame), instantiated (centres aligned)
  vs ground truth; and its floor, the same error of the true poses with the design's
  (undrifted) markers;
- **mesh distance**: mean unsigned distance (mm) from the instantiated graft's vertices
  to the ground-truth graft surface (cloud-to-mesh, as CloudCompare), raw and with
  centres aligned;
- **radial scale error**: mean relative error (%) of the segments' radial scales;
- **classification**: segments whose every marker was assigned the right (segment,
  type), and the wrong ones left ``ok`` (not flagged ambiguous/failed); status counts.

Per design and mode (:func:`per_design`): the means over the frames that could be
instantiated, the classification share, status counts and time percentiles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any

import numpy as np

from stent_instantiation.geometry.design import Design
from stent_instantiation.geometry.mesh_distance import MeshDistance
from stent_instantiation.pipeline import Instantiation
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import SyntheticDetections, segments_correct

#: How every frame is solved: with the true correspondences, and fully automatically.
MODES = ("manual", "automatic")


@dataclass
class FrameResult:
    """Every number of one solved frame (one mode).

    Attributes:
        design: graft name.
        setup: deployment index (0-based).
        frame: frame index within the design (0-based; views, then motion frames).
        view_deg: the view's primary angle (deg).
        motion: whether it is a motion frame.
        mode: ``"manual"`` or ``"automatic"`` (:data:`MODES`).
        marker_error_mm: marker distance, raw (mm).
        marker_error_aligned_mm: marker distance, centres aligned (mm).
        angular_error_deg: angular error, centres aligned (deg).
        mesh_distance_mm: mesh distance, raw (mm).
        mesh_distance_aligned_mm: mesh distance, centres aligned (mm).
        segments_correct: segments with exactly their own markers.
        segments_total: segments of the design.
        wrong_unflagged: wrong segments reported ``ok``.
        status_counts: segments per status value.
        time_ms: the instantiation's stage times, ms (+ ``detect`` with detected centres).
        radial_scale_error_pct: radial scale error (%).
        angular_error_floor_deg: angular error of the true poses (marker drift alone, deg).
        instantiated: False when no segment could be posed (its errors are NaN).
        right_ok: right segments reported ``ok``.
        segment_right: per segment, whether it is right (the reliability diagram).
        segment_p_right: per segment, the classifier's calibrated P(right) (NaN: none).
    """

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
    right_ok: int = 0
    segment_right: list[bool] = field(default_factory=list)
    segment_p_right: list[float] = field(default_factory=list)


def angles_in_frame(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Angle theta (rad) of camera-frame points ``(n, m, 3)`` around each segment axis.

    ``R (n, 3, 3)``, ``t (n, 3)``: the segments' poses (segment -> camera, mm).
    """
    local = np.einsum("nji,nmj->nmi", R, points - t[:, None, :])
    return np.arctan2(local[..., 1], local[..., 0])


#: The per-frame errors :func:`frame_metrics` returns (NaN for a frame not instantiated).
FRAME_METRICS = (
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
    """Marker, angle and mesh errors of one instantiation against the ground truth.

    Args:
        result: the instantiation (camera frame, mm).
        gt_markers: ``(n, m, 3)`` the true markers (camera frame, mm).
        gt_R: ``(n, 3, 3)`` the true segment rotations.
        gt_t: ``(n, 3)`` the true segment translations (mm).
        gt_mesh: distance to the true graft surface (camera frame).
        mesh_stride: use every k-th instantiated graft vertex.
        gt_radial_scale: ``(n,)`` the true radial scales (None: no scale error, NaN).

    Returns:
        The :data:`FRAME_METRICS` (mm, deg, %).
    """
    est = np.array([s.markers_mm for s in result.segments])
    diff = np.linalg.norm(est - gt_markers, axis=-1)
    shift = gt_markers.reshape(-1, 3).mean(axis=0) - est.reshape(-1, 3).mean(axis=0)
    diff_aligned = np.linalg.norm(est + shift - gt_markers, axis=-1)
    # Angles after the same centre alignment as the paper's distances: a raw RPnP depth
    # error of a few cm would otherwise turn into a meaningless angle.
    d_theta = angles_in_frame(est + shift, gt_R, gt_t) - angles_in_frame(gt_markers, gt_R, gt_t)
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


def angle_floor_deg(
    design: Design, dep: Any, gt_R: np.ndarray, gt_t: np.ndarray, gt_markers: np.ndarray
) -> float:
    """The angular error (deg) of the *true* poses with the design's (undrifted) markers.

    What marker drift alone costs any pose solver. ``dep``: the deployment (its
    per-segment ``deformations``); ``gt_R (n, 3, 3)``, ``gt_t (n, 3)``, ``gt_markers
    (n, m, 3)``: the true poses and markers (camera frame, mm).
    """
    local = np.stack([design.segment_markers_local(i) for i in range(len(design.segments))])
    local[..., :2] = np.einsum(
        "nij,nmj->nmi", np.array([d.in_plane for d in dep.deformations]), local[..., :2]
    )
    est = np.einsum("nij,nmj->nmi", gt_R, local) + gt_t[:, None, :]
    shift = gt_markers.reshape(-1, 3).mean(axis=0) - est.reshape(-1, 3).mean(axis=0)
    d = angles_in_frame(est + shift, gt_R, gt_t) - angles_in_frame(gt_markers, gt_R, gt_t)
    return float(np.degrees(np.abs((d + np.pi) % (2 * np.pi) - np.pi).mean()))


def classification_counts(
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


def confidence_rows(
    result: Instantiation, truth: SyntheticDetections
) -> tuple[int, list[bool], list[float]]:
    """``(right and ok, right per segment, calibrated P(right) per segment)`` of a frame.

    The status is the instantiation's (after the pose stage); P(right) is the
    classifier's (:attr:`~stent_instantiation.classify.SegmentAssignment.p_right`, NaN
    for a failed segment or without a calibration model).
    """
    cls = result.classification.segments
    right = segments_correct(
        [s.detections for s in cls], [s.status == SegmentStatus.FAILED for s in cls], truth
    )
    right_ok = sum(
        bool(k) and seg.status == SegmentStatus.OK
        for seg, k in zip(result.segments, right, strict=True)
    )
    p = [float(getattr(s, "p_right", math.nan)) for s in cls]
    return int(right_ok), [bool(k) for k in right], p


#: Bin edges of the reliability diagram (calibrated P(right)).
RELIABILITY_BINS = (0.0, 0.5, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.999, 1.0)


def reliability(rows: Sequence[FrameResult]) -> list[dict[str, Any]]:
    """The reliability diagram of the automatic mode, per bin of calibrated P(right).

    Each bin holds its segments, their mean P and the share of them right.

    Returns:
        ``[{"lo", "hi", "segments", "mean_p", "fraction_right"}]`` (:data:`RELIABILITY_BINS`;
        the last bin includes 1), bins without segments included with NaN means.
    """
    p = np.array([x for r in rows if r.mode == "automatic" for x in r.segment_p_right], float)
    y = np.array([x for r in rows if r.mode == "automatic" for x in r.segment_right], float)
    keep = np.isfinite(p)
    p, y = p[keep], y[keep]
    out = []
    edges = RELIABILITY_BINS
    for k, (lo, hi) in enumerate(pairwise(edges)):
        sel = (p >= lo) & ((p < hi) if k < len(edges) - 2 else (p <= hi))
        n = int(sel.sum())
        out.append(
            {
                "lo": lo,
                "hi": hi,
                "segments": n,
                "mean_p": float(p[sel].mean()) if n else math.nan,
                "fraction_right": float(y[sel].mean()) if n else math.nan,
            }
        )
    return out


def finite_mean(rows: Sequence[FrameResult], key: str) -> float:
    """Mean of ``key`` over the rows where it is finite.

    Frames that could not be instantiated carry NaN errors and are counted apart; NaN
    when no row has a finite value.
    """
    vals = np.array([getattr(r, key) for r in rows], dtype=float)
    vals = vals[np.isfinite(vals)]
    return float(vals.mean()) if len(vals) else math.nan


#: The errors :func:`per_design` averages, in the order of its documents.
_MEAN_KEYS = (
    "marker_error_mm",
    "marker_error_aligned_mm",
    "angular_error_deg",
    "mesh_distance_mm",
    "mesh_distance_aligned_mm",
    "radial_scale_error_pct",
    "angular_error_floor_deg",
)


def per_design(results: Sequence[FrameResult]) -> dict[str, dict[str, Any]]:
    """Means per design and mode, status counts and timing percentiles.

    Returns:
        ``{design: {mode: {error means (mm, deg, %), "classification_pct",
        "wrong_unflagged", "ok_wrong_pct" (wrong ``ok`` / ``ok``), "right_ok_pct"
        (right ``ok`` / right), "frames_not_instantiated", "status_counts",
        "time_ms_p50", "time_ms_p90"}}}``, designs in the order of ``results``.
    """
    out: dict[str, dict[str, Any]] = {}
    for design in dict.fromkeys(r.design for r in results):
        out[design] = {
            mode: _design_mode_summary(
                [r for r in results if r.design == design and r.mode == mode]
            )
            for mode in MODES
        }
    return out


def _design_mode_summary(rows: Sequence[FrameResult]) -> dict[str, Any]:
    """One design's and mode's entry of :func:`per_design`."""
    counts: dict[str, int] = {}
    for r in rows:
        for k, v in r.status_counts.items():
            counts[k] = counts.get(k, 0) + v
    totals = [r.time_ms["total"] for r in rows if "total" in r.time_ms]
    d: dict[str, Any] = {key: finite_mean(rows, key) for key in _MEAN_KEYS}
    d["classification_pct"] = (
        100.0 * sum(r.segments_correct for r in rows) / max(sum(r.segments_total for r in rows), 1)
    )
    d["wrong_unflagged"] = sum(r.wrong_unflagged for r in rows)
    n_ok = sum(r.status_counts.get(SegmentStatus.OK.value, 0) for r in rows)
    n_right = sum(r.segments_correct for r in rows)
    d["ok_wrong_pct"] = 100.0 * d["wrong_unflagged"] / n_ok if n_ok else math.nan
    d["right_ok_pct"] = 100.0 * sum(r.right_ok for r in rows) / n_right if n_right else math.nan
    d["frames_not_instantiated"] = sum(not r.instantiated for r in rows)
    d["status_counts"] = counts
    d["time_ms_p50"] = float(np.median(totals)) if totals else math.nan
    d["time_ms_p90"] = float(np.percentile(totals, 90)) if totals else math.nan
    return d
