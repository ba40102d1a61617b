"""The cost terms that score a fitted segment hypothesis (chi-square-like units).

A hypothesis costs its weak-perspective residual over the residual variance
(:func:`_sigma2`), plus fixed penalties (in :mod:`.matching`), plus the continuity prior
against predicted neighbour poses (:class:`_Prior`, :func:`_prior_cost`) and the
anatomical head prior on the segment axis (:func:`_head_cost`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stent_instantiation.classify.config import ClassifierConfig
from stent_instantiation.classify.weak_perspective import _Fit


@dataclass
class _Prior:
    """Pose priors for a batch of ``B`` predicted segments, ``K`` prior poses each.

    Attributes:
        R: ``(B, K, 3, 3)`` prior rotations, segment -> X-ray source frame.
        t: ``(B, K, 3)`` prior translations (mm).
        valid: ``(B, K)`` bool, which priors apply.
        swing_sigma_rad: ``(K,)`` standard deviation of the tilt of the segment axis.
        twist_sigma_rad: ``(K,)`` standard deviation of the rotation about the axis.
        centre_sigma_px: ``(K,)`` standard deviation of the segment centre's image
            position (fx-pixels).
        scale_sigma: ``(K,)`` standard deviation of the log image scale.
    """

    R: np.ndarray
    t: np.ndarray
    valid: np.ndarray
    swing_sigma_rad: np.ndarray
    twist_sigma_rad: np.ndarray
    centre_sigma_px: np.ndarray
    scale_sigma: np.ndarray

    def rows(self, index: np.ndarray) -> _Prior:
        """The priors of the requests ``index`` (integer array into ``B``)."""
        return _Prior(
            self.R[index],
            self.t[index],
            self.valid[index],
            self.swing_sigma_rad,
            self.twist_sigma_rad,
            self.centre_sigma_px,
            self.scale_sigma,
        )


def _prior_cost(fit: _Fit, prior: _Prior | None, fx: float) -> np.ndarray:
    """Continuity cost of fits ``(B, M)`` against the priors ``(B, K)`` (summed over K).

    The relative rotation ``Q = R_prior^T R`` is split into swing (the tilt of the
    segment axis, ``arccos Q_zz``) and twist (rotation about the axis,
    ``2 atan2(Q_yx - Q_xy, 1 + tr Q)``): bending between neighbours is much larger
    than twist, and twist is what tells one marker type from another.
    """
    if prior is None:
        return np.zeros(fit.scale.shape)
    total = np.zeros(fit.scale.shape)
    for j in range(prior.valid.shape[1]):
        v = prior.valid[:, j]
        if not v.any():
            continue
        Rp = prior.R[:, j]
        tp = prior.t[:, j]
        Q = np.swapaxes(Rp, -1, -2)[:, None] @ fit.R  # (B, M, 3, 3)
        swing = np.arccos(np.clip(Q[..., 2, 2], -1.0, 1.0))
        twist = 2.0 * np.arctan2(
            Q[..., 1, 0] - Q[..., 0, 1], 1.0 + Q[..., 0, 0] + Q[..., 1, 1] + Q[..., 2, 2]
        )
        zp = np.maximum(tp[:, 2], 1e-6)
        cp = fx * tp[:, :2] / zp[:, None]
        dc = fit.centre - cp[:, None, :]
        ds = np.log(np.maximum(fit.scale, 1e-9) / (fx / zp)[:, None])
        c = (
            (swing / prior.swing_sigma_rad[j]) ** 2
            + (twist / prior.twist_sigma_rad[j]) ** 2
            + (dc[..., 0] ** 2 + dc[..., 1] ** 2) / prior.centre_sigma_px[j] ** 2
            + (ds / prior.scale_sigma[j]) ** 2
        )
        total += np.where(v[:, None], c, 0.0)
    return total


def _head_cost(R: np.ndarray, head: np.ndarray | None, cfg: ClassifierConfig) -> np.ndarray:
    """Cost of segment axes ``R[..., :, 2]`` pointing away from the patient's head.

    Distal to proximal runs toward the head for aortic and iliac grafts; an axis more
    than ``head_max_angle_deg`` from the head direction costs
    ``((angle - max) / head_sigma_deg)²``. ``head`` None: no cost.
    """
    if head is None:
        return np.zeros(R.shape[:-2])
    c = np.clip(R[..., :, 2] @ head, -1.0, 1.0)
    ang = np.degrees(np.arccos(c))
    over = np.maximum(ang - cfg.head_max_angle_deg, 0.0)
    return (over / cfg.head_sigma_deg) ** 2


def _evidence_cost(det: np.ndarray, det_cost: np.ndarray | None) -> np.ndarray:
    """Per-detection evidence cost of assignments ``det (..., m)`` (-1: missing).

    ``det_cost (N, m)`` is the cost of detection ``d`` explaining marker type ``k`` (the
    shape and score evidence of :func:`_detection_costs`); missing types cost nothing
    here (they pay ``missing_cost``). None: zeros.
    """
    if det_cost is None:
        return np.zeros(det.shape[:-1])
    m = det.shape[-1]
    c = det_cost[np.maximum(det, 0), np.arange(m)]
    return np.where(det >= 0, c, 0.0).sum(-1)


def _detection_costs(
    n_det: int,
    shape_ids: np.ndarray,
    n_shapes: int,
    shape_probs: np.ndarray | None,
    scores: np.ndarray | None,
    n_markers: int,
    cfg: ClassifierConfig,
) -> np.ndarray | None:
    """``(N, m)`` cost of detection ``d`` explaining marker type ``k``, or None.

    Shape evidence: ``-shape_weight log(K p[d, shape(k)])``, the log-likelihood ratio of
    "type ``k``" against a detection of no particular shape (``1 / K`` each), clipped to
    ``[-log K, shape_max_cost]``. Score evidence (the same for every type):
    ``-score_weight (logit s_d - logit s_ref)`` clipped to ``+-score_max_cost``, with
    ``s_ref`` the median score of the ``n_markers`` best-scoring detections (a
    marker-like score is free, a low one costs, whatever the detector's scale; scores
    outside (0, 1) are replaced by their rank quantiles first). Shape evidence is
    used only when the design's types have distinct shapes and the probabilities are
    given; score evidence only when scores are given and ``score_weight > 0``.

    Args:
        n_det: number of detections ``N``.
        shape_ids: ``(m,)`` shape class id of each marker type.
        n_shapes: ``K``, the number of shape classes.
        shape_probs: ``(N, K)`` shape probabilities per detection, or None.
        scores: ``(N,)`` detection scores, or None.
        n_markers: the design's marker count (``n x m``).
        cfg: weights and clips.
    """
    m = len(shape_ids)
    out = None
    if shape_probs is not None and cfg.shape_weight > 0:
        p = np.clip(shape_probs[:, shape_ids] * n_shapes, 1e-12, None)
        c = np.clip(-np.log(p), -np.log(n_shapes), cfg.shape_max_cost)
        out = cfg.shape_weight * c
    if scores is not None and cfg.score_weight > 0 and n_det:
        s = np.asarray(scores, float)
        if s.min() < 0.0 or s.max() > 1.0:
            s = (np.argsort(np.argsort(s)) + 0.5) / n_det
        s = np.clip(s, 1e-4, 1.0 - 1e-4)
        top = np.sort(s)[::-1][: max(1, min(n_det, n_markers))]
        ref = float(np.median(top))
        logit = np.log(s / (1.0 - s)) - np.log(ref / (1.0 - ref))
        c1 = np.clip(-cfg.score_weight * logit, -cfg.score_max_cost, cfg.score_max_cost)
        out = (0.0 if out is None else out) + np.repeat(c1[:, None], m, axis=1)
    return out


def _sigma2(scale: np.ndarray, cfg: ClassifierConfig) -> np.ndarray:
    """Per-coordinate residual variance (px²) at image scale ``scale`` (px/mm)."""
    return cfg.noise_px**2 + (scale * cfg.drift_mm) ** 2
