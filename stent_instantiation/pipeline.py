"""From 2D marker centres to the whole deployed graft: the per-frame API.

:class:`Instantiator` is what ``stent-instantiation solve`` runs once per frame: classify
the detected marker centres into (segment, type) (:mod:`stent_instantiation.classify`),
take each segment's RPnP pose, then build the shape, mesh, centreline and target paths
(:mod:`stent_instantiation.shape.builder`). A stream is solved by a
:class:`StreamInstantiator`: a per-stream tracker
(:mod:`stent_instantiation.classify.tracking`, docs/tracking.md: lock on, track,
re-verify every frame) in place of the classification, then the same pose and shape
stages. Everything it returns is in the X-ray source frame (``xray_source``), mm.

Nothing implausible gets through: a frame whose detections look like noise is refused
(:mod:`stent_instantiation.classify.noise_frame`, :class:`NoiseFrameError`), detections
too far from any others to be markers are left out of the classification
(:mod:`stent_instantiation.classify.isolated_detections`; labelled ``(-1, -1)``), and every
segment that would be ``ok`` or ``ambiguous`` must have a pose that is physically
possible for the C-arm (:mod:`stent_instantiation.pose.plausibility`), or it is
``failed`` with the reason, before the shape stage and again on the shape stage's poses
(:func:`plausible_shape`, which the ``graft_mesh`` node calls too: the graph publishes
no paths for a frame ``solve`` refuses).

Files are not read or written here: the ``solve`` command's marker input and result
document (DESIGN.md, "Contracts") are :mod:`stent_instantiation.io.markers_json` and
:mod:`stent_instantiation.io.solve_json`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from itertools import pairwise

import numpy as np

from stent_instantiation.classify import (
    Classification,
    ClassifierConfig,
    classify_markers,
)
from stent_instantiation.classify.inputs import MAX_ABS_PX
from stent_instantiation.classify.isolated_detections import (
    IsolatedDetectionsConfig,
    isolated_detections,
    pattern_reach_px,
)
from stent_instantiation.classify.noise_frame import (
    NoiseFrameConfig,
    NoiseFrameError,
    assess_noise_frame,
)
from stent_instantiation.classify.tracking import StreamTracker, TrackerConfig, TrackResult
from stent_instantiation.geometry.carm import CArm, pixels_to_normalized
from stent_instantiation.geometry.design import Design
from stent_instantiation.geometry.mesh import StentGraftMesh, build_mesh
from stent_instantiation.pose.neighbour_prior import NeighbourPriorConfig, check_weak_segments
from stent_instantiation.pose.plausibility import (
    Plausibility,
    PlausibilityConfig,
    segment_plausibility,
)
from stent_instantiation.pose.radial_scale import RadialScaleConfig, estimate_radial_scale
from stent_instantiation.pose.status import SegmentStatus, cap_ambiguous
from stent_instantiation.shape.builder import Shape, ShapeBuilder, ShapeConfig, ShapeError
from stent_instantiation.stopwatch import Stopwatch, elapsed_ms


@dataclass(frozen=True)
class InstantiatorConfig:
    """Options of the noise test, the classification, pose, plausibility and shape stages."""

    classifier: ClassifierConfig = field(default_factory=ClassifierConfig)
    neighbour_prior: NeighbourPriorConfig = field(default_factory=NeighbourPriorConfig)
    radial_scale: RadialScaleConfig = field(default_factory=RadialScaleConfig)
    shape: ShapeConfig = field(default_factory=ShapeConfig)
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)
    noise: NoiseFrameConfig = field(default_factory=NoiseFrameConfig)
    isolated: IsolatedDetectionsConfig = field(default_factory=IsolatedDetectionsConfig)


@dataclass(frozen=True)
class SegmentResult:
    """One segment of an instantiation (camera frame, mm).

    Attributes:
        index: segment index.
        R: ``(3, 3)`` pose rotation, segment frame -> camera frame.
        t: ``(3,)`` pose translation (mm), after the continuity constraints.
        status: ok / ambiguous / failed / interpolated.
        confidence: classification confidence in [0, 1] (0 for interpolated).
        reprojection_rms_px: reprojection RMS of its markers with the published pose
            and radial scale (NaN if none).
        n_markers: markers used for its pose.
        markers_mm: ``(m, 3)`` its design markers placed with the pose and radial
            scale, type order.
        radial_scale: the segment's radial scale (1: as designed; < 1: compressed by
            the vessel), :mod:`stent_instantiation.pose.radial_scale`.
        reason: why the segment is not ``ok`` (the classification's reason, the
            neighbours' re-solve, an implausible pose: "; "-joined), "" when ok.
    """

    index: int
    R: np.ndarray
    t: np.ndarray
    status: SegmentStatus
    confidence: float
    reprojection_rms_px: float
    n_markers: int
    markers_mm: np.ndarray
    radial_scale: float = 1.0
    reason: str = ""


@dataclass(frozen=True)
class Instantiation:
    """The result for one frame (X-ray source frame, mm).

    Attributes:
        segments: one :class:`SegmentResult` per stent segment, design order.
        shape: the whole graft (mesh, centreline, targets; :mod:`stent_instantiation.shape`).
        classification: the markers' (segment, type) and each segment's RPnP pose.
        timings_ms: wall time per stage (``classify_and_pose``, ``refine_poses``,
            ``shape``, ``shape.*`` and ``total``), ms.
    """

    segments: tuple[SegmentResult, ...]
    shape: Shape
    classification: Classification
    timings_ms: dict[str, float]

    @property
    def mesh(self) -> StentGraftMesh:
        """The deployed mesh (camera frame)."""
        return self.shape.mesh


class Instantiator:
    """Per-frame instantiation of one design seen by one C-arm.

    Args:
        design: the stent graft design.
        carm: the C-arm geometry (its intrinsics convert pixels to rays).
        config: stage options.
        reference_mesh: the design's reference mesh (default: built here, once).
    """

    def __init__(
        self,
        design: Design,
        carm: CArm,
        config: InstantiatorConfig | None = None,
        reference_mesh: StentGraftMesh | None = None,
    ) -> None:
        self.design = design
        self.carm = carm
        self.config = config or InstantiatorConfig()
        self.shape_builder = ShapeBuilder(
            design, reference_mesh or build_mesh(design), self.config.shape
        )
        self._markers_local = np.stack(
            [design.segment_markers_local(i) for i in range(len(design.segments))]
        )

    def solve(
        self,
        uv_px: np.ndarray,
        known: np.ndarray | None = None,
        scores: np.ndarray | None = None,
        previous: Instantiation | None = None,
        shape_probs: np.ndarray | None = None,
    ) -> Instantiation:
        """Instantiate the graft from one frame's marker centres.

        First the frame's detections are tested for noise (not when every centre is
        labelled), then classified (without the isolated ones; labelled centres are
        always kept) and posed; every segment that would be ``ok`` or
        ``ambiguous`` must pass the plausibility checks, before the shape stage and again
        with the shape stage's poses, or it is ``failed`` with the reason (and the shape
        stage interpolates it). A stream is better solved by a
        :class:`StreamInstantiator` (tracking, docs/tracking.md).

        Args:
            uv_px: ``(N, 2)`` marker centres (pixels, DESIGN.md convention).
            known: ``(N, 2)`` int (segment, type) per centre, -1 where unknown (classified
                automatically); None: all unknown.
            scores: ``(N,)`` detection scores, or None.
            previous: the previous frame's result, to warm-start the classification.
            shape_probs: ``(N, K)`` per detection the probability of each marker shape
                (shape-coded designs, ``Detections.shape_probs``), or None.

        Raises:
            NoiseFrameError: the detections look like noise (the message says why).
            ShapeError: no segment has a usable, plausible pose (the message gives each
                segment's reason).
            StentInstantiationError: malformed input (e.g. ``ClassificationError``).
        """
        start = time.perf_counter()
        watch = Stopwatch()
        classification = self.classify(
            uv_px,
            known,
            scores,
            previous=previous.classification if previous is not None else None,
            shape_probs=shape_probs,
        )
        watch.lap("classify_and_pose")
        return self.finish(uv_px, classification, watch, start)

    def classify(
        self,
        uv_px: np.ndarray,
        known: np.ndarray | None = None,
        scores: np.ndarray | None = None,
        *,
        previous: Classification | None = None,
        shape_probs: np.ndarray | None = None,
    ) -> Classification:
        """The frame's classification (:func:`classify_frame` with this design and view)."""
        extra = {} if shape_probs is None else {"shape_probs": shape_probs}
        return classify_frame(
            self.design,
            self.carm,
            uv_px,
            scores,
            previous=previous,
            config=self.config,
            known=known,
            **extra,
        )

    def finish(
        self,
        uv_px: np.ndarray,
        classification: Classification,
        watch: Stopwatch | None = None,
        start: float | None = None,
    ) -> Instantiation:
        """Stages 4-5 on a frame's classification: refined poses, plausibility, shape.

        Args:
            uv_px: ``(N, 2)`` the centres the classification labels (px).
            classification: :meth:`classify`'s (or a tracker's) result.
            watch: the frame's stopwatch (its laps so far are kept), or None.
            start: :func:`time.perf_counter` at the frame's start, or None (now).

        Raises:
            ShapeError: no segment has a usable, plausible pose.
        """
        start = time.perf_counter() if start is None else start
        watch = watch or Stopwatch()
        refined = refine_segment_poses(
            self.design, self.carm, uv_px, classification, self.config, self._markers_local
        )
        watch.lap("refine_poses")
        statuses = refined.statuses(classification)
        reasons = list(refined.reasons(classification))
        checked = plausible_shape(
            self.shape_builder,
            self.carm,
            refined.R,
            refined.t,
            refined.radial_scale,
            statuses,
            reasons,
            self.config,
            self._markers_local,
        )
        shape, reasons = checked.shape, checked.reasons
        watch.lap("shape")
        results = []
        for s, sp in zip(classification.segments, shape.segments, strict=True):
            interpolated = sp.status == SegmentStatus.INTERPOLATED
            confidence = float(s.confidence)
            if sp.status != SegmentStatus.OK:
                confidence = cap_ambiguous(confidence)
            if sp.status in (SegmentStatus.FAILED, SegmentStatus.INTERPOLATED):
                confidence = 0.0
            results.append(
                SegmentResult(
                    index=s.index,
                    R=sp.R,
                    t=sp.t,
                    status=sp.status,
                    confidence=confidence,
                    reprojection_rms_px=float(refined.rms_px[s.index]),
                    n_markers=0 if interpolated else int(s.n_markers),
                    markers_mm=shape.markers_mm[s.index],
                    radial_scale=sp.radial_scale,
                    reason=reasons[s.index],
                )
            )
        timings = {
            **watch.ms,  # classify_and_pose (with the noise test), refine_poses, shape
            **{f"shape.{k}": v for k, v in shape.timings_ms.items()},
            "total": elapsed_ms(start),
        }
        return Instantiation(tuple(results), shape, classification, timings)


@dataclass(frozen=True)
class StreamFrameResult:
    """One frame of a stream solved by a :class:`StreamInstantiator`.

    Attributes:
        instantiation: the frame's :class:`Instantiation`, None when it was refused
            (``error`` says why).
        track: the tracker's verdict (:class:`~stent_instantiation.classify.tracking.TrackResult`;
            None when the frame was refused before it).
        error: why the frame was refused ("" when solved).
    """

    instantiation: Instantiation | None
    track: TrackResult | None
    error: str = ""

    @property
    def event(self) -> str:
        """The tracker's lock / release event of this frame ("" none)."""
        return self.track.event if self.track is not None else ""


class StreamInstantiator:
    """An :class:`Instantiator` with a per-stream tracker (docs/tracking.md).

    Keep one per stream (design and view); call :meth:`reset` on a discontinuity (a
    dropped run of frames, a new view). Frames are classified cold until one locks the
    tracker (:class:`~stent_instantiation.classify.tracking.StreamTracker`), then
    tracked and re-verified every frame; a tracked segment is ``ok`` only when this
    frame's checks all pass.

    Args:
        design: the design; carm: the view.
        config: stage options (:class:`InstantiatorConfig`).
        tracker: tracker thresholds (:class:`~stent_instantiation.classify.tracking.TrackerConfig`).
        instantiator: an existing :class:`Instantiator` of the same design and view
            (its shape builder is reused), or None.
    """

    def __init__(
        self,
        design: Design,
        carm: CArm,
        config: InstantiatorConfig | None = None,
        tracker: TrackerConfig | None = None,
        instantiator: Instantiator | None = None,
    ) -> None:
        self.instantiator = instantiator or Instantiator(design, carm, config)
        self.tracker = StreamTracker(design, carm, tracker)

    @property
    def locked(self) -> bool:
        """Whether the stream is locked (frames tracked)."""
        return self.tracker.state.locked

    def reset(self) -> None:
        """Forget the stream: the next frame is classified cold."""
        self.tracker.reset()

    def solve(
        self,
        uv_px: np.ndarray,
        scores: np.ndarray | None = None,
        shape_probs: np.ndarray | None = None,
        known: np.ndarray | None = None,
    ) -> StreamFrameResult:
        """One frame of the stream (``uv_px`` ``(N, 2)`` px, as :meth:`Instantiator.solve`).

        Labelled centres (``known``) skip the tracker (the labels are used as given).
        A refused frame (noise, no usable pose) resets the tracker and is returned with
        its reason, not raised.
        """
        inst = self.instantiator
        start = time.perf_counter()
        watch = Stopwatch()
        if known is not None and (np.asarray(known) >= 0).any():
            try:
                return StreamFrameResult(
                    inst.solve(uv_px, known, scores, shape_probs=shape_probs), None
                )
            except (NoiseFrameError, ShapeError) as exc:
                self.reset()
                return StreamFrameResult(None, None, str(exc))
        try:
            track = self.tracker.step(
                uv_px,
                lambda: inst.classify(uv_px, None, scores, shape_probs=shape_probs),
                shape_probs,
            )
        except NoiseFrameError as exc:
            self.reset()
            return StreamFrameResult(None, None, f"detections look like noise: {exc}")
        watch.lap("classify_and_pose")
        try:
            result = inst.finish(uv_px, track.classification, watch, start)
        except ShapeError as exc:
            self.reset()
            return StreamFrameResult(None, track, str(exc))
        if self.tracker.state.locked:  # the next prediction uses the fitted compression
            self.tracker.set_radial_scale(np.array([s.radial_scale for s in result.segments]))
        return StreamFrameResult(result, track)


def classify_frame(
    design: Design,
    carm: CArm,
    uv_px: np.ndarray,
    scores: np.ndarray | None = None,
    *,
    previous: Classification | None = None,
    config: InstantiatorConfig | None = None,
    known: np.ndarray | None = None,
    shape_probs: np.ndarray | None = None,
) -> Classification:
    """One frame's classification, noise frames refused, isolated detections left out.

    :func:`~stent_instantiation.classify.classify_markers` after two tests of the
    detections: the frame is refused when they look like noise
    (:func:`~stent_instantiation.classify.noise_frame.assess_noise_frame`; not tested
    when every centre is labelled), and unlabelled detections too far from any others
    to be markers are left out of the classification
    (:func:`~stent_instantiation.classify.isolated_detections.isolated_detections`) and
    labelled ``(-1, -1)``. The ``Instantiator`` calls this (so should the
    ``segment_pose`` node, in place of ``classify_markers``).

    Args:
        design: the design.
        carm: the view.
        uv_px: ``(N, 2)`` the frame's centres (px).
        scores: ``(N,)`` detection scores, or None.
        previous: the previous frame's classification (warm start), or None.
        config: the options (:class:`InstantiatorConfig`: ``noise``, ``isolated``,
            ``classifier``).
        known: ``(N, 2)`` (segment, type) per centre, -1 unknown; None: all unknown.
        shape_probs: ``(N, K)`` shape probabilities per centre over ``MARKER_SHAPES``,
            or None (the classifier's type evidence on shape-coded designs).

    Returns:
        The :class:`~stent_instantiation.classify.Classification`, its detection indices
        and labels over all ``N`` centres.

    Raises:
        NoiseFrameError: the detections look like noise (the message says why).
        ClassificationError: malformed input (names the argument and the value).
    """
    cfg = config or InstantiatorConfig()
    arrays = _frame_arrays(uv_px, known, scores)
    keep = None
    if arrays is not None:
        uv, kn, sc = arrays
        if kn is None or not len(kn) or (kn[:, 0] < 0).any():
            n_markers = len(design.segments) * len(design.markers)
            verdict = assess_noise_frame(uv, n_markers, carm.image_size_px, sc, cfg.noise)
            if verdict.is_noise:
                raise NoiseFrameError(verdict.reason)
        keep = _kept_detections(design, carm, uv, kn, cfg.isolated)
    if keep is None:
        return classify_markers(
            design,
            carm,
            uv_px,
            scores,
            previous=previous,
            config=cfg.classifier,
            known=known,
            shape_probs=shape_probs,
        )
    shape_probs_kept = shape_probs
    if shape_probs is not None:
        sp = np.asarray(shape_probs)
        # Malformed probabilities go to classify_markers as they are (it names them).
        shape_probs_kept = sp[keep] if sp.ndim == 2 and sp.shape[0] == len(uv) else sp
    sub = classify_markers(
        design,
        carm,
        uv[keep],
        None if sc is None else sc[keep],
        previous=previous,
        config=cfg.classifier,
        known=None if kn is None else kn[keep],
        shape_probs=shape_probs_kept,
    )
    return _on_all_detections(sub, np.flatnonzero(keep), len(uv))


def _kept_detections(
    design: Design,
    carm: CArm,
    uv: np.ndarray,
    known: np.ndarray | None,
    cfg: IsolatedDetectionsConfig,
) -> np.ndarray | None:
    """``(N,)`` bool, the detections to classify: all but the unlabelled isolated ones.

    None when every detection is kept (the classification then sees the frame as it is).
    """
    if not cfg.enabled or len(uv) == 0:
        return None
    reach = pattern_reach_px(design, carm, cfg.magnification_margin)
    drop = isolated_detections(uv, reach, cfg.min_neighbours)
    if known is not None:
        drop &= known[:, 0] < 0
    return None if not drop.any() else ~drop


#: The statuses of a segment posed from its own markers.
_POSED = (SegmentStatus.OK, SegmentStatus.AMBIGUOUS)


def _frame_arrays(
    uv_px: np.ndarray, known: np.ndarray | None, scores: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None] | None:
    """``(uv (N, 2) float, known (N, 2) int or None, scores (N,) or None)``; None if malformed.

    Malformed arguments are left to :func:`classify_markers`, which names them.
    """
    try:
        uv = np.asarray(uv_px, dtype=float)
        sc = None if scores is None else np.asarray(scores, dtype=float)
        kn = None if known is None else np.asarray(known)
    except (TypeError, ValueError):
        return None
    if uv.ndim != 2 or uv.shape[1] != 2 or not np.isfinite(uv).all():
        return None
    if (np.abs(uv) > MAX_ABS_PX).any():
        return None
    if sc is not None and (sc.shape != (len(uv),) or not np.isfinite(sc).all()):
        return None
    if kn is not None:
        if kn.shape != uv.shape or not np.issubdtype(kn.dtype, np.integer):
            return None
        kn = kn.astype(np.int64)
    return uv, kn, sc


def _reindexed(detections: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """``detections`` (indices into ``kept``, -1: none) as indices into all detections."""
    out = np.full_like(detections, -1)
    found = detections >= 0
    out[found] = kept[detections[found]]
    return out


def _on_all_detections(sub: Classification, kept: np.ndarray, n: int) -> Classification:
    """A classification of the detections ``kept`` (indices into all ``n``), re-indexed.

    Detection indices of the segments point into all detections; the left-out ones are
    labelled ``(-1, -1)``.
    """
    segments = tuple(replace(s, detections=_reindexed(s.detections, kept)) for s in sub.segments)
    labels = np.full((n, 2), -1, dtype=np.int64)
    labels[kept] = sub.labels
    return replace(sub, segments=segments, labels=labels)


def _join(*parts: str) -> str:
    """The non-empty ``parts`` joined with "; "."""
    return "; ".join(p for p in parts if p)


def require_enough_posed(
    statuses: list[SegmentStatus], reasons: list[str], adjacent_pair: bool = False
) -> None:
    """Raise :class:`ShapeError` unless enough segments are ``ok`` or ``ambiguous``.

    The rule of :meth:`Instantiator.solve` and of the ``segment_pose`` node, applied to
    the statuses before the shape stage and after each of its passes.

    Some segment must be; with ``adjacent_pair``
    (:attr:`PlausibilityConfig.require_adjacent_pair`) and two or more segments, two
    adjacent ones must be.
    """
    posed = [s in _POSED for s in statuses]
    if len(posed) >= 2 and adjacent_pair and any(posed):
        if any(a and b for a, b in pairwise(posed)):
            return
        lone = ", ".join(str(i) for i, p in enumerate(posed) if p)
        raise ShapeError(
            f"no two adjacent stent segments have a usable pose (only segment(s) {lone}): "
            "too little to instantiate the graft"
        )
    if any(posed):
        return
    why = "; ".join(
        f"segment {i}: {r or s.value}"
        for i, (s, r) in enumerate(zip(statuses, reasons, strict=True))
    )
    raise ShapeError(f"no stent segment has a usable pose: cannot instantiate the graft ({why})")


@dataclass(frozen=True)
class PlausibleShape:
    """The shape of :func:`plausible_shape`, every posed segment of it plausible.

    Attributes:
        shape: the whole graft (its segments' ``status``: ``failed`` ones interpolated).
        statuses: per segment, the status the shape was built with: the given one, or
            ``failed`` for a segment the shape stage moved out of plausibility.
        reasons: per segment, why it is not ``ok`` (the given reason, then "after the
            shape stage: ..." for those made ``failed``), "" when it is.
        failed_after_shape: the segments made ``failed`` after the shape stage, in order.
    """

    shape: Shape
    statuses: tuple[SegmentStatus, ...]
    reasons: tuple[str, ...]
    failed_after_shape: tuple[int, ...]


#: Prefix of the reason of a segment the shape stage moved out of plausibility.
AFTER_SHAPE = "after the shape stage"


def plausible_shape(
    builder: ShapeBuilder,
    carm: CArm,
    R: np.ndarray,
    t: np.ndarray,
    radial_scale: np.ndarray,
    statuses: Sequence[SegmentStatus],
    reasons: Sequence[str] | None = None,
    config: InstantiatorConfig | None = None,
    markers_local: np.ndarray | None = None,
) -> PlausibleShape:
    """Build the shape so that every ``ok`` / ``ambiguous`` segment of it is plausible.

    The shape stage moves segments (continuity constraints, cheapest along the viewing
    ray); a segment it moves out of plausibility
    (:func:`~stent_instantiation.pose.plausibility.segment_plausibility` on the shape's
    poses: out of the source-detector range or the field of view, or onto another
    segment, as two segments explaining the same detections at different depths are
    pulled together) is made ``failed`` with the reason and the shape built again, until
    none is. Before every build :func:`require_enough_posed` must hold. The neighbours'
    check here is :attr:`PlausibilityConfig.neighbours_after_shape`.
    :meth:`Instantiator.solve` and the ``graft_mesh`` node both call this, so the graph
    publishes no paths for a frame ``solve`` refuses.

    Args:
        builder: the design's shape builder (its ``design`` is the one checked).
        carm: the view the poses were found in (depth range, intrinsics, image size).
        R: ``(n, 3, 3)`` segment rotations (X-ray source frame).
        t: ``(n, 3)`` segment centres (mm, X-ray source frame).
        radial_scale: ``(n,)`` radial scales.
        statuses: ``(n,)`` the segments' statuses before the shape stage.
        reasons: ``(n,)`` why each is not ``ok`` ("" when it is); None: all "".
        config: the options (:class:`InstantiatorConfig`: ``plausibility``,
            ``radial_scale``); the builder's own ``ShapeConfig`` is used.
        markers_local: ``(n, m, 3)`` the design's markers per segment (precomputed).

    Returns:
        :class:`PlausibleShape`.

    Raises:
        ShapeError: no segment has a usable, plausible pose, or (with
            :attr:`PlausibilityConfig.require_adjacent_pair`) no two adjacent ones; the
            message gives the reasons of the segments made ``failed`` here.
    """
    cfg = config or InstantiatorConfig()
    design = builder.design
    n = len(design.segments)
    if markers_local is None:
        markers_local = np.stack([design.segment_markers_local(i) for i in range(n)])
    centres = np.array([s.center_height_mm for s in design.segments])
    statuses = list(statuses)
    reasons = list(reasons) if reasons is not None else [""] * len(statuses)
    if len(statuses) != n or len(reasons) != n:
        raise ShapeError(
            f"plausible_shape: {len(statuses)} statuses and {len(reasons)} reasons for "
            f"design {design.name!r} with {n} segments"
        )
    failed: list[int] = []
    while True:
        _require_posed_after(statuses, reasons, failed, cfg.plausibility.require_adjacent_pair)
        shape = builder.build(R, t, statuses, radial_scale)
        check = segment_plausibility(
            np.array([sp.R for sp in shape.segments]),
            np.array([sp.t for sp in shape.segments]),
            np.array([sp.radial_scale for sp in shape.segments]),
            markers_local,
            centres,
            carm,
            np.array([sp.status in _POSED for sp in shape.segments]),
            cfg.plausibility,
            cfg.radial_scale,
            neighbours=cfg.plausibility.neighbours_after_shape,
        )
        if check.plausible.all():
            return PlausibleShape(shape, tuple(statuses), tuple(reasons), tuple(failed))
        for i in np.flatnonzero(~check.plausible):
            statuses[i] = SegmentStatus.FAILED
            reasons[i] = _join(reasons[i], f"{AFTER_SHAPE}: {check.reasons[i]}")
            failed.append(int(i))


def _require_posed_after(
    statuses: list[SegmentStatus], reasons: list[str], failed: list[int], adjacent_pair: bool
) -> None:
    """:func:`require_enough_posed`, its message naming the segments ``failed`` after the shape."""
    try:
        require_enough_posed(statuses, reasons, adjacent_pair)
    except ShapeError as exc:
        if not failed or AFTER_SHAPE in str(exc):
            raise
        why = "; ".join(f"segment {i}: {reasons[i]}" for i in failed)
        raise ShapeError(f"{exc} ({why})") from None


@dataclass(frozen=True)
class RefinedPoses:
    """Segment poses after the radial scale and the neighbour check (camera frame, mm).

    Attributes:
        R: ``(n, 3, 3)``; t: ``(n, 3)``; radial_scale: ``(n,)``.
        rms_px: ``(n,)`` reprojection RMS with the published pose (NaN if none).
        resolved_from_neighbours: ``(n,)`` bool, four-marker segments whose pose came
            from the neighbours' prediction (:mod:`stent_instantiation.pose.neighbour_prior`);
            they are reported ``ambiguous`` (:meth:`statuses`).
        plausibility: the plausibility of the posed segments' poses
            (:mod:`stent_instantiation.pose.plausibility`); an implausible one is
            reported ``failed`` (:meth:`statuses`). None: not checked.
    """

    R: np.ndarray
    t: np.ndarray
    radial_scale: np.ndarray
    rms_px: np.ndarray
    resolved_from_neighbours: np.ndarray
    plausibility: Plausibility | None = None

    #: Reason given for a segment whose pose came from its neighbours.
    NEIGHBOUR_REASON = "four markers: pose taken from the neighbours' prediction"

    def _implausible(self, index: int) -> bool:
        return self.plausibility is not None and not self.plausibility.plausible[index]

    def statuses(self, classification: Classification) -> list[SegmentStatus]:
        """The classification's statuses, with the pose stage's doubts.

        A segment whose pose came from the neighbours is downgraded from ``ok`` to
        ``ambiguous`` because its markers alone chose another pose; an ``ok`` or
        ``ambiguous`` segment whose pose is implausible becomes ``failed``.
        """
        out = []
        for s in classification.segments:
            status = s.status
            if self._implausible(s.index) and status in _POSED:
                status = SegmentStatus.FAILED
            elif self.resolved_from_neighbours[s.index] and status == SegmentStatus.OK:
                status = SegmentStatus.AMBIGUOUS
            out.append(status)
        return out

    def reasons(self, classification: Classification) -> tuple[str, ...]:
        """Per segment, why it is not ``ok`` ("" when it is), "; "-joined.

        The classification's reason, then :data:`NEIGHBOUR_REASON` for a pose taken
        from the neighbours, then the plausibility's reason for an implausible pose.
        """
        out = []
        for s in classification.segments:
            i = s.index
            implausible = self._implausible(i) and s.status in _POSED
            out.append(
                _join(
                    s.reason,
                    self.NEIGHBOUR_REASON if self.resolved_from_neighbours[i] else "",
                    self.plausibility.reasons[i] if implausible else "",
                )
            )
        return tuple(out)

    def confidences(self, classification: Classification) -> tuple[float, ...]:
        """Per segment, the classification's confidence as :meth:`statuses` leaves it.

        Capped (:func:`~stent_instantiation.pose.status.cap_ambiguous`) for a segment
        that is not ``ok``, 0 for a ``failed`` one.
        """
        out = []
        for s, status in zip(classification.segments, self.statuses(classification), strict=True):
            c = float(s.confidence)
            out.append(
                0.0
                if status == SegmentStatus.FAILED
                else c
                if status == SegmentStatus.OK
                else cap_ambiguous(c)
            )
        return tuple(out)


def refine_segment_poses(
    design: Design,
    carm: CArm,
    uv_px: np.ndarray,
    classification: Classification,
    config: InstantiatorConfig | None = None,
    markers_local: np.ndarray | None = None,
) -> RefinedPoses:
    """The poses a frame publishes, from its classification's RPnP poses.

    Every pose is refined with its segment's radial scale, then weak (four-marker)
    segments are checked against their neighbours, then every posed segment's
    plausibility is judged (:mod:`stent_instantiation.pose.plausibility`). The
    ``Instantiator`` and the ``segment_pose`` node both call this.

    Args:
        design: the design.
        carm: the view.
        uv_px: ``(N, 2)`` the frame's centres (px).
        classification: :func:`~stent_instantiation.classify.classify_markers`' result.
        config: the options (:class:`InstantiatorConfig`).
        markers_local: ``(n, m, 3)`` the design's markers per segment (precomputed).
    """
    cfg = config or InstantiatorConfig()
    segs = classification.segments
    n = len(segs)
    if markers_local is None:
        markers_local = np.stack([design.segment_markers_local(i) for i in range(n)])
    R = np.array([s.R for s in segs])
    t = np.array([s.t for s in segs])
    rms = np.array([s.reprojection_rms_px for s in segs], dtype=float)
    det = np.array([s.detections for s in segs], dtype=np.int64)
    usable = np.array([s.status in _POSED for s in segs])
    usable &= np.all(np.isfinite(R), axis=(1, 2)) & np.all(np.isfinite(t), axis=1)
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    seen = det >= 0
    xy = np.zeros((*det.shape, 2))
    if len(uv):
        xy = pixels_to_normalized(uv, carm)[np.maximum(det, 0)]
    scale = np.ones(n)
    if cfg.radial_scale.enabled:
        res = estimate_radial_scale(
            R, t, markers_local, xy, seen, carm.f_px, usable, cfg.radial_scale
        )
        R, t, scale = res.R, res.t, res.scale
        rms = np.where(res.refined, res.rms_px, rms)
    # Weak segments last: the radial-scale fit has no prior that would keep a four-marker
    # segment out of its alias pose.
    scaled = markers_local.copy()
    scaled[..., :2] *= scale[:, None, None]
    centers = np.array([s.center_height_mm for s in design.segments])
    R, t, changed = check_weak_segments(
        R, t, scaled, xy, seen, usable, centers, float(carm.f_px[0]), cfg.neighbour_prior
    )
    for i in np.flatnonzero(changed):
        X = scaled[i][seen[i]] @ R[i].T + t[i]
        r = (X[:, :2] / X[:, 2:3] - xy[i][seen[i]]) * carm.f_px
        rms[i] = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
    plausibility = segment_plausibility(
        R, t, scale, markers_local, centers, carm, usable, cfg.plausibility, cfg.radial_scale
    )
    return RefinedPoses(R, t, scale, rms, changed, plausibility)
