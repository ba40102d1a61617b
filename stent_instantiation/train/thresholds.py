"""Choosing a marker network's thresholds on validation frames (no torch).

Used by the training (:func:`stent_instantiation.train.train_unet.validate`, after every
epoch and for the exported model's metadata) and by
:mod:`stent_instantiation.train.calibrate` (the same choice for an existing ONNX model,
after the centre extraction changed). Three values are chosen:

- ``mask_threshold``: the probability threshold of the marker mask with the highest mean
  IoU (what the paper measures);
- ``detection_threshold`` and ``count_by``: the threshold of the components the markers
  come from and the way merged markers are counted (``"density"``: the network's density
  head, ``"ratio"``: integral and area ratios, :class:`stent_instantiation.detect.
  ExtractOptions`), those with the highest F2 score (recall weighted four times
  precision) of the centres within 1 mm, extracted by
  :func:`stent_instantiation.detect.extract_markers` with its default options.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from stent_instantiation.detect import (
    DEFAULT_MM_PER_PX,
    component_weights,
    extract_markers,
    local_background,
)
from stent_instantiation.evaluation.detection_metrics import mask_iou, match_markers
from stent_instantiation.train.data import SampleFrame

#: Validation frames of a training run (``TrainConfig.val_frames``) and of a calibration.
DEFAULT_VAL_FRAMES = 24
#: Thresholds tried on the validation set: 0.05 apart from 0.3 to 0.95 (a focal model's
#: mask IoU peaks sharply, e.g. 0.737 at 0.7, 0.746 at 0.75 and 0.704 at 0.8 for the
#: shipped one), then the steps a weighted model's over-confident scores need.
THRESHOLDS = (*(round(0.3 + 0.05 * k, 2) for k in range(14)), 0.97, 0.98, 0.99)

#: ``predict(inputs (C, H, W) float32) -> (probability (H, W), density (H, W) or None)``.
Predictor = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]]


def f2_score(d: dict[str, float]) -> float:
    """F2 score (recall weighted 4 x precision) of a detection summary."""
    p, r = d["precision"], d["recall"]
    return 5.0 * p * r / max(4.0 * p + r, 1e-12)


def select_thresholds(
    predict: Predictor, frames: Sequence[SampleFrame], thresholds: Sequence[float] = THRESHOLDS
) -> dict[str, Any]:
    """Validation over full frames for every threshold and way of counting merged markers.

    Args:
        predict: the network (:data:`Predictor`); input sizes are multiples of its stride.
        frames: validation frames (:func:`stent_instantiation.train.data.render_frames`).
        thresholds: the grid tried for both thresholds.

    Returns ``{"iou_by_threshold": {t: iou}, "detection": {"t/mode": {"recall",
    "precision", "fp_per_frame", "center_err_px_median"}}, "mask_threshold",
    "detection_threshold", "count_by", "best": {"iou", "recall", "precision",
    "fp_per_frame", "center_err_px_median"}}``.
    """
    gate = 1.0 / DEFAULT_MM_PER_PX
    modes = ("density", "ratio")
    ious: dict[float, list[float]] = {t: [] for t in thresholds}
    det: dict[str, dict[str, list[float]]] = {
        f"{t}/{m}": {"tp": [], "n_true": [], "n_det": [], "err": []}
        for t in thresholds
        for m in modes
    }
    for f in frames:
        prob, dens = predict(np.ascontiguousarray(f.inputs.transpose(2, 0, 1)))
        truth = f.labels == 1
        weights = component_weights(f.image, local_background(f.image), prob)
        for t in thresholds:
            mask = prob > t
            ious[t].append(mask_iou(mask, truth))
            for mode in modes:
                if mode == "density" and dens is None:
                    continue
                uv, _, _, _ = extract_markers(
                    mask, weights, prob, dens if mode == "density" else None
                )
                pi, _, dist = match_markers(uv, f.marker_uv, gate)
                r = det[f"{t}/{mode}"]
                r["tp"].append(len(pi))
                r["n_true"].append(len(f.marker_uv))
                r["n_det"].append(len(uv))
                r["err"].extend(dist.tolist())
    out: dict[str, Any] = {
        "iou_by_threshold": {t: float(np.mean(v)) for t, v in ious.items()},
        "detection": {},
    }
    for key, r in det.items():
        if not r["n_true"]:
            continue
        tp, nt, nd = sum(r["tp"]), sum(r["n_true"]), sum(r["n_det"])
        out["detection"][key] = {
            "recall": tp / max(nt, 1),
            "precision": tp / max(nd, 1),
            "fp_per_frame": (nd - tp) / len(frames),
            "center_err_px_median": float(np.median(r["err"])) if r["err"] else math.nan,
        }
    t_mask = max(thresholds, key=lambda t: out["iou_by_threshold"][t])
    key = max(out["detection"], key=lambda k: f2_score(out["detection"][k]))
    t_det, mode = key.split("/")
    out["mask_threshold"] = t_mask
    out["detection_threshold"] = float(t_det)
    out["count_by"] = mode
    out["best"] = {"iou": out["iou_by_threshold"][t_mask], **out["detection"][key]}
    return out
