"""The confidence model: per-segment features -> P(the segment's assignment is right).

A segment's chain-DP margin alone is a poor confidence: its scale depends on the noise
model, and a wrong run of segments can have large margins each. This module maps a few
features of a segment, its neighbours and its frame (:data:`FEATURES`,
:func:`segment_features`) to the probability that its assignment is right with a
logistic model, fitted on simulated frames whose seeds are disjoint from the
evaluation's (``python -m stent_instantiation.evaluation.calibration_fit``, which writes
the coefficients to :mod:`.calibration_table`). There are two models, one for frames
without shape evidence (``"plain"``) and one for frames with shape probabilities
(``"shape"``, shape-coded designs): the features mean different things with and without
a type term in the costs. A segment is ``ok`` iff that probability is at least a
threshold chosen on the fitting set for at most 0.1 % wrong ``ok`` segments
(``ClassifierConfig.ok_probability`` overrides it).

Pure numpy; nothing here is random.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import pairwise

import numpy as np

#: The features, in the column order of :func:`segment_features` (all dimensionless):
#: ``margin`` chain-DP margin / 10 (capped at 5; no alternative: 5); ``log_margin``
#: log(1 + margin); ``rms`` reprojection RMS / ok_rms_px (capped at 3); ``four``
#: 1 with 4 markers; ``shared`` a detection claimed by two segments; ``near_free`` an
#: unexplained detection where a missing marker should be; ``nb_margin`` the smaller
#: capped margin of the neighbouring segments (0 for a neighbour not found);
#: ``nb_missing`` share of neighbours not found; ``offset`` chain offset undetermined;
#: ``unary`` the segment's own fit cost / 10 (capped at 10); ``clutter`` detections no
#: segment explains / the design's marker count; ``found`` share of segments found;
#: ``evidence`` mean shape/score evidence cost of its detections (0 without);
#: ``warm`` warm started; ``frame_rms`` and ``frame_unary`` the means of ``rms`` and
#: ``unary`` over the frame's found segments (a frame whose markers drift more than the
#: noise model assumes has every margin inflated); ``margin_x_frame_rms`` their product
#: with ``margin``; ``drift_chi2`` the frame's reduced chi-square under the configured
#: noise model (:func:`~.drift_check.frame_chi2`, capped at 5; 5 when none);
#: ``widened`` the result is the drift check's wider model's; ``m_*`` one-hot bins of
#: the margin (it is not monotone: a margin over the missing-marker cost means no
#: alternative was found, rarely a good sign).
FEATURES: tuple[str, ...] = (
    "margin",
    "log_margin",
    "rms",
    "four",
    "shared",
    "near_free",
    "nb_margin",
    "nb_missing",
    "offset",
    "unary",
    "clutter",
    "found",
    "evidence",
    "warm",
    "frame_rms",
    "frame_unary",
    "margin_x_frame_rms",
    "drift_chi2",
    "widened",
    "m_0_2",
    "m_2_5",
    "m_5_10",
    "m_10_14",
    "m_14_18",
    "m_18_22",
)
_MARGIN_CAP = 50.0
#: Edges of the one-hot margin bins (the last bin, over 22, is left out: the baseline).
_MARGIN_BINS = (0.0, 2.0, 5.0, 10.0, 14.0, 18.0, 22.0)


@dataclass(frozen=True)
class CalibrationModel:
    """A fitted logistic confidence model.

    Attributes:
        features: the feature names, :data:`FEATURES` order.
        mean: ``(F,)`` feature means used to standardise.
        scale: ``(F,)`` feature scales used to standardise.
        weights: ``(F,)`` logistic weights on the standardised features.
        bias: logistic intercept.
        ok_probability: the ``ok`` threshold chosen on the fitting set.
        source: how it was made (command, seed, sizes).
    """

    features: tuple[str, ...]
    mean: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    bias: float
    ok_probability: float
    source: str = ""

    def probability(self, x: np.ndarray) -> np.ndarray:
        """``(S,)`` P(right) of feature rows ``x (S, F)`` (NaN rows give NaN)."""
        z = ((np.asarray(x, float) - self.mean) / self.scale) @ self.weights + self.bias
        return 1.0 / (1.0 + np.exp(-np.clip(z, -40.0, 40.0)))


def segment_features(
    margin: np.ndarray,
    rms_ratio: np.ndarray,
    n_markers: np.ndarray,
    shared: np.ndarray,
    near_free: np.ndarray,
    found: np.ndarray,
    unary: np.ndarray,
    evidence: np.ndarray,
    offset_undetermined: bool,
    clutter: float,
    warm: bool,
    drift_chi2: float = float("nan"),
    widened: bool = False,
) -> np.ndarray:
    """``(n, F)`` features (:data:`FEATURES`) of a frame's ``n`` segments.

    Args:
        margin: ``(n,)`` chain-DP margins (inf: no alternative).
        rms_ratio: ``(n,)`` reprojection RMS / ``ok_rms_px`` (NaN: no pose).
        n_markers: ``(n,)`` marker types with a detection.
        shared: ``(n,)`` bool, a detection claimed by two segments.
        near_free: ``(n,)`` bool, an unexplained detection near a missing marker.
        found: ``(n,)`` bool, the segment has a chosen assignment.
        unary: ``(n,)`` the chosen assignment's own cost.
        evidence: ``(n,)`` mean evidence cost of its detections (0: none given).
        offset_undetermined: the chain's index offset is undetermined.
        clutter: unexplained detections over the design's marker count.
        warm: the frame was warm started.
        drift_chi2: the frame's reduced chi-square under the configured noise model
            (NaN: none).
        widened: the result is the drift check's wider model's.

    Rows of segments not found are NaN.
    """
    n = len(margin)
    mg = np.where(
        np.isfinite(margin), np.minimum(np.maximum(margin, 0.0), _MARGIN_CAP), _MARGIN_CAP
    )
    mg = np.where(found, mg, 0.0)
    nb_margin = np.zeros(n)
    nb_missing = np.zeros(n)
    for i in range(n):
        nbs = [j for j in (i - 1, i + 1) if 0 <= j < n]
        if not nbs:
            nb_margin[i] = _MARGIN_CAP / 10.0
            continue
        nb_margin[i] = min(mg[j] for j in nbs) / 10.0
        nb_missing[i] = sum(not found[j] for j in nbs) / len(nbs)
    rms_c = np.minimum(np.nan_to_num(rms_ratio, nan=3.0), 3.0)
    unary_c = np.minimum(np.maximum(unary, 0.0), 100.0) / 10.0
    frame_rms = float(rms_c[found].mean()) if found.any() else 3.0
    frame_unary = float(unary_c[found].mean()) if found.any() else 10.0
    bins = [((mg >= lo) & (mg < hi)).astype(float) for lo, hi in pairwise(_MARGIN_BINS)]
    x = np.column_stack(
        [
            mg / 10.0,
            np.log1p(mg),
            rms_c,
            (n_markers < 5).astype(float),
            shared.astype(float),
            near_free.astype(float),
            nb_margin,
            nb_missing,
            np.full(n, float(offset_undetermined)),
            unary_c,
            np.full(n, min(clutter, 5.0)),
            np.full(n, float(found.mean()) if n else 0.0),
            evidence,
            np.full(n, float(warm)),
            np.full(n, frame_rms),
            np.full(n, frame_unary),
            mg / 10.0 * frame_rms,
            np.full(n, min(drift_chi2, 5.0) if math.isfinite(drift_chi2) else 5.0),
            np.full(n, float(widened)),
            *bins,
        ]
    )
    x[~found] = np.nan
    return x


def fit_logistic(
    x: np.ndarray, y: np.ndarray, l2: float = 1e-2, iterations: int = 50
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Logistic regression by Newton's method (IRLS) with an L2 penalty.

    Args:
        x: ``(S, F)`` feature rows (finite).
        y: ``(S,)`` 1 right, 0 wrong.
        l2: ridge penalty on the standardised weights (not the bias).
        iterations: Newton steps at most.

    Returns:
        ``(mean (F,), scale (F,), weights (F,), bias)``.

    Raises:
        ValueError: bad shapes, non-finite rows, or only one class.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if x.ndim != 2 or y.shape != (x.shape[0],) or not np.isfinite(x).all():
        raise ValueError(f"x must be (S, F) finite and y (S,), got {x.shape} and {y.shape}")
    if y.min() == y.max():
        raise ValueError("fit_logistic needs both right and wrong segments")
    mean = x.mean(0)
    scale = x.std(0)
    scale = np.where(scale > 1e-9, scale, 1.0)
    z = (x - mean) / scale
    A = np.column_stack([z, np.ones(len(z))])
    w = np.zeros(A.shape[1])
    reg = np.full(A.shape[1], l2 * len(z))
    reg[-1] = 0.0
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-np.clip(A @ w, -40.0, 40.0)))
        g = A.T @ (p - y) + reg * w
        H = (A * (p * (1.0 - p))[:, None]).T @ A + np.diag(reg + 1e-9)
        step = np.linalg.solve(H, g)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return mean, scale, w[:-1], float(w[-1])


def choose_threshold(p: np.ndarray, y: np.ndarray, max_wrong_ok: float = 0.001) -> float:
    """The smallest probability threshold with at most ``max_wrong_ok`` wrong ``ok``.

    Counted on ``p (S,)`` with truths ``y (S,)``, as a share of the ``ok`` segments.
    With one wrong ``ok`` segment allowed only when the set is large enough for it
    (``floor(max_wrong_ok x |ok|)``); at least 0.5.
    """
    order = np.argsort(-p, kind="stable")
    ps, ys = p[order], y[order]
    wrong = np.cumsum(ys < 0.5)
    count = np.arange(1, len(ps) + 1)
    good = wrong <= np.floor(max_wrong_ok * count)
    # The longest prefix that is good, cut between distinct probabilities.
    best = 0.5
    for k in np.flatnonzero(good)[::-1]:
        if k + 1 < len(ps) and ps[k + 1] == ps[k]:
            continue
        best = max(0.5, float(ps[k]))
        break
    else:
        best = 1.0
    return best if math.isfinite(best) else 1.0


#: The two shipped models: frames without shape evidence, and with it (shape-coded).
MODEL_KINDS: tuple[str, ...] = ("plain", "shape")


def load_model(kind: str = "plain") -> CalibrationModel | None:
    """The shipped model of ``kind`` (:data:`MODEL_KINDS`), or None.

    None when :mod:`.calibration_table` holds none for these :data:`FEATURES`.

    Raises:
        ValueError: unknown ``kind``.
    """
    from stent_instantiation.classify import calibration_table as t

    if kind not in MODEL_KINDS:
        raise ValueError(f"kind must be one of {MODEL_KINDS}, got {kind!r}")
    if tuple(t.FEATURES) != FEATURES or kind not in t.MODELS:
        return None
    c = t.MODELS[kind]
    return CalibrationModel(
        FEATURES,
        np.asarray(c["mean"], float),
        np.asarray(c["scale"], float),
        np.asarray(c["weights"], float),
        float(c["bias"]),
        float(c["ok_probability"]),
        t.SOURCE,
    )


_CACHE: dict[str, CalibrationModel | None] = {}


def shipped_model(kind: str = "plain") -> CalibrationModel | None:
    """:func:`load_model`, loaded once per kind."""
    if kind not in _CACHE:
        _CACHE[kind] = load_model(kind)
    return _CACHE[kind]
