"""Automatic marker classification: the entry point :func:`classify_markers`.

The reference paper (Zhou et al., §II-D) classified the segmented markers by hand: into
the five types of the per-segment pattern, then into stent segments by their vertical
position. This module does it automatically, gives every segment a status and a
confidence, and flags an assignment it cannot defend ``ambiguous`` or ``failed``.
``docs/classification.md`` describes the method and its numbers; in short (the module
of each step in brackets):

1. **Seeds.** At both ends of the detection cloud (along its principal axis) every
   set of ``m`` markers on the ``seed_window`` detections around the extreme detection
   (``m`` distinct detections, or ``m - 1`` with one explaining two merged markers) is
   tested in every order: first the pattern's affine dependency (``Σ w_k x_k = 0`` for
   any affine camera; two matrix products score them all), then how close the affine
   camera is to a scaled orthographic one, then a weak-perspective fit; the best are
   ranked by their fit plus a cheap look-ahead at the neighbouring segments
   [:mod:`.seeds`, fits in :mod:`.weak_perspective`, pattern tables in :mod:`.pattern`].
2. **Chain growth.** From each seed the neighbouring segments are predicted (the
   design's centre spacing along the axis, a damped extrapolation of the bend and
   twist), the markers matched ICP-style (common shift, in-plane similarity, nearest
   detections, weak-perspective fit, again) and scored with continuity priors; after
   the first step only the best ``beam_width`` chains grow on [:mod:`.chains`,
   :mod:`.matching`, costs in :mod:`.costs`].
3. **Chain DP.** Around every chain segment (at every index offset a short chain
   allows) the assignment and its local alternatives -- a marker moved to its
   second-nearest detection, left missing, or swapped with another marker -- are pooled
   per segment index, each scored by its own fit only; a Viterbi pass over the segment
   indices adds the pairwise continuity cost (axis swing, twist, centre spacing, scale,
   shared detections) and a "not found" state; min-marginals give every segment's
   margin to its best alternative *given the rest of the chain*. One more pass re-matches
   around the choice and its neighbours' predictions (repairs, gap filling), and one
   exhaustive local search around the same poses (every combination of each marker's
   nearest detections, or missing), each followed by the DP [:mod:`.pools`,
   :mod:`.chain_dp`, :mod:`.selection`].
4. **Poses and flags.** The chosen assignments' poses are solved by RPnP
   (:func:`~stent_instantiation.pose.rpnp_batch`, refined; warm started, by
   Gauss-Newton from the fit); a segment is ``ok`` iff the calibrated probability that
   it is right (a logistic model of its margin, RMS, neighbours, evidence and frame,
   fitted on simulated frames) reaches the model's threshold [:mod:`.poses`,
   :mod:`.assembly`, :mod:`.calibration`]; with ``calibrated=False``, the margin rule
   of earlier versions (a margin of at least ``ambiguity_margin``, a small RMS, inside
   a run of three such segments).

Detection scores and shape probabilities, when given, are evidence in every cost
(:func:`~.costs._detection_costs`): a log-likelihood term per detection and type.

Warm start: the previous frame's poses replace steps 1-2.

Coordinates: detections are pixels ``(u, v)``; internally ``q = (u - cu, (v - cv) fx / fy)``
(pixels in units of ``fx``, principal point at 0), so that ``q = fx X_xy / X_z`` for a point
``X`` of the X-ray source frame. Poses ``R, t`` map the segment frame to the X-ray source
frame (``p_cam = R p_seg + t``, mm). Costs are chi-square-like: squared residuals over
``sigma^2`` plus fixed penalties (missing marker, merged detection, missing segment).
"""

from __future__ import annotations

import math

import numpy as np

