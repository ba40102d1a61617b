"""``graft_mesh``: the deployed graft, its centreline and the robot's target paths.

Subscribes ``stent/segment_poses`` (PoseArray) and ``stent/segment_status`` (the
per-segment statuses from ``segment_pose``, decoded by
:func:`msg_adapters.msg_to_segment_statuses`: status, radial scale and ``pose_index``,
which PoseArray entry is which segment), paired by stamp: poses wait for their status
while a status publisher exists; without one, a PoseArray with one pose per segment
(index = segment) counts every valid pose as ``ok`` with radial scale 1. It builds the
shape (:class:`stent_instantiation.shape.builder.ShapeBuilder`: failed segments
interpolated, continuity constraints, graft-gap interpolation) with the plausibility
check of ``solve`` after the shape stage (:func:`stent_instantiation.pipeline.plausible_shape`,
:class:`~stent_instantiation.pose.plausibility.PlausibilityConfig` defaults, the frame's
C-arm with its intrinsics from ``stent/camera_info``): a segment the shape stage moves
out of plausibility is made failed (interpolated) and named in a WARN on
``/diagnostics``; a frame left without two adjacent posed segments publishes nothing
(a rejected frame, the reasons on ``/diagnostics``). Otherwise it publishes, stamped
with the image's stamp and in the poses' frame:

1. ``stent/targets/<name>`` (nav_msgs/Path), one per fenestration / scallop, from the
   centreline's end to the hole centre, every 1 mm;
2. ``stent/target_paths`` (visualization_msgs/MarkerArray, a DELETEALL first): the same
   paths, hole centres, outward normals and the centreline, for RViz;
3. ``stent/centerline`` (nav_msgs/Path), every 1 mm from the distal end;
4. at most every ``mesh_period_s``: ``stent/graft_mesh`` (Marker TRIANGLE_LIST, the graft
   at ``mesh_height_step_mm`` x ``mesh_angle_step_deg``), ``stent/graft_mesh_shape``
   (shape_msgs/Mesh of the same vertices and faces, for planners, always in the
   isocenter frame: the message has no header) and ``stent/stent_wires`` (MarkerArray, a
   DELETEALL first, one LINE_STRIP per stent).

Paths and meshes are reliable + transient-local: a late subscriber gets the last ones.
Every output is published as CDR bytes written by NumPy into serialised templates (the
``*_bytes`` adapters of ``msg_adapters``; the graft's faces are checked and laid out
once per design, :class:`msg_adapters.mesh.MeshSerializer`): the same messages, field
by field, without an rclpy object per point (a few ms per frame less).
The shape is built in the X-ray source frame (the continuity weights are defined along
the viewing rays). Poses whose frame is ``isocenter_frame`` are taken there and back with
the C-arm of ``carm_file`` / ``fluoro/carm``; any other frame id is the source frame
(the camera frame of the image the poses came from, ``source_frame`` when empty) and is
kept on the outputs. Topic names are relative.
"""

from __future__ import annotations

import re
import time
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Path
from shape_msgs.msg import Mesh
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters import (
    DiagnosticLevel,
    FrameMap,
    SegmentPoses,
    SegmentReport,
    msg_to_poses,
    msg_to_segment_statuses,
)
from msg_adapters.mesh import MeshSerializer
from msg_adapters.path import polyline_to_path_bytes
from msg_adapters.rviz import polylines_to_marker_array_bytes, targets_to_marker_array_bytes
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.geometry.mesh import build_mesh
from stent_instantiation.io.resources import resolve_design
from stent_instantiation.nodes.carm_source import CArmSource
from stent_instantiation.nodes.pipeline_node import (
    LATCHED_QOS,
    RELIABLE_QOS,
    FrameRejectedError,
    Param,
    PipelineNode,
    carm_file_param,
    design_file_param,
)
from stent_instantiation.pipeline import InstantiatorConfig, PlausibleShape, plausible_shape
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.shape.builder import Shape, ShapeBuilder
from stent_instantiation.shape.targets import Target
from stent_instantiation.stopwatch import elapsed_ms

