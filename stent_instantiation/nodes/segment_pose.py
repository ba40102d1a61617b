"""``segment_pose``: classify the markers and pose every stent segment (RPnP).

Subscribes ``stent/markers_2d`` (PointCloud2; ``segment``/``type`` given where known,
-1 = classify automatically), runs :func:`stent_instantiation.pipeline.classify_frame`
(a frame whose detections look like noise is rejected; warm-started from the previous
frame's solution when ``warm_start``) -- or, when ``tracking`` (the default), tracks the
stream once a frame has locked on (:class:`stent_instantiation.classify.tracking.StreamTracker`:
warm start from the locked poses, a constant-velocity motion model, re-verification
every frame; docs/tracking.md), reset on a discontinuity (a stamp gap over
``tracking_max_gap_s`` or backwards), a new design or view and every lifecycle
transition -- then refines the poses
(:func:`stent_instantiation.pipeline.refine_segment_poses`: four-marker segments
checked against their neighbours, each pose with its segment's radial scale when
``radial_scale``, every pose checked for physical plausibility, docs/pose.md), optionally smooths
the poses over a short window and flags jumps (:mod:`stent_instantiation.pose.smoothing`),
and publishes, all stamped with the image's stamp:

- ``stent/segment_status`` (diagnostic_msgs/DiagnosticArray): one status per segment,
  encoded by :func:`msg_adapters.segment_status_msg` (structured ``KeyValue`` fields:
  ``segment``, ``status``, ``confidence``, ``pose_index``, ``reason``, ``jump``,
  ``reprojection_rms_px``, ``n_markers``, ``margin``, ``radial_scale``; name
  ``"segment_pose: segment <i>"``, level OK / WARN / ERROR), read back by
  :func:`msg_adapters.msg_to_segment_statuses`;
- ``stent/markers_2d_labeled`` (PointCloud2): the markers with their (segment, type),
  -1 for distractors and noise;
- ``stent/segment_poses`` (geometry_msgs/PoseArray): failed segments (and ambiguous ones
  unless ``publish_ambiguous``) as ``failed_encoding`` says: by default left out (no NaN:
  RViz draws it), each status's ``pose_index`` naming its entry (-1: none); ``nan`` /
  ``zero`` keep index = segment with a sentinel (msg_adapters.poses).

Frames: the markers' ``frame_id`` (the image's, ``source_frame`` when empty) is the X-ray
source frame; poses are published there, or in ``isocenter_frame`` when ``output_frame``
is ``carm_isocenter`` (the C-arm angles from ``carm_file`` / ``fluoro/carm``). Topic
names are relative.

A frame where no segment could be posed is reported on ``/diagnostics`` and publishes
nothing.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from sensor_msgs.msg import PointCloud2

from msg_adapters import (
    FAILED_ENCODINGS,
    GRAPH_FRAMES,
    XRAY_SOURCE_FRAME,
    FrameMap,
    MarkerDetections,
    SegmentReport,
    cloud_to_markers,
    markers_to_cloud,
    pose_indices,
    poses_to_msg,
    segment_status_msg,
)
from stent_instantiation.classify import Classification
from stent_instantiation.classify.noise_frame import NoiseFrameError
from stent_instantiation.classify.tracking import StreamTracker
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import resolve_design
from stent_instantiation.nodes.carm_source import CArmSource
from stent_instantiation.nodes.pipeline_node import (
    RELIABLE_QOS,
    FrameRejectedError,
    Param,
    PipelineNode,
    carm_file_param,
    design_file_param,
)
from stent_instantiation.pipeline import (
    InstantiatorConfig,
    RefinedPoses,
    classify_frame,
    refine_segment_poses,
    require_enough_posed,
)
from stent_instantiation.pose.radial_scale import RadialScaleConfig
from stent_instantiation.pose.smoothing import PoseSmoother
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.shape.builder import ShapeError
from stent_instantiation.stopwatch import elapsed_ms

PARAMS = (
    design_file_param(),
    carm_file_param("start value; fluoro/carm updates the view"),
    Param(
        "output_frame",
        XRAY_SOURCE_FRAME,
        "frame of the published poses: xray_source = the source frame (the image's frame_id, "
        "else source_frame), carm_isocenter = the isocenter frame (isocenter_frame)",
        choices=GRAPH_FRAMES,
    ),
    Param("warm_start", True, "start each frame's classification from the previous one"),
    Param(
        "tracking",
        True,
        "track the stream once a frame locks on (re-verified every frame; docs/tracking.md)",
    ),
    Param(
        "tracking_max_gap_s",
        0.5,
        "a stamp gap longer than this (s), or a stamp going backwards, resets the tracker",
        bounds=(0.0, 3600.0),
    ),
    Param("radial_scale", True, "estimate each segment's radial compression with its pose"),
    Param("smoothing_window", 1, "poses averaged per segment (1 = none)", bounds=(1, 30)),
    Param(
        "jump_threshold_mm", 5.0, "frame-to-frame move flagged as a jump (mm)", bounds=(0.0, 1e4)
    ),
    Param(
        "jump_threshold_deg",
        10.0,
        "frame-to-frame turn flagged as a jump (deg)",
        bounds=(0.0, 180.0),
    ),
    Param(
        "publish_ambiguous",
        False,
        "publish the poses of ambiguous segments too (default false, the safe choice: only "
        "ok segments, whose poses passed every check, reach the planner; ambiguous ones "
        "are still reported on stent/segment_status)",
    ),
    Param(
        "failed_encoding",
        "omit",
        "how failed segments appear in the PoseArray: omit = left out, NaN-free (the status "
        "pose_index maps entries to segments); nan / zero = index = segment with a NaN or "
        "all-zero sentinel (nan: RViz drops the message)",
        choices=FAILED_ENCODINGS,
    ),
)


class SegmentPoseNode(PipelineNode):
    """The classification + RPnP node (module docstring)."""

    DIAGNOSTIC_TASK = "segment poses"

    def __init__(self, **kwargs: Any) -> None:
        self._design: Any = None
        self._previous: Classification | None = None
        self._status_counts = {s.value: 0 for s in SegmentStatus}
        self._jumps = 0
        self._tracker: StreamTracker | None = None
        self._tracker_key: tuple[Any, ...] | None = None
        self._spare_tracker: tuple[tuple[Any, ...], StreamTracker] | None = None
        self._last_stamp_ns: int | None = None
        self._locks = 0
        self._releases = 0
        self._config_cache: tuple[bool, InstantiatorConfig] | None = None
        super().__init__("segment_pose", PARAMS, **kwargs)

    def configure(self) -> None:
        """Load the design and the C-arm, start the smoother; create the topics."""
        self._set_design(load_design(resolve_design(self.param("design_file"))))
        self._previous = None
        self._reset_tracking()
        self._smoother = self._new_smoother()
        self.carm_source = CArmSource(self, self._on_view_change)
        self._prepare_tracker()
        self._pub_status = self.output(DiagnosticArray, "stent/segment_status", RELIABLE_QOS)
        self._pub_labeled = self.output(PointCloud2, "stent/markers_2d_labeled", RELIABLE_QOS)
        self._pub_poses = self.output(PoseArray, "stent/segment_poses", RELIABLE_QOS)
        self.subscribe(PointCloud2, "stent/markers_2d", self._on_markers, RELIABLE_QOS)

    def release(self) -> None:
        """Drop the design, the warm start, the tracker and the smoother's history."""
        self._design = None
        self._previous = None
        self._reset_tracking()

    def on_transition(self) -> None:
        """A lifecycle transition (activate, deactivate) ends the stream being tracked."""
        self._reset_tracking()

    def _reset_tracking(self) -> None:
        """Forget the stream: the next frame is classified cold."""
        self._tracker = None
        self._tracker_key = None
        self._last_stamp_ns = None

    def _prepare_tracker(self) -> None:
        """Build the tracker of the design and the C-arm file's view now, not on a frame.

        Its per-design constants (the pattern model with its aliases, ~60-80 ms once per
        design, shared with the cold classification, and the aliases' rigid motions) would
        otherwise be built inside the first frame's callback. It is kept as the spare
        that :meth:`_tracker_for` takes for that design and view; a view that differs
        (e.g. intrinsics from CameraInfo) builds its own tracker on its first frame, which
        then finds the pattern model already built.
        """
        if self._design is None or getattr(self, "carm_source", None) is None:
            return
        carm = self.carm_source.carm
        key = (id(self._design), _view_key(carm))
        if self._spare_tracker is None or self._spare_tracker[0] != key:
            self._spare_tracker = (key, StreamTracker(self._design, carm))

    def _tracker_for(self, carm: Any, stamp: Any) -> StreamTracker:
        """The stream's tracker (a new one for a new design or view, or after a gap)."""
        ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
        gap = self.param("tracking_max_gap_s") * 1e9
        last = self._last_stamp_ns
        if last is not None and (ns < last or ns - last > gap):
            self._tracker = None
        self._last_stamp_ns = ns
        key = (id(self._design), _view_key(carm))
        if self._tracker is None or self._tracker_key != key:
            # A reset of the same design and view reuses the last tracker (its per-design
            # constants: the pattern aliases' rigid motions, ~3 ms to build), forgetting the
            # stream; a new design or view builds a new one.
            spare = self._spare_tracker
            if spare is not None and spare[0] == key:
                self._tracker = spare[1]
                self._tracker.reset()
            else:
                self._tracker = StreamTracker(self._design, carm)
            self._tracker_key = key
            self._spare_tracker = (key, self._tracker)
        return self._tracker

    def _new_smoother(self, changes: Mapping[str, Any] | None = None) -> PoseSmoother:
        """A smoother from the parameters, with ``changes`` (not yet set) taking precedence."""
        values = {
            k: (changes or {}).get(k, self.param(k))
            for k in ("smoothing_window", "jump_threshold_mm", "jump_threshold_deg")
        }
        return PoseSmoother(
            len(self._design.segments),
            values["smoothing_window"],
            values["jump_threshold_mm"],
            values["jump_threshold_deg"],
        )

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        """A new design or C-arm file at once; a new design or smoothing resets history."""
        if "design_file" in values:
            self._set_design(load_design(resolve_design(values["design_file"])))
            self._previous = None
            self._reset_tracking()
        if "tracking" in values:
            self._reset_tracking()
        if "carm_file" in values:
            self.carm_source.set_file(values["carm_file"])
        if {"design_file", "carm_file"} & set(values):
            self._prepare_tracker()
        if {"design_file", "smoothing_window", "jump_threshold_mm", "jump_threshold_deg"} & set(
            values
        ):
            self._smoother = self._new_smoother(values)

    def _set_design(self, design: Any) -> None:
        self._design = design
        self._markers_local = np.stack(
            [design.segment_markers_local(i) for i in range(len(design.segments))]
        )

    def _on_view_change(self, _carm: Any) -> None:
        # Camera-frame history means nothing in a new view.
        self._smoother.reset()
        self._previous = None
        self._reset_tracking()
        self._prepare_tracker()

    def diagnostic_values(self) -> dict[str, Any]:
        """Design, C-arm updates, jumps and the running count of each segment status."""
        return {
            "design": self._design.name if self._design is not None else "",
            "carm_updates": self.carm_source.updates if self.carm_source is not None else 0,
            "jumps": self._jumps,
            "tracking_locked": bool(self._tracker is not None and self._tracker.state.locked),
            "tracking_locks": self._locks,
            "tracking_releases": self._releases,
            **{f"segments_{k}": v for k, v in self._status_counts.items()},
        }

    def _config(self) -> InstantiatorConfig:
        """The pose stage's options, built once per ``radial_scale`` value (frozen).

        Building and validating them on every frame cost ~0.1 ms.
        """
        enabled = bool(self.param("radial_scale"))
        cached = self._config_cache
        if cached is None or cached[0] != enabled:
            cached = (enabled, InstantiatorConfig(radial_scale=RadialScaleConfig(enabled=enabled)))
            self._config_cache = cached
        return cached[1]

    def _on_markers(self, msg: PointCloud2) -> None:
        self.run_frame(msg.header.stamp, lambda: self._process(msg))

    def _process(self, msg: PointCloud2) -> bool:
        try:
            markers = cloud_to_markers(msg, required=("u", "v"))
        except Exception as exc:
            raise FrameRejectedError(str(exc)) from exc
        known = np.column_stack([markers.segment, markers.type])
        carm = self.carm_source.carm_at(msg.header.stamp)
        config = self._config()
        scores = None if np.all(np.isnan(markers.score)) else np.nan_to_num(markers.score, nan=0.0)
        labelled = bool(np.any(known >= 0))
        extra = {} if markers.shape_probs is None else {"shape_probs": markers.shape_probs}

        def classify() -> Classification:
            return classify_frame(
                self._design,
                carm,
                markers.uv,
                scores,
                previous=self._previous if self.param("warm_start") else None,
                config=config,
                known=known if labelled else None,
                **extra,
            )

        tracker = None
        try:  # noise frames refused, isolated detections left out (as Instantiator.solve)
            if self.param("tracking") and not labelled:
                tracker = self._tracker_for(carm, msg.header.stamp)
                track = tracker.step(markers.uv, classify, markers.shape_probs)
                cls = track.classification
                self._locks += track.event.endswith("lock")
                self._releases += track.event.startswith("release")
                for stage, ms in track.timings_ms.items():
                    self.stats.add_latency(f"tracking_{stage}", ms)
            else:
                cls = classify()
        except NoiseFrameError as exc:
            self._previous = None
            self._reset_tracking()
            raise FrameRejectedError(f"detections look like noise: {exc}") from exc
        for stage, ms in cls.timings_ms.items():
            self.stats.add_latency(f"classify_{stage}", ms)
        if cls.n_ok == 0 and not any(s.status == SegmentStatus.AMBIGUOUS for s in cls.segments):
            self._previous = None
            self._reset_tracking()
            raise FrameRejectedError("no stent segment could be posed from the markers")
        self._previous = cls
        stamp = msg.header.stamp
        t_refine = time.perf_counter()
        refined = refine_segment_poses(
            self._design,
            carm,
            markers.uv,
            cls,
            config,
            self._markers_local,
        )
        R, t = refined.R, refined.t
        statuses = refined.statuses(cls)  # implausible poses are failed (pose.plausibility)
        try:  # the Instantiator's rule: two adjacent segments posed, or nothing is built
            require_enough_posed(
                statuses, list(refined.reasons(cls)), config.plausibility.require_adjacent_pair
            )
        except ShapeError as exc:
            self._previous = None
            self._reset_tracking()
            raise FrameRejectedError(str(exc)) from exc
        self.stats.add_latency("refine", elapsed_ms(t_refine))
        t_publish = time.perf_counter()
        if tracker is not None and tracker.state.locked:
            tracker.set_radial_scale(refined.radial_scale)
        for s in statuses:
            self._status_counts[s.value] += 1
        valid = np.array(
            [
                s == SegmentStatus.OK
                or (s == SegmentStatus.AMBIGUOUS and self.param("publish_ambiguous"))
                for s in statuses
            ]
        )
        valid &= np.all(np.isfinite(R), axis=(1, 2)) & np.all(np.isfinite(t), axis=1)
        smooth = self._smoother.update(R, t, valid)
        self._jumps += int(smooth.jump.sum())
        source = self.source_frame_of(msg.header.frame_id)
        to_out = (
            FrameMap.isocenter(carm, self.param("isocenter_frame"))
            if self.param("output_frame") != XRAY_SOURCE_FRAME
            else FrameMap.source(source)
        )
        R_out, t_out = to_out.poses(smooth.R, smooth.t)
        encoding = self.param("failed_encoding")
        index = pose_indices(valid, encoding)
        self._pub_status.publish(
            self._status_msg(cls, statuses, refined, smooth.jump, index, stamp, source)
        )
        self._pub_labeled.publish(
            markers_to_cloud(
                MarkerDetections(markers.uv, cls.labels[:, 0], cls.labels[:, 1], markers.score),
                stamp,
                source,
            )
        )
        self._pub_poses.publish(
            poses_to_msg(
                np.where(valid[:, None, None], R_out, np.nan),
                np.where(valid[:, None], t_out, np.nan),
                stamp,
                to_out.frame_id,
                valid=valid,
                failed=encoding,
            )
        )
        self.stats.add_latency("publish", elapsed_ms(t_publish))  # smoothing and messages
        return True

    def _status_msg(
        self,
        cls: Classification,
        statuses: list[SegmentStatus],
        refined: RefinedPoses,
        jump: np.ndarray,
        pose_index: np.ndarray,
        stamp: Any,
        frame_id: str,
    ) -> DiagnosticArray:
        reports = []
        reasons, confidences = refined.reasons(cls), refined.confidences(cls)
        for s, status, j in zip(cls.segments, statuses, jump, strict=True):
            reason, confidence = reasons[s.index], confidences[s.index]
            reports.append(
                SegmentReport(
                    segment=int(s.index),
                    status=status,
                    pose_index=int(pose_index[s.index]),
                    confidence=confidence,
                    reason=reason,
                    jump=bool(j),
                    reprojection_rms_px=float(refined.rms_px[s.index]),
                    n_markers=int(s.n_markers),
                    margin=float(s.margin),
                    radial_scale=float(refined.radial_scale[s.index]),
                )
            )
        return segment_status_msg(
            reports,
            stamp,
            frame_id,
            node_name=self.get_name(),
            hardware_id=self.hardware_id(),
        )


def _view_key(carm: Any) -> tuple[Any, ...]:
    """What makes a view the same for the tracker: intrinsics, size, pose of the C-arm."""
    return (
        tuple(float(f) for f in carm.f_px),
        tuple(float(c) for c in carm.principal_point_px),
        tuple(int(x) for x in carm.image_size_px),
        float(carm.primary_angle_deg),
        float(carm.secondary_angle_deg),
        float(carm.source_to_isocenter_mm),
    )
