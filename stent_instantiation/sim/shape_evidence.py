"""Synthetic shape evidence: what the shape-coded detector would say about each detection.

The no-render evaluation mode (:mod:`stent_instantiation.sim.detections`) builds
detections from the ground truth without an image; for shape-coded designs the classifier
also wants each detection's shape probabilities, the ``(N, K)`` ``shape_probs`` of
:class:`~stent_instantiation.detect.Detections` from the shape classifier. This module
draws them with the statistics of the shipped detector:

1. each detection of true shape ``s`` is *read as* shape ``c`` with probability
   ``confusion[s, c]`` (rows of the network's detection-level confusion matrix,
   :data:`DEFAULT_SHAPE_CONFUSION`);
2. its probability vector is drawn from a Dirichlet distribution peaked at ``c``
   (concentration :data:`BASE_CONCENTRATION` on every shape plus
   :data:`PEAK_CONCENTRATION` on ``c``), and its largest entry swapped to ``c``, so that
   the most probable shape is ``c`` (the confusion of the drawn vectors' most probable
   shapes is ``confusion``) and the mean top probability is the network's;
3. a detection that is not a stent marker (``shape_index`` -1: a false positive or a
   distractor) gets a symmetric Dirichlet(:data:`FALSE_CONCENTRATION`) vector: no shape
   favoured on average, as confident as the network is on its false positives.

The constants were fitted to the shipped shape-coded detector's held-out evaluation
(the plain network and the shape classifier)::

    .venv/bin/python -m stent_instantiation.evaluation.detection --coded \
        --detectors shapes --out runs/eval_coded --seed 0
    .venv/bin/python -m stent_instantiation.sim.shape_evidence \
        runs/eval_coded/detection_shapes.json

(:func:`fit_from_report`; the same numbers come from the ``eval_coded`` folder the
shipping step writes, ``python -m stent_instantiation.train.shape_classifier --ship``).

Shape class ids are the indices of
:data:`~stent_instantiation.geometry.marker_shapes.MARKER_SHAPES`.
"""

from __future__ import annotations

import numpy as np

from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES

#: Detection-level confusion of the shipped shape-coded detector (the plain network and
#: the shape classifier, ``models/marker_shape_classifier.onnx``) on the held-out frames
#: of the three shape-coded grafts (rows: true shape, columns: the shape with the highest
#: probability; rows normalised; order ``MARKER_SHAPES``; 2,529 matched markers): the
#: ``shape_confusion`` of ``detection_shapes.json`` (module docstring). Every shape is
#: read right 91-98 % of the time. (The earlier shapes network with its own shape head
#: read bars right 19 %, the others 71-88 %.)
DEFAULT_SHAPE_CONFUSION = np.array(
    [
        [0.927, 0.010, 0.030, 0.024, 0.010],
        [0.006, 0.978, 0.000, 0.010, 0.006],
        [0.049, 0.002, 0.917, 0.014, 0.018],
        [0.031, 0.010, 0.031, 0.906, 0.022],
        [0.014, 0.002, 0.018, 0.010, 0.957],
    ]
)
#: Dirichlet concentration on every shape (the spread of a probability vector).
BASE_CONCENTRATION = 0.5
#: Extra concentration on the shape a detection is read as (fitted: mean top probability
#: 0.919 of the detector's matched markers).
PEAK_CONCENTRATION = 22.0
#: Dirichlet concentration of a non-marker's vector (fitted: mean top probability 0.828 of
#: the detector's false positives; 0.2 is the fit's lowest value).
FALSE_CONCENTRATION = 0.2