PARAMS = (
    design_file_param(),
    carm_file_param("isocenter-frame poses"),
    Param("mesh_height_step_mm", 4.0, "graft mesh ring spacing (mm)", bounds=(0.5, 50.0)),
    Param("mesh_angle_step_deg", 6.0, "graft mesh angular step (deg)", bounds=(1.0, 45.0)),
    Param(
        "mesh_period_s",
        0.2,
        "least time between mesh publications (s; 0 = every frame)",
        bounds=(0.0, 3600.0),
    ),
    Param("stent_wire_stride", 8, "publish every k-th stent wire point", bounds=(1, 100)),
)


def topic_name(name: str) -> str:
    """A valid ROS topic token for a hole name (letters, digits, ``_``; no leading digit)."""
    token = re.sub(r"[^A-Za-z0-9_]", "_", name).strip("_") or "target"
    return f"t_{token}" if token[0].isdigit() else token


#: Segment statuses (and poses waiting for theirs) kept, by stamp.
_KEPT_STAMPS = 32

Stamp = tuple[int, int]


def _stamp(msg: Any) -> Stamp:
    return (msg.header.stamp.sec, msg.header.stamp.nanosec)


def _usable_scale(value: float) -> float:
    """A radial scale to build with: 1 unless it is a finite positive number."""
    return value if np.isfinite(value) and value > 0 else 1.0


