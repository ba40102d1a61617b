"""The detection evaluation's measures, per frame and aggregated (the paper's §III-A).

- **IoU** (the paper's measure): predicted marker mask vs the ground-truth stent-marker
  mask (label 1..999; distractor pixels are background);
- **recall / precision within 1 mm**: ground-truth markers and detections matched one to
  one (Hungarian, on pixel distance) within 1 mm at the isocentre, i.e.
  ``1 / (pixel_spacing_mm * SOD / SID)`` px (1.96 px on the default C-arm);
- **centre error** of the matched pairs, px and mm at the isocentre;
- **false positives per frame** (unmatched detections) and **latency** (the detector's
  own ``timings_ms["total"]``, wall time);
- for a **shape-coded detector** on a shape-coded design (``marker_shape`` given and the
  detections carrying ``shape_probs``): per matched pair the true and the read shape (the
  column of the highest probability), giving the ``K x K`` **shape confusion**
  (rows: true shape), the **shape accuracy**, and per true shape the recall, centre error
  and a local IoU (the predicted mask within 2 px of that shape's marker pixels vs those
  pixels).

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


def shape_label_map(label_mask: np.ndarray, marker_shape_ids: Sequence[int]) -> np.ndarray:
    """``(H, W)`` int64: the shape class of each stent-marker pixel, -1 elsewhere.

    Args:
        label_mask: simulator labels (``1 + segment * n_types + type``; distractors and
            background are -1 here).
        marker_shape_ids: shape class of each marker type (``Design.marker_shape_ids``).
    """
    ids = np.asarray(marker_shape_ids, dtype=np.int64)
    lm = np.asarray(label_mask).astype(np.int64)
    marker = (lm > 0) & (lm < DISTRACTOR_LABEL_BASE)
    out = np.full(lm.shape, -1, dtype=np.int64)
    out[marker] = ids[(lm[marker] - 1) % len(ids)]
    return out


def _dilate(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """``mask`` grown by ``radius_px`` (a square neighbourhood)."""
    import cv2

    kernel = np.ones((2 * radius_px + 1, 2 * radius_px + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), kernel) > 0


def _shape_measures(
    det: Detections,
    frame: Frame,
    marker_shape_ids: Sequence[int],
    inside: np.ndarray,
    pi: np.ndarray,
    ti: np.ndarray,
) -> dict:
    """The per-frame shape measures (module docstring) of matched pairs ``pi``, ``ti``."""
    ids = np.asarray(marker_shape_ids, dtype=np.int64)
    true_shape = ids[np.asarray(frame.marker_type, dtype=np.int64)][inside]
    out: dict = {"true_shapes": true_shape.tolist(), "matched_true_index": ti.tolist()}
    if det.shape_probs is None:
        return out
    probs = np.asarray(det.shape_probs, dtype=float)
    k = probs.shape[1]
    out["shape_true"] = true_shape[ti].tolist()
    out["shape_pred"] = probs[pi].argmax(axis=1).tolist() if len(pi) else []
    out["shape_prob_true"] = probs[pi, true_shape[ti]].round(4).tolist() if len(pi) else []
    out["shape_prob_top"] = probs[pi].max(axis=1).round(4).tolist() if len(pi) else []
    fp = np.setdiff1d(np.arange(len(probs)), pi)
    out["fp_shape_prob_top"] = probs[fp].max(axis=1).round(4).tolist() if len(fp) else []
    smap = shape_label_map(frame.label_mask, ids)
    iou = {}
    for c in range(k):
        truth_c = smap == c
        if truth_c.any():
            near = (_dilate(truth_c, 2) & (smap < 0)) | truth_c
            iou[c] = mask_iou(det.mask & near, truth_c)
    out["iou_by_shape"] = {str(c): v for c, v in iou.items()}
    return out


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


def frame_metrics(
    det: Detections,
    frame: Frame,
    mm_per_px: float,
    gate_mm: float = 1.0,
    marker_shape_ids: Sequence[int] | None = None,
) -> dict:
    """Per-frame measures (module docstring) of detections ``det`` on ``frame``.

    ``marker_shape_ids``: the shape class of each marker type of the frame's design
    (``Design.marker_shape_ids``, a shape-coded design): adds the shape measures.
    """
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
    # false positives on distractor markers (compact gold objects, background for the
    # target) apart from those on everything else (texture, devices, split pieces)
    fp_index = np.setdiff1d(np.arange(len(det.uv)), pi)
    dist_uv = np.asarray(frame.distractor_uv, dtype=float).reshape(-1, 2)
    on_distractor = 0
    if len(fp_index) and len(dist_uv):
        dd = np.linalg.norm(det.uv[fp_index][:, None] - dist_uv[None], axis=2)
        on_distractor = int(np.count_nonzero(dd.min(axis=1) <= gate_px))
    out = {
        "iou": mask_iou(det.mask, truth),
        "n_true": len(true_uv),
        "n_detected": len(det.uv),
        "n_matched": len(pi),
        "n_false_positive": len(det.uv) - len(pi),
        "n_false_positive_on_distractors": on_distractor,
        "n_crowded_true": crowded,
        "missed_uv": true_uv[missed].round(2).tolist(),
        "errors_px": dist.tolist(),
        "latency_ms": float(det.timings_ms.get("total", math.nan)),
    }
    if det.detector == "onnx":
        out["iou_at_0.5"] = mask_iou(det.probability > 0.5, truth)
    if marker_shape_ids is not None:
        out.update(_shape_measures(det, frame, marker_shape_ids, inside, pi, ti))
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
        "false_positives_per_frame_on_distractors": sum(
            r.get("n_false_positive_on_distractors", 0) for r in rows
        )
        / len(rows),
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
    if rows and all("shape_true" in r for r in rows):
        out.update(summarize_shapes(rows, mm_per_px))
    return out


def summarize_shapes(rows: Sequence[dict], mm_per_px: float, n_shapes: int | None = None) -> dict:
    """The shape measures of rows with ``shape_true`` (module docstring).

    Returns:
        ``{"shape_confusion" (K x K counts, rows true shape, columns read shape),
        "shape_accuracy", "shape_prob_true_mean", "shape_prob_top_mean",
        "fp_shape_prob_top_mean", "by_shape": {class: {"markers", "recall_1mm",
        "center_error_px_median", "center_error_mm_median", "shape_accuracy",
        "read_precision", "iou_mean"}}}``: ``shape_accuracy`` is the share of that
        shape's matched markers read as it, ``read_precision`` the share of the matched
        detections read as it that are it, ``iou_mean`` the local IoU.
    """
    from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES

    k = n_shapes or len(MARKER_SHAPES)
    conf = np.zeros((k, k), dtype=np.int64)
    per_true = np.zeros(k, dtype=np.int64)
    per_match = np.zeros(k, dtype=np.int64)
    errs: list[list[float]] = [[] for _ in range(k)]
    ious: list[list[float]] = [[] for _ in range(k)]
    for r in rows:
        np.add.at(conf, (np.asarray(r["shape_true"], int), np.asarray(r["shape_pred"], int)), 1)
        per_true += np.bincount(np.asarray(r["true_shapes"], int), minlength=k)[:k]
        for s_true, e in zip(r["shape_true"], r["errors_px"], strict=True):
            per_match[s_true] += 1
            errs[s_true].append(e)
        for c, v in r.get("iou_by_shape", {}).items():
            ious[int(c)].append(v)
    total = int(conf.sum())
    read_as = conf.sum(axis=0)
    by_shape = {}
    for c in range(k):
        e = np.asarray(errs[c])
        by_shape[MARKER_SHAPES[c] if c < len(MARKER_SHAPES) else str(c)] = {
            "markers": int(per_true[c]),
            "recall_1mm": float(per_match[c] / per_true[c]) if per_true[c] else math.nan,
            "center_error_px_median": float(np.median(e)) if len(e) else math.nan,
            "center_error_mm_median": float(np.median(e)) * mm_per_px if len(e) else math.nan,
            "shape_accuracy": float(conf[c, c] / conf[c].sum()) if conf[c].sum() else math.nan,
            "read_precision": float(conf[c, c] / read_as[c]) if read_as[c] else math.nan,
            "iou_mean": float(np.mean(ious[c])) if ious[c] else math.nan,
        }
    top = [p for r in rows for p in r["shape_prob_top"]]
    tru = [p for r in rows for p in r["shape_prob_true"]]
    fpt = [p for r in rows for p in r.get("fp_shape_prob_top", [])]
    return {
        "shape_confusion": conf.tolist(),
        "shape_accuracy": float(np.trace(conf) / total) if total else math.nan,
        "shape_prob_true_mean": float(np.mean(tru)) if tru else math.nan,
        "shape_prob_top_mean": float(np.mean(top)) if top else math.nan,
        "fp_shape_prob_top_mean": float(np.mean(fpt)) if fpt else math.nan,
        "by_shape": by_shape,
    }
