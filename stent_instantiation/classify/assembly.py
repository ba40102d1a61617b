"""Assembly of the result: every segment's status, confidence and labels.

:func:`_status` turns one segment's margin and reprojection RMS into ``ok`` /
``ambiguous`` / ``failed`` with a confidence; :func:`_assemble` builds the
:class:`~stent_instantiation.classify.results.Classification`; :func:`_neighbour_rule`
keeps ``ok`` only inside runs of three ``ok`` segments.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from stent_instantiation.classify.calibration import (
    CalibrationModel,
    segment_features,
    shipped_model,
)
from stent_instantiation.classify.config import ClassifierConfig
from stent_instantiation.classify.drift_check import frame_chi2
from stent_instantiation.classify.frame import _Frame
from stent_instantiation.classify.results import Classification, SegmentAssignment
from stent_instantiation.classify.selection import _Verified
from stent_instantiation.pose.status import SegmentStatus, cap_ambiguous


def _status(
    cfg: ClassifierConfig,
    n_markers: int,
    margin: float,
    rms: float,
    pose_reason: str,
    reason: str,
    index_unique: bool,
) -> tuple[SegmentStatus, float, str]:
    """Status, confidence and reason of one segment from its margin and RMS.

    ``failed`` (confidence 0) with fewer than 4 markers, no pose or an RMS over
    ``max_rms_px``; else the confidence is ``(1 - 2^(-margin / ambiguity_margin))``
    times an RMS factor (1 up to ``ok_rms_px``, 0 at ``max_rms_px``), a quarter of it
    when the chain offset is undetermined, and any doubt (``reason``, a small margin, a
    large RMS, the offset) makes it ``ambiguous`` with the confidence capped.

    Args:
        cfg: configuration.
        n_markers: marker types with a detection.
        margin: chain-DP margin (inf: no alternative).
        rms: reprojection RMS of the pose (px; NaN: none).
        pose_reason: why the pose failed ("" when it did not).
        reason: doubts noticed during selection ("" when none).
        index_unique: whether the chain's index offset is determined.
    """
    if n_markers < 4:
        return SegmentStatus.FAILED, 0.0, reason or "fewer than 4 markers matched"
    if pose_reason:
        return SegmentStatus.FAILED, 0.0, pose_reason
    if not rms <= cfg.max_rms_px:
        return SegmentStatus.FAILED, 0.0, f"reprojection RMS {rms:.2f} px > {cfg.max_rms_px} px"
    c_margin = (
        1.0 - 0.5 ** (max(margin, 0.0) / cfg.ambiguity_margin) if np.isfinite(margin) else 1.0
    )
    c_rms = (
        1.0
        if rms <= cfg.ok_rms_px
        else max(0.0, 1.0 - (rms - cfg.ok_rms_px) / (cfg.max_rms_px - cfg.ok_rms_px + 1e-9))
    )
    conf = c_margin * c_rms * (1.0 if index_unique else 0.25)
    reasons = []
    if reason:
        reasons.append(reason)
    if margin < cfg.ambiguity_margin:
        reasons.append(f"another assignment is almost as good (margin {margin:.1f})")
    if rms > cfg.ok_rms_px:
        reasons.append(f"reprojection RMS {rms:.2f} px > {cfg.ok_rms_px} px")
    if not index_unique:
        reasons.append("segment index offset of the chain undetermined")
    if reasons:
        return SegmentStatus.AMBIGUOUS, float(cap_ambiguous(conf)), "; ".join(reasons)
    return SegmentStatus.OK, float(conf), ""


def _assemble(
    frame: _Frame,
    ver: dict[int, _Verified],
    poses: dict[int, tuple[np.ndarray, np.ndarray, float, str]],
    index_unique: bool,
    timings: dict[str, float],
    warm: bool,
) -> Classification:
    """The frame's :class:`Classification` from the chosen assignments and their poses.

    A segment without a chosen assignment is ``failed`` ("no markers matched"); a
    failed segment's pose is NaN and its detections keep no label. Each kept detection
    is labelled with the lowest marker type that uses it.

    Args:
        frame: the frame.
        ver: chosen assignment per found segment.
        poses: ``(R, t, rms_px, failure reason)`` per posed segment.
        index_unique: whether the chain's index offset is determined.
        timings: the stage times (ms), stored as they are (and added to later).
        warm: whether the result came from a warm start.
    """
    model, cfg = frame.model, frame.cfg
    segments = []
    labels = np.full((frame.N, 2), -1, dtype=np.int64)
    nan3 = np.full(3, np.nan)
    for i in range(model.n):
        v = ver.get(i)
        if v is None:
            segments.append(_failed_segment(i, model.m, "no markers matched"))
            continue
        nm = int((v.det >= 0).sum())
        R, t, rms, preason = poses.get(i, (np.full((3, 3), np.nan), nan3.copy(), float("nan"), ""))
        status, conf, reason = _status(cfg, nm, v.margin, rms, preason, v.reason, index_unique)
        det = v.det.copy()
        if status == SegmentStatus.FAILED:
            R, t, rms = np.full((3, 3), np.nan), nan3.copy(), float("nan")
        segments.append(SegmentAssignment(i, det, status, conf, R, t, rms, nm, v.margin, reason))
        if status != SegmentStatus.FAILED:
            for k in range(model.m - 1, -1, -1):
                if det[k] >= 0:
                    labels[det[k]] = (i, k)
    nm_map = {i: int((v.det >= 0).sum()) for i, v in ver.items()}
    chi2 = frame_chi2(poses, nm_map, frame.fx, frame.check_cfg)
    features = _features(frame, ver, segments, labels, index_unique, warm, chi2)
    kind = "plain" if frame.shape_probs is None else "shape"
    model = shipped_model(kind) if cfg.calibrated else None
    if model is not None:
        segments = _calibrated(segments, model.probability(features), model, cfg, frame.widened)
    elif cfg.ok_needs_neighbours:
        segments = _neighbour_rule(segments)
    return Classification(
        tuple(segments), labels, timings, warm, index_unique, features, frame.widened
    )


def _features(
    frame: _Frame,
    ver: dict[int, _Verified],
    segments: list[SegmentAssignment],
    labels: np.ndarray,
    index_unique: bool,
    warm: bool,
    drift_chi2: float,
) -> np.ndarray:
    """``(n, F)`` the confidence model's features of every segment (NaN: not posed).

    ``drift_chi2``: the frame's reduced chi-square under the configured noise model
    (:func:`~.drift_check.frame_chi2`).
    """
    model, cfg = frame.model, frame.cfg
    n = model.n
    posed = np.array([s.status != SegmentStatus.FAILED for s in segments])
    margin = np.array([s.margin if p else 0.0 for s, p in zip(segments, posed, strict=True)])
    rms = np.array([s.reprojection_rms_px for s in segments]) / cfg.ok_rms_px
    nm = np.array([s.n_markers for s in segments])
    reasons = [ver[i].reason if i in ver else "" for i in range(n)]
    shared = np.array(["claimed by two" in r for r in reasons])
    near = np.array(["unexplained detection" in r for r in reasons])
    unary = np.array([ver[i].cost if i in ver else 0.0 for i in range(n)])
    evidence = np.zeros(n)
    if frame.det_cost is not None:
        for i, s in enumerate(segments):
            k = np.flatnonzero(s.detections >= 0)
            if posed[i] and k.size:
                evidence[i] = float(frame.det_cost[s.detections[k], k].mean())
    explained = int((labels[:, 0] >= 0).sum())
    clutter = (frame.N - explained) / float(n * model.m)
    return segment_features(
        margin,
        rms,
        nm,
        shared,
        near,
        posed,
        unary,
        evidence,
        not index_unique,
        clutter,
        warm,
        drift_chi2,
        frame.widened,
    )


def _calibrated(
    segments: list[SegmentAssignment],
    p: np.ndarray,
    model: CalibrationModel,
    cfg: ClassifierConfig,
    widened: bool = False,
) -> list[SegmentAssignment]:
    """Statuses and confidences from the calibrated probabilities ``p (n,)``.

    A posed segment is ``ok`` iff ``p >= ok_probability`` (the config's, else the
    model's), ``failed`` if ``p < fail_probability`` in a frame the drift check classified
    with the wide model (``widened``), else ``ambiguous``; its confidence is ``p``
    (capped below 0.5 when ``ambiguous``; a ``failed`` one has no pose and confidence 0).
    """
    tau = cfg.ok_probability if cfg.ok_probability is not None else model.ok_probability
    out = []
    for s, pi in zip(segments, p, strict=True):
        if s.status == SegmentStatus.FAILED or not np.isfinite(pi):
            out.append(s)
            continue
        if pi >= tau:
            out.append(
                replace(
                    s, status=SegmentStatus.OK, confidence=float(pi), reason="", p_right=float(pi)
                )
            )
        elif widened and pi < cfg.fail_probability:
            note = (
                f"calibrated P(right) {pi:.3f} < {cfg.fail_probability:g}: almost surely "
                "wrong (wide drift model)"
            )
            reason = f"{note}; {s.reason}" if s.reason else note
            out.append(
                replace(_failed_segment(s.index, len(s.detections), reason), p_right=float(pi))
            )
        else:
            note = f"calibrated P(right) {pi:.3f} < {tau:.3f}"
            reason = f"{note}; {s.reason}" if s.reason else note
            out.append(
                replace(
                    s,
                    status=SegmentStatus.AMBIGUOUS,
                    confidence=float(cap_ambiguous(pi)),
                    reason=reason,
                    p_right=float(pi),
                )
            )
    return out


def _neighbour_rule(segments: list[SegmentAssignment]) -> list[SegmentAssignment]:
    """Downgrade an ``ok`` segment that is not inside a run of three ``ok`` segments.

    One pass, on the statuses each segment gets from its own margin and RMS.

    Wrong assignments come in runs along the chain (a chain read one or two segments
    off, or relabelled by a pattern alias): each segment of such a run can have a large
    margin, because its alternative -- the whole run moved at once -- is not a
    single-segment change. A segment is only trusted when the chain agrees around it:
    the window of three consecutive segments centred on it (moved inward at the ends
    of the graft, so every segment needs the same support) must be ``ok``.
    """
    n = len(segments)
    ok = np.array([s.status == SegmentStatus.OK for s in segments])
    if n < 3:
        return segments
    out = []
    for i, s in enumerate(segments):
        lo = min(max(i - 1, 0), n - 3)
        if ok[i] and not ok[lo : lo + 3].all():
            note = "a neighbouring segment is ambiguous or failed"
            s = replace(
                s,
                status=SegmentStatus.AMBIGUOUS,
                confidence=cap_ambiguous(s.confidence),
                reason=note,
            )
        out.append(s)
    return out


def _failed_segment(index: int, m: int, reason: str) -> SegmentAssignment:
    """A ``failed`` segment with no markers, NaN pose and ``reason``."""
    return SegmentAssignment(
        index,
        np.full(m, -1, dtype=np.int64),
        SegmentStatus.FAILED,
        0.0,
        np.full((3, 3), np.nan),
        np.full(3, np.nan),
        float("nan"),
        0,
        0.0,
        reason,
    )


def _all_failed(frame: _Frame, reason: str, timings: dict[str, float]) -> Classification:
    """Every segment ``failed`` with ``reason``, no detection labelled."""
    model = frame.model
    segs = tuple(_failed_segment(i, model.m, reason) for i in range(model.n))
    return Classification(segs, np.full((frame.N, 2), -1, dtype=np.int64), timings, False, False)