from stent_instantiation.classify.assembly import _all_failed, _assemble
from stent_instantiation.classify.chains import _grow
from stent_instantiation.classify.config import ClassificationError, ClassifierConfig
from stent_instantiation.classify.costs import _detection_costs
from stent_instantiation.classify.drift_check import frame_chi2
from stent_instantiation.classify.frame import _Frame
from stent_instantiation.classify.inputs import _check_inputs, _check_shape_probs
from stent_instantiation.classify.pattern import _model
from stent_instantiation.classify.poses import _solve_poses
from stent_instantiation.classify.results import Classification
from stent_instantiation.classify.seeds import _make_seeds
from stent_instantiation.classify.selection import _select, _Verified
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.geometry.design import Design
from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.stopwatch import Stopwatch

__all__ = ["classify_markers"]


def classify_markers(
    design: Design,
    carm: CArm,
    uv_px: np.ndarray,
    scores: np.ndarray | None = None,
    *,
    previous: Classification | None = None,
    config: ClassifierConfig | None = None,
    known: np.ndarray | None = None,
    shape_probs: np.ndarray | None = None,
) -> Classification:
    """Assign detected marker centres to (segment, marker type) and solve segment poses.

    Args:
        design: the stent graft design (its marker pattern is the same on every segment).
        carm: the C-arm geometry of the frame (intrinsics; the view angles give the
            head direction of the head prior).
        uv_px: ``(N, 2)`` detected marker centres (pixels, column/row).
        scores: optional ``(N,)`` detection scores (higher: more marker-like): evidence
            in the costs (``score_weight``), never a hard filter.
        previous: the previous frame's result, for a warm start (its segment poses
            predict this frame's markers); falls back to a cold start when they do not.
        config: thresholds (default :class:`ClassifierConfig`).
        known: optional ``(N, 2)`` int, ``(segment, type)`` already known per detection,
            ``(-1, -1)`` unknown. All known: the poses are solved from them and flagged;
            some known: they are kept and the rest classified around them.
        shape_probs: optional ``(N, K)`` probabilities of each detection's shape over
            :data:`~stent_instantiation.geometry.marker_shapes.MARKER_SHAPES` (rows are
            normalised); a type log-likelihood term in the costs (``shape_weight``):
            on a shape-coded design it names the type of each detection.

    Returns:
        :class:`Classification`; fewer than 4 detections give every segment ``failed``.
        Its ``timings_ms`` holds ``seeds``, ``growth``, ``verify``, ``pose`` and
        ``total`` (and ``warm`` when a warm start was tried).

    Raises:
        ClassificationError: bad shapes, non-finite values, labels out of range or a
            (segment, type) given to two detections.
    """
    sw = Stopwatch()
    with sw.stage("total"):
        cfg = config if config is not None else ClassifierConfig()
        if not isinstance(cfg, ClassifierConfig):
            raise ClassificationError(
                f"config must be a ClassifierConfig, got {type(cfg).__name__}"
            )
        uv, sc, kn = _check_inputs(design, carm, uv_px, scores, known)
        sp = (
            None
            if shape_probs is None
            else _check_shape_probs(shape_probs, uv.shape[0], len(MARKER_SHAPES))
        )
        frame = _Frame(_model(design), carm, uv, cfg, kn)
        frame.det_cost = _detection_costs(
            frame.N,
            np.asarray(design.marker_shape_ids, dtype=np.int64),
            len(MARKER_SHAPES),
            sp,
            sc,
            frame.model.n * frame.model.m,
            frame.cfg,
        )
        frame.shape_probs = sp
        if frame.N < 4:
            return _all_failed(frame, "fewer than 4 detections", sw.ms)
        if kn is not None and (kn[:, 0] >= 0).all():
            return _solve_known(frame, sw)
        if previous is not None:
            with sw.stage("warm"):
                result = _warm(frame, previous, sw)
            if result is not None:
                return result
        return _cold(frame, sw)