class GraftMeshNode(PipelineNode):
    """The shape / mesh / paths node (module docstring)."""

    DIAGNOSTIC_TASK = "graft shape"

    def __init__(self, **kwargs: Any) -> None:
        self._design: Design | None = None
        self._pub_targets: dict[str, Any] = {}
        self._statuses: OrderedDict[Stamp, list[SegmentReport]] = OrderedDict()
        self._pending: OrderedDict[Stamp, PoseArray] = OrderedDict()
        self._last_mesh_time = -np.inf
        self._config = InstantiatorConfig()  # solve's plausibility margins
        self._failed_after_shape = 0
        super().__init__("graft_mesh", PARAMS, **kwargs)

    def configure(self) -> None:
        """Load the design (its mesh, its target topics) and the C-arm; create the topics."""
        # The frame's intrinsics too: the plausibility check's field of view is the image's.
        self.carm_source = CArmSource(self)
        self._pub_centerline = self.output(Path, "stent/centerline", LATCHED_QOS)
        self._pub_markers = self.output(MarkerArray, "stent/target_paths", LATCHED_QOS)
        self._pub_mesh = self.output(Marker, "stent/graft_mesh", LATCHED_QOS)
        self._pub_shape = self.output(Mesh, "stent/graft_mesh_shape", LATCHED_QOS)
        self._pub_wires = self.output(MarkerArray, "stent/stent_wires", LATCHED_QOS)
        self._setup_design(self.param("design_file"), {})
        # Statuses are not counted as frames: the poses are.
        self._status_sub = self.subscribe(
            DiagnosticArray, "stent/segment_status", self._on_status, RELIABLE_QOS, frames=False
        )
        self.subscribe(PoseArray, "stent/segment_poses", self._on_poses, RELIABLE_QOS)

    def release(self) -> None:
        """Drop the design, its mesh and the statuses and poses waiting to be paired."""
        self._design = None
        self._pub_targets = {}
        self._statuses.clear()
        self._pending.clear()

    def _setup_design(self, design_file: str, changes: Mapping[str, Any]) -> None:
        get = lambda k: changes.get(k, self.param(k))  # noqa: E731
        design: Design = load_design(resolve_design(design_file))
        mesh = build_mesh(design, get("mesh_height_step_mm"), get("mesh_angle_step_deg"), 4)
        self._design = design
        self._builder = ShapeBuilder(design, mesh)
        self._mesh_serializer = MeshSerializer(mesh.graft.faces)
        self._markers_local = np.stack(
            [design.segment_markers_local(i) for i in range(len(design.segments))]
        )
        for pub in self._pub_targets.values():
            self.drop_output(pub)  # the previous design's holes
        self._pub_targets = {
            hole.name: self.output(Path, f"stent/targets/{topic_name(hole.name)}", LATCHED_QOS)
            for hole in design.holes
        }

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        """Rebuild the design's mesh and target topics, or load a new C-arm file, at once."""
        if {"design_file", "mesh_height_step_mm", "mesh_angle_step_deg"} & set(values):
            self._setup_design(values.get("design_file", self.param("design_file")), values)
        if "carm_file" in values:
            self.carm_source.set_file(values["carm_file"])

    def diagnostic_values(self) -> dict[str, Any]:
        """The ``design``, its number of ``targets`` and the segments failed after the shape.

        ``segments_failed_after_shape``: segments the shape stage moved out of
        plausibility (made failed), counted over every frame.
        """
        failed = {"segments_failed_after_shape": self._failed_after_shape}
        if self._design is None:
            return {"design": "", "targets": 0, **failed}
        return {"design": self._design.name, "targets": len(self._design.holes), **failed}

    # ------------------------------------------------------------------ callbacks
    def _on_status(self, msg: DiagnosticArray) -> None:
        if not self.active:  # its poses are not processed either
            return
        try:
            reports = msg_to_segment_statuses(msg)
        except Exception as exc:  # the decoder names the status, the key and the value
            self.reject(msg.header.stamp, f"bad segment status: {exc}", DiagnosticLevel.WARN)
            return
        key = _stamp(msg)
        waiting = self._pending.pop(key, None)
        if waiting is not None:
            self._run(waiting, reports)
            return
        self._statuses[key] = reports
        while len(self._statuses) > _KEPT_STAMPS:
            self._statuses.popitem(last=False)

    def _on_poses(self, msg: PoseArray) -> None:
        key = _stamp(msg)
        reports = self._statuses.pop(key, None)
        if reports is None and self.count_publishers(self._status_sub.topic_name) > 0:
            # Its status is on the way (segment_pose sends it first): wait for it; poses
            # still waiting from earlier frames go on without one.
            while self._pending:
                _, older = self._pending.popitem(last=False)
                self._run(older, None)
            self._pending[key] = msg
            return
        self._run(msg, reports)

    def _run(self, msg: PoseArray, reports: list[SegmentReport] | None) -> None:
        self.run_frame(msg.header.stamp, lambda: self._process(msg, reports))

    def _frame_map(self, frame_id: str) -> FrameMap:
        """The map from the source frame to the poses' frame (module docstring)."""
        frame = frame_id or self.param("source_frame")
        if frame == self.param("isocenter_frame"):
            return FrameMap.isocenter(self.carm_source.carm, frame)
        return FrameMap.source(frame)

    def _segment_poses(self, msg: PoseArray, reports: list[SegmentReport] | None) -> SegmentPoses:
        """Per-segment poses of ``msg``, through the statuses' index map when given."""
        n = len(self._design.segments)
        if reports is not None and len(reports) != n:
            raise FrameRejectedError(
                f"{len(reports)} segment statuses for design {self._design.name!r} "
                f"with {n} segments"
            )
        if reports is None and len(msg.poses) != n:
            raise FrameRejectedError(
                f"{len(msg.poses)} poses and no segment status (pose_index) for design "
                f"{self._design.name!r} with {n} segments"
            )
        try:
            return msg_to_poses(
                msg, pose_index=None if reports is None else [r.pose_index for r in reports]
            )
        except Exception as exc:
            raise FrameRejectedError(str(exc)) from exc

    def _process(self, msg: PoseArray, reports: list[SegmentReport] | None) -> bool:
        n = len(self._design.segments)
        poses = self._segment_poses(msg, reports)
        to_out = self._frame_map(msg.header.frame_id)
        frame = to_out.frame_id
        R, t = to_out.poses_to_source(poses.R, poses.t_mm)
        if reports is None:
            given, scales, reasons = [SegmentStatus.OK] * n, [1.0] * n, [""] * n
        else:
            given = [r.status for r in reports]
            scales = [_usable_scale(r.radial_scale) for r in reports]
            reasons = [r.reason for r in reports]
        status = [
            (s if s in (SegmentStatus.OK, SegmentStatus.AMBIGUOUS) else SegmentStatus.OK)
            if ok
            else SegmentStatus.FAILED
            for s, ok in zip(given, poses.valid, strict=True)
        ]
        t0 = time.perf_counter()
        # ShapeError (too few plausible segments) -> a rejected frame (run_frame)
        checked = plausible_shape(
            self._builder,
            self.carm_source.carm_at(msg.header.stamp),
            R,
            t,
            np.asarray(scales, dtype=float),
            status,
            reasons,
            self._config,
            self._markers_local,
        )
        self.stats.add_latency("shape", elapsed_ms(t0))
        self._report_failed_after_shape(checked, msg.header.stamp)
        shape = checked.shape
        t_paths = time.perf_counter()
        self._publish_paths(shape, to_out, msg.header.stamp, frame)
        self.stats.add_latency("paths", elapsed_ms(t_paths))
        now = time.monotonic()
        if now - self._last_mesh_time >= self.param("mesh_period_s"):
            self._last_mesh_time = now
            t1 = time.perf_counter()
            self._publish_mesh(shape, to_out, msg.header.stamp, frame)
            self.stats.add_latency("mesh_msg", elapsed_ms(t1))
        return True

    def _report_failed_after_shape(self, checked: PlausibleShape, stamp: Any) -> None:
        """A WARN on ``/diagnostics`` naming the segments made failed after the shape stage."""
        if not checked.failed_after_shape:
            return
        self._failed_after_shape += len(checked.failed_after_shape)
        why = "; ".join(f"segment {i}: {checked.reasons[i]}" for i in checked.failed_after_shape)
        self.warn(f"segments failed after the shape stage, interpolated: {why}", stamp)

    def _publish_paths(self, shape: Shape, to_out: FrameMap, stamp: Any, frame: str) -> None:
        targets = [
            Target(
                tg.name,
                tg.kind,
                to_out.points(tg.center_mm[None])[0],
                to_out.points(tg.normal[None], direction=True)[0],
                to_out.points(tg.path_mm),
            )
            for tg in shape.targets
        ]
        centerline = to_out.points(shape.centerline_mm)
        for tg in targets:
            pub = self._pub_targets.get(tg.name)
            if pub is not None:
                pub.publish(polyline_to_path_bytes(tg.path_mm, stamp, frame))
        self._pub_markers.publish(targets_to_marker_array_bytes(targets, centerline, stamp, frame))
        self._pub_centerline.publish(polyline_to_path_bytes(centerline, stamp, frame))

    def _publish_mesh(self, shape: Shape, to_out: FrameMap, stamp: Any, frame: str) -> None:
        graft = shape.mesh.graft
        if graft.faces is not self._mesh_serializer.faces:  # the shape builder keeps them
            self._mesh_serializer = MeshSerializer(graft.faces)
        serializer = self._mesh_serializer
        vertices = to_out.points(graft.vertices)
        self._pub_mesh.publish(serializer.marker_bytes(vertices, stamp, frame))
        iso = self.param("isocenter_frame")
        if frame != iso:
            vertices = FrameMap.isocenter(self.carm_source.carm, iso).points(graft.vertices)
        self._pub_shape.publish(serializer.shape_msg_bytes(vertices))
        k = self.param("stent_wire_stride")
        wires = [to_out.points(np.vstack([s.path[::k], s.path[:1]])) for s in shape.mesh.stents]
        self._pub_wires.publish(polylines_to_marker_array_bytes(wires, stamp, frame))
