"""The detection evaluation's measures, per frame and aggregated (the paper's §III-A).

- **IoU** (the paper's measure): predicted marker mask vs the ground-truth stent-marker
  mask (label 1..999; distractor pixels are background);
- **recall / precision within 1 mm**: ground-truth markers and detections matched one to
  one (Hungarian, on pixel distance) within 1 mm at the isocentre, i.e.
  ``1 / (pixel_spacing_mm * SOD / SID)`` px (1.96 px on the default C-arm);
- **centre error** of the matched pairs, px and mm at the isocentre;
- **false positives per frame** (unmatched detections) and **latency** (the detector's
  own ``timings_ms["total"]``, wall time).

The held-out set and the run over it are :mod:`stent_instantiation.evaluation.detection`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from stent_instantiation.detect import Detections
from stent_instantiation.sim.simulator import DISTRACTOR_LABEL_BASE, Frame


def stent_marker_mask(label_mask: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool ground-truth stent-marker mask (labels 1 .. 999; distractors excluded)."""
    return (label_mask > 0) & (label_mask < DISTRACTOR_LABEL_BASE)


def mask_iou(pred: np.ndarray, truth: np.ndarray) -> float:
    """Intersection over union of two bool masks (1.0 when both are empty)."""
    union = np.count_nonzero(pred | truth)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(pred & truth)) / union


def match_markers(
    pred_uv: np.ndarray, true_uv: np.ndarray, max_distance_px: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-to-one matching of detections to ground truth within ``max_distance_px``.

    Hungarian assignment on the pixel distances (pairs farther than the gate cannot be
    matched). Returns ``(pred_index (m,), true_index (m,), distance_px (m,))``.
    """
    pred_uv = np.asarray(pred_uv, dtype=float).reshape(-1, 2)
    true_uv = np.asarray(true_uv, dtype=float).reshape(-1, 2)
    empty = np.zeros(0, dtype=np.int64)
    if len(pred_uv) == 0 or len(true_uv) == 0:
        return empty, empty, np.zeros(0)
    d = np.linalg.norm(pred_uv[:, None, :] - true_uv[None, :, :], axis=2)
    big = 1e6
    cost = np.where(d <= max_distance_px, d, big)
    rows, cols = linear_sum_assignment(cost)
    ok = cost[rows, cols] < big
    return rows[ok].astype(np.int64), cols[ok].astype(np.int64), d[rows[ok], cols[ok]]


def frame_metrics(det: Detections, frame: Frame, mm_per_px: float, gate_mm: float = 1.0) -> dict:
    """Per-frame measures (module docstring) of detections ``det`` on ``frame``."""
    truth = stent_marker_mask(frame.label_mask)
    h, w = truth.shape
    uv = frame.marker_uv
    inside = (uv[:, 0] > -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < h - 0.5)
    true_uv = uv[inside]
    gate_px = gate_mm / mm_per_px
    pi, ti, dist = match_markers(det.uv, true_uv, gate_px)
    # Ground-truth markers with another marker within 1 mm (unresolvable by any detector).
    if len(true_uv) > 1:
        dd = np.linalg.norm(true_uv[:, None] - true_uv[None], axis=2)
        np.fill_diagonal(dd, np.inf)
        crowded = int(np.count_nonzero(dd.min(axis=1) < gate_px))
    else:
        crowded = 0
    missed = np.setdiff1d(np.arange(len(true_uv)), ti)
    out = {
        "iou": mask_iou(det.mask, truth),
        "n_true": len(true_uv),
        "n_detected": len(det.uv),
        "n_matched": len(pi),
        "n_false_positive": len(det.uv) - len(pi),
        "n_crowded_true": crowded,
        "missed_uv": true_uv[missed].round(2).tolist(),
        "errors_px": dist.tolist(),
        "latency_ms": float(det.timings_ms.get("total", math.nan)),
    }
    if det.detector == "onnx":
        out["iou_at_0.5"] = mask_iou(det.probability > 0.5, truth)
    return out


def summarize(rows: Sequence[dict], mm_per_px: float) -> dict:
    """Aggregate per-frame rows of :func:`frame_metrics` (module docstring).

    Args:
        rows: the frames' measures.
        mm_per_px: mm per pixel at the isocentre (centre errors in mm).

    Returns:
        ``{"frames", "iou_mean", "iou_median", "iou_min", "recall_1mm",
        "precision_1mm", "markers", "missed", "false_positives_per_frame",
        "center_error_{px,mm}_{median,mean,p95}", "latency_ms_median",
        "latency_ms_p90"}`` (+ ``"iou_at_0.5_mean"`` for the networks); ``{}`` for no
        rows.
    """
    if not rows:
        return {}
    errs = np.concatenate([np.asarray(r["errors_px"], dtype=float) for r in rows])
    n_true = sum(r["n_true"] for r in rows)
    n_det = sum(r["n_detected"] for r in rows)
    n_match = sum(r["n_matched"] for r in rows)
    iou = np.array([r["iou"] for r in rows])
    lat = np.array([r["latency_ms"] for r in rows])
    out = {
        "frames": len(rows),
        "iou_mean": float(iou.mean()),
        "iou_median": float(np.median(iou)),
        "iou_min": float(iou.min()),
        "recall_1mm": n_match / n_true if n_true else math.nan,
        "precision_1mm": n_match / n_det if n_det else math.nan,
        "markers": n_true,
        "missed": n_true - n_match,
        "false_positives_per_frame": (n_det - n_match) / len(rows),
        "center_error_px_median": float(np.median(errs)) if len(errs) else math.nan,
        "center_error_px_mean": float(errs.mean()) if len(errs) else math.nan,
        "center_error_px_p95": float(np.percentile(errs, 95)) if len(errs) else math.nan,
        "center_error_mm_median": float(np.median(errs)) * mm_per_px if len(errs) else math.nan,
        "center_error_mm_mean": float(errs.mean()) * mm_per_px if len(errs) else math.nan,
        "center_error_mm_p95": float(np.percentile(errs, 95)) * mm_per_px
        if len(errs)
        else math.nan,
        "latency_ms_median": float(np.median(lat)),
        "latency_ms_p90": float(np.percentile(lat, 90)),
    }
    if all("iou_at_0.5" in r for r in rows):
        out["iou_at_0.5_mean"] = float(np.mean([r["iou_at_0.5"] for r in rows]))
    return out