def _cold(frame: _Frame, sw: Stopwatch) -> Classification:
    """Cold start: seeds, chain growth, selection, poses (stage times into ``sw``).

    Drift check: when the chosen chain's reduced chi-square under the configured noise
    model exceeds ``drift_check_chi2`` (:func:`~.drift_check.frame_chi2`), the frame is
    classified again with the wider model (``wide_drift_mm`` added) and that result is
    kept when it poses at least as many segments (docs/classification.md, "Drift
    check"); the calibration features record both (``drift_chi2``, ``widened``).
    """
    sw.restart()
    first = _cold_pass(frame, sw)
    cfg = frame.cfg
    if first is None:
        return _all_failed(frame, "no marker pattern found", sw.ms)
    chi2 = _chi2(frame, *first[:2])
    if cfg.wide_drift_mm > 0 and chi2 > cfg.drift_check_chi2:
        wide = frame.widen(cfg.wide_drift_mm)
        second = _cold_pass(wide, sw)
        if second is not None and len(second[1]) >= len(first[1]):
            ver, poses, unique = second
            return _assemble(wide, ver, poses, unique, sw.ms, False)
    ver, poses, unique = first
    return _assemble(frame, ver, poses, unique, sw.ms, False)


def _chi2(frame: _Frame, ver: dict[int, _Verified], poses: dict) -> float:
    """The drift check's reduced chi-square of a frame's chosen chain (configured model)."""
    nm = {i: int((v.det >= 0).sum()) for i, v in ver.items()}
    return frame_chi2(poses, nm, frame.fx, frame.check_cfg)


def _cold_pass(frame: _Frame, sw: Stopwatch) -> tuple[dict[int, _Verified], dict, bool] | None:
    """One cold classification: ``(chosen assignments, poses, offset unique)``, or None.

    The stage times add up in ``sw`` over passes.
    """
    chains = _make_seeds(frame)
    sw.lap("seeds")
    chains = _grow(frame, chains)
    sw.lap("growth")
    if not chains:
        return None
    ver, unique = _select(frame, chains)
    sw.lap("verify")
    poses = _solve_poses(frame, ver, frame.cfg.pose_solver)
    sw.lap("pose")
    return ver, poses, unique


def _solve_known(frame: _Frame, sw: Stopwatch) -> Classification:
    """Every detection labelled: solve the poses (RPnP) and flag them on their RMS."""
    model = frame.model
    ver = {}
    for i in range(model.n):
        det = frame.forced[i]
        if (det >= 0).any():
            ver[i] = _Verified(det.copy(), float("inf"), 0.0, np.eye(3), np.zeros(3))
    with sw.stage("pose"):
        poses = _solve_poses(frame, ver, "rpnp")
    return _assemble(frame, ver, poses, True, sw.ms, False)


def _warm(frame: _Frame, previous: Classification, sw: Stopwatch) -> Classification | None:
    """Warm start from the previous frame's poses; None when it does not suffice.

    The previous ``ok`` and ``ambiguous`` poses replace seeds and growth; fewer than
    ``warm_min_fraction`` of the segments among them, or found around them, fall back.

    Raises:
        ClassificationError: ``previous`` is not a :class:`Classification`.
    """
    model, cfg = frame.model, frame.cfg
    if not isinstance(previous, Classification):
        raise ClassificationError(
            f"previous must be a Classification, got {type(previous).__name__}"
        )
    if len(previous.segments) != model.n:
        return None
    prev = {
        s.index: (np.asarray(s.R, float), np.asarray(s.t, float))
        for s in previous.segments
        if s.status in (SegmentStatus.OK, SegmentStatus.AMBIGUOUS)
        and np.isfinite(s.R).all()
        and np.isfinite(s.t).all()
    }
    if len(prev) < max(1, math.ceil(cfg.warm_min_fraction * model.n)):
        return None
    if previous.wide_drift and cfg.wide_drift_mm > 0:
        frame = frame.widen(cfg.wide_drift_mm)
    ver, _ = _select(frame, [], prev, passes=cfg.warm_refine_passes)
    if len(ver) < max(1, math.ceil(cfg.warm_min_fraction * model.n)):
        return None
    with sw.stage("pose"):
        poses = _solve_poses(frame, ver, cfg.warm_pose_solver)
    return _assemble(frame, ver, poses, True, sw.ms, True)
