"""From 2D marker centres to the whole deployed graft: the per-frame API.

:class:`Instantiator` is what the ROS node calls once per frame (and what
``stent-instantiation solve`` runs): classify the detected marker centres into
(segment, type) (:mod:`stent_instantiation.classify`), take each segment's RPnP pose,
then build the shape, mesh, centreline and target paths (:mod:`stent_instantiation.shape.builder`).
Everything it returns is in the X-ray source frame (``xray_source``), mm.

Files are not read or written here: the ``solve`` command's marker input and result
document (DESIGN.md, "Contracts") are :mod:`stent_instantiation.io.markers_json` and
:mod:`stent_instantiation.io.solve_json`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from stent_instantiation.classify import (
    Classification,
    ClassifierConfig,
    classify_markers,
)
from stent_instantiation.geometry.carm import CArm, pixels_to_normalized
from stent_instantiation.geometry.design import Design
from stent_instantiation.geometry.mesh import StentGraftMesh, build_mesh
from stent_instantiation.pose.neighbour_prior import NeighbourPriorConfig, check_weak_segments
from stent_instantiation.pose.radial_scale import RadialScaleConfig, estimate_radial_scale
from stent_instantiation.pose.status import SegmentStatus, cap_ambiguous
from stent_instantiation.shape.builder import Shape, ShapeBuilder, ShapeConfig
from stent_instantiation.stopwatch import Stopwatch, elapsed_ms


@dataclass(frozen=True)
class InstantiatorConfig:
    """Options of the classification, pose and shape stages."""

    classifier: ClassifierConfig = field(default_factory=ClassifierConfig)
    neighbour_prior: NeighbourPriorConfig = field(default_factory=NeighbourPriorConfig)
    radial_scale: RadialScaleConfig = field(default_factory=RadialScaleConfig)
    shape: ShapeConfig = field(default_factory=ShapeConfig)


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
    ) -> Instantiation:
        """Instantiate the graft from one frame's marker centres.

        Args:
            uv_px: ``(N, 2)`` marker centres (pixels, DESIGN.md convention).
            known: ``(N, 2)`` int (segment, type) per centre, -1 where unknown (classified
                automatically); None: all unknown.
            scores: ``(N,)`` detection scores, or None.
            previous: the previous frame's result, to warm-start the classification.

        Raises:
            StentInstantiationError: malformed input, or no segment could be posed.
        """
        start = time.perf_counter()
        watch = Stopwatch()
        classification = classify_markers(
            self.design,
            self.carm,
            uv_px,
            scores,
            previous=previous.classification if previous is not None else None,
            config=self.config.classifier,
            known=known,
        )
        watch.lap("classify_and_pose")
        segs = classification.segments
        refined = refine_segment_poses(
            self.design, self.carm, uv_px, classification, self.config, self._markers_local
        )
        R, t, scale, rms = refined.R, refined.t, refined.radial_scale, refined.rms_px
        watch.lap("refine_poses")
        statuses = refined.statuses(classification)
        shape = self.shape_builder.build(R, t, statuses, scale)
        watch.lap("shape")
        results = []
        for s, sp in zip(segs, shape.segments, strict=True):
            interpolated = sp.status == SegmentStatus.INTERPOLATED
            results.append(
                SegmentResult(
                    index=s.index,
                    R=sp.R,
                    t=sp.t,
                    status=sp.status,
                    confidence=0.0
                    if interpolated
                    else float(
                        cap_ambiguous(s.confidence)
                        if refined.resolved_from_neighbours[s.index]
                        else s.confidence
                    ),
                    reprojection_rms_px=float(rms[s.index]),
                    n_markers=0 if interpolated else int(s.n_markers),
                    markers_mm=shape.markers_mm[s.index],
                    radial_scale=sp.radial_scale,
                )
            )
        timings = {
            **watch.ms,  # classify_and_pose, refine_poses, shape
            **{f"shape.{k}": v for k, v in shape.timings_ms.items()},
            "total": elapsed_ms(start),
        }
        return Instantiation(tuple(results), shape, classification, timings)


@dataclass(frozen=True)
class RefinedPoses:
    """Segment poses after the radial scale and the neighbour check (camera frame, mm).

    Attributes:
        R: ``(n, 3, 3)``; t: ``(n, 3)``; radial_scale: ``(n,)``.
        rms_px: ``(n,)`` reprojection RMS with the published pose (NaN if none).
        resolved_from_neighbours: ``(n,)`` bool, four-marker segments whose pose came
            from the neighbours' prediction (:mod:`stent_instantiation.pose.neighbour_prior`);
            they are reported ``ambiguous`` (:meth:`statuses`).
    """

    R: np.ndarray
    t: np.ndarray
    radial_scale: np.ndarray
    rms_px: np.ndarray
    resolved_from_neighbours: np.ndarray

    #: Reason given for a segment whose pose came from its neighbours.
    NEIGHBOUR_REASON = "four markers: pose taken from the neighbours' prediction"

    def statuses(self, classification: Classification) -> list[SegmentStatus]:
        """The classification's statuses, each neighbour-resolved ``ok`` made ``ambiguous``.

        A segment whose pose came from the neighbours is downgraded because its markers
        alone chose another pose.
        """
        return [
            SegmentStatus.AMBIGUOUS
            if self.resolved_from_neighbours[s.index] and s.status == SegmentStatus.OK
            else s.status
            for s in classification.segments
        ]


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
    segments are checked against their neighbours. The ``Instantiator`` and the
    ``segment_pose`` node both call this.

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
    usable = np.array([s.status in (SegmentStatus.OK, SegmentStatus.AMBIGUOUS) for s in segs])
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
    return RefinedPoses(R, t, scale, rms, changed)