def synthetic_shape_probs(
    shape_index: np.ndarray,
    rng: np.random.Generator,
    confusion: np.ndarray | None = None,
) -> np.ndarray:
    """``(N, K)`` float64 shape probabilities of detections, rows summing to 1.

    Args:
        shape_index: ``(N,)`` int true shape class of each detection (``MARKER_SHAPES``
            index), -1 for a detection that is not a stent marker.
        rng: random generator.
        confusion: ``(K, K)`` rows: true shape, columns: the shape it is read as (each
            row is normalised to sum to 1); None: :data:`DEFAULT_SHAPE_CONFUSION`.

    Raises:
        ValueError: a bad ``confusion`` (not square, negative, a zero row) or a
            ``shape_index`` outside ``-1 .. K - 1``.
    """
    conf = DEFAULT_SHAPE_CONFUSION if confusion is None else np.asarray(confusion, float)
    if conf.ndim != 2 or conf.shape[0] != conf.shape[1] or conf.shape[0] < 2:
        raise ValueError(f"confusion must be a (K, K) matrix with K >= 2, got shape {conf.shape}")
    if not np.all(np.isfinite(conf)) or np.any(conf < 0) or np.any(conf.sum(axis=1) <= 0):
        raise ValueError("confusion must be finite and >= 0 with every row sum > 0")
    k = conf.shape[0]
    idx = np.asarray(shape_index, dtype=np.int64).reshape(-1)
    if idx.size and (idx.min() < -1 or idx.max() >= k):
        raise ValueError(
            f"shape_index must be in -1 .. {k - 1}, got {int(idx.min())} .. {int(idx.max())}"
        )
    rows = conf / conf.sum(axis=1, keepdims=True)
    n = len(idx)
    alpha = np.full((n, k), BASE_CONCENTRATION)
    marker = idx >= 0
    if marker.any():
        cum = np.cumsum(rows[idx[marker]], axis=1)
        u = rng.random(int(marker.sum()))[:, None]
        read = np.minimum((u > cum).sum(axis=1), k - 1)
        alpha[np.flatnonzero(marker), read] += PEAK_CONCENTRATION
    alpha[~marker] = FALSE_CONCENTRATION
    g = rng.gamma(alpha)
    total = g.sum(axis=1, keepdims=True)
    # A row of all-zero draws (only for tiny concentrations) falls back to uniform.
    p = np.where(total > 0, g / np.where(total > 0, total, 1.0), 1.0 / k)
    if marker.any():
        rows_m = np.flatnonzero(marker)
        top = p[rows_m].argmax(axis=1)
        c_val = p[rows_m, read].copy()
        p[rows_m, read] = p[rows_m, top]
        p[rows_m, top] = c_val
    return p


#: The number of shape classes (columns of :func:`synthetic_shape_probs` by default).
N_SHAPES = len(MARKER_SHAPES)


def _mean_top(alpha: np.ndarray, rng: np.random.Generator, n: int = 20000) -> float:
    """Monte-Carlo mean of the largest component of Dirichlet(``alpha``) vectors."""
    g = rng.gamma(np.broadcast_to(alpha, (n, len(alpha))))
    return float((g.max(axis=1) / g.sum(axis=1)).mean())


def fit_from_report(doc: dict, seed: int = 0) -> dict:
    """The constants of this module fitted to a detection evaluation of the shapes network.

    The top probability of a drawn marker vector is the largest entry of a
    Dirichlet(:data:`BASE_CONCENTRATION` + peak on one shape) vector (swapped to the read
    shape), so the peak is fitted to the mean of that largest entry.

    Args:
        doc: ``detection_shapes.json`` of ``python -m stent_instantiation.evaluation.
            detection --coded --detectors shapes`` (its ``overall`` has
            ``shape_confusion``, ``shape_prob_top_mean`` and ``fp_shape_prob_top_mean``).
        seed: Monte-Carlo seed.

    Returns:
        ``{"confusion" (K x K rows normalised), "peak_concentration",
        "false_concentration"}``: the peak concentration whose mean top probability
        (with :data:`BASE_CONCENTRATION`) matches the matched markers', the flat
        concentration whose mean top probability matches the false positives'.
    """
    s = doc["overall"]
    conf = np.asarray(s["shape_confusion"], dtype=float)
    rows = conf / np.maximum(conf.sum(axis=1, keepdims=True), 1.0)
    k = len(rows)
    rng = np.random.default_rng(seed)
    peaks = np.linspace(0.5, 40.0, 80)
    base = np.full(k, BASE_CONCENTRATION)
    tops = [_mean_top(base + np.eye(k)[0] * b, rng) for b in peaks]
    peak = float(peaks[int(np.argmin(np.abs(np.array(tops) - s["shape_prob_top_mean"])))])
    flats = np.linspace(0.2, 20.0, 100)
    fp_top = s.get("fp_shape_prob_top_mean", float("nan"))
    if np.isfinite(fp_top):
        ftops = [_mean_top(np.full(k, a), rng) for a in flats]
        false = float(flats[int(np.argmin(np.abs(np.array(ftops) - fp_top)))])
    else:
        false = FALSE_CONCENTRATION
    return {
        "confusion": rows.round(3).tolist(),
        "peak_concentration": peak,
        "false_concentration": false,
    }


if __name__ == "__main__":  # pragma: no cover - the constants' command
    import json
    import sys

    print(
        json.dumps(
            fit_from_report(json.loads(open(sys.argv[1], encoding="utf-8").read())), indent=1
        )
    )
