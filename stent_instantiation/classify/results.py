"""What :func:`~stent_instantiation.classify.classify_markers` returns.

:class:`SegmentAssignment` is one stent segment's markers, pose, status and confidence;
:class:`Classification` is the whole frame's (every segment, the label of every
detection, the stage times).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stent_instantiation.pose.status import SegmentStatus


@dataclass(frozen=True)
class SegmentAssignment:
    """The markers and pose of one stent segment.

    Attributes:
        index: segment index (0 = distal).
        detections: ``(m,)`` int, the detection index explaining each marker type
            (design order), -1 where the marker was not found. Two types may share one
            detection (two markers merged into one blob).
        status: ``ok``, ``ambiguous`` or ``failed``.
        confidence: in [0, 1]; 0 for a failed segment.
        R: ``(3, 3)`` rotation, segment frame -> X-ray source frame; NaN when failed.
        t: ``(3,)`` translation (mm), ``p_cam = R @ p_seg + t``; NaN when failed.
        reprojection_rms_px: RMS reprojection error of the assigned markers (px); NaN
            when failed.
        n_markers: number of marker types with a detection.
        margin: cost difference between the second-best and the best assignment of
            this segment (inf when there was no alternative, 0 when failed).
        reason: short text for a non-``ok`` status ("" when ok).
        p_right: the calibrated probability that this assignment is right
            (:mod:`~stent_instantiation.classify.calibration`; NaN when failed or when
            no calibration model is used). ``confidence`` is this probability for an
            ``ok`` segment, capped below 0.5 for an ``ambiguous`` one.
    """

    index: int
    detections: np.ndarray
    status: SegmentStatus
    confidence: float
    R: np.ndarray
    t: np.ndarray
    reprojection_rms_px: float
    n_markers: int
    margin: float = 0.0
    reason: str = ""
    p_right: float = float("nan")


@dataclass(frozen=True)
class Classification:
    """Result of :func:`~stent_instantiation.classify.classify_markers` for one frame.

    Attributes:
        segments: one :class:`SegmentAssignment` per design segment, distal first.
        labels: ``(N, 2)`` int, ``(segment, type)`` per detection, ``(-1, -1)`` for a
            detection no marker explains (distractor, noise). A detection explaining two
            merged markers carries the first (lower type) of them here; ``segments``
            holds both.
        timings_ms: stage times (ms): ``seeds``, ``growth``, ``verify``, ``pose``,
            ``total`` (and ``warm`` when a warm start was tried).
        warm_started: whether the previous frame's poses were used (and sufficed).
        features: ``(n, F)`` the confidence model's features per segment
            (:data:`~stent_instantiation.classify.calibration.FEATURES`; NaN rows for
            segments not found), or None.
        chain_offset_unique: whether the segment indices of the chain are determined.
            The chain DP places a chain shorter than the design at every possible index
            offset, so an undetermined offset shows as small margins (``ambiguous``
            segments) and this is True.
        wide_drift: the drift check found the residuals too large for the configured
            noise model and the result is the wider model's (``wide_drift_mm``); a warm
            start from it uses the wider model too.
    """

    segments: tuple[SegmentAssignment, ...]
    labels: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)
    warm_started: bool = False
    chain_offset_unique: bool = True
    features: np.ndarray | None = None
    wide_drift: bool = False

    @property
    def statuses(self) -> tuple[SegmentStatus, ...]:
        """Status of every segment, distal first."""
        return tuple(s.status for s in self.segments)

    @property
    def n_ok(self) -> int:
        """Number of ``ok`` segments."""
        return sum(s.status == SegmentStatus.OK for s in self.segments)
