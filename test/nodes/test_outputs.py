"""RViz-safe outputs: no NaN in the PoseArray, DELETEALL first, the planners' Mesh.

``segment_pose`` and ``graft_mesh`` are fed 2D markers projected from the shipped bag's
true poses (labels known), one segment's markers removed so that it fails; ``graft_mesh``
alone is fed PoseArrays of two designs. DDS on loopback, domain 87; the two harnesses
live in the namespaces ``/poses`` and ``/mesh``.
"""

from __future__ import annotations

import copy
import os
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import Marker

from msg_adapters import (
    XRAY_SOURCE_FRAME,
    DiagnosticLevel,
    FrameMap,
    MarkerDetections,
    marker_to_triangles,
    markers_to_cloud,
    msg_to_poses,
    msg_to_segment_statuses,
    path_to_polyline,
    poses_to_msg,
    shape_msg_to_mesh,
)
from stent_instantiation.geometry.carm import project_points
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import resolve_design
from stent_instantiation.nodes.carm_source import carm_from_json
from stent_instantiation.nodes.pipeline_node import RELIABLE_QOS
from stent_instantiation.nodes.tools.graph_run import GraphHarness, read_bag_frames, stamp_key
from stent_instantiation.pose.status import SegmentStatus

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
DOMAIN = 87
BAG = Path(__file__).parents[1] / "data" / "sim_fenestrated.mcap"
DESIGN = load_design(resolve_design("fenestrated"))
HOLES = [h.name for h in DESIGN.holes]
FAILED_SEGMENT = 2


@pytest.fixture(scope="module")
def bag_frames():
    return read_bag_frames(str(BAG))[:3]


def true_markers(frame, drop: tuple[int, ...] = ()) -> MarkerDetections:
    """Every marker of the frame's true poses, projected, labelled; ``drop``: segments left out."""
    carm = carm_from_json(frame.carm_json)
    gt = msg_to_poses(frame.gt_poses)
    uv, seg, typ = [], [], []
    for i in range(len(DESIGN.segments)):
        if i in drop:
            continue
        local = DESIGN.segment_markers_local(i)
        uv.append(project_points(local @ gt.R[i].T + gt.t_mm[i], carm))
        seg += [i] * len(local)
        typ += list(range(len(local)))
    return MarkerDetections(np.vstack(uv), np.array(seg), np.array(typ), np.ones(len(seg)))


def wait_for(predicate, timeout_s: float = 10.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def push_markers(g: GraphHarness, pub, frame, stamp, drop=()) -> None:
    cloud = markers_to_cloud(true_markers(frame, drop), stamp, XRAY_SOURCE_FRAME)
    pub.publish(cloud)
    key = stamp_key(cloud.header)
    # The centreline and the target paths: topics of their own, in no fixed order.
    assert wait_for(lambda: g.has_paths(key)), g.nodes[0].stats


def assert_finite(msg: PoseArray) -> None:
    values = [
        (p.position.x, p.position.y, p.position.z)
        + (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
        for p in msg.poses
    ]
    assert np.isfinite(np.asarray(values, dtype=float).reshape(-1, 7)).all()


@pytest.fixture(scope="module")
def pose_graph(bag_frames):
    """segment_pose + graft_mesh, fed markers; ambiguous poses published (the default may not)."""
    args = ("-p", "publish_ambiguous:=true", "-p", "mesh_period_s:=0.0")
    with GraphHarness(
        DOMAIN,
        nodes=("segment_pose", "graft_mesh"),
        target_names=HOLES,
        ros_arguments=args,
        namespace="/poses",  # the module's graphs are alive together: apart by namespace
    ) as g:
        pub = g.sink.create_publisher(PointCloud2, "stent/markers_2d", RELIABLE_QOS)
        assert wait_for(lambda: pub.get_subscription_count() > 0)
        assert wait_for(lambda: g.sink.count_publishers("stent/target_paths") > 0)
        g.publish_carm(bag_frames[0].carm_json)
        time.sleep(0.3)
        yield g, pub


def test_a_failed_segment_is_left_out_and_mapped_by_its_status(pose_graph, bag_frames) -> None:
    g, pub = pose_graph
    frame = bag_frames[0]
    push_markers(g, pub, frame, (10, 1), drop=(FAILED_SEGMENT,))
    out = g.frames[(10, 1)]
    assert out.poses is not None and out.status is not None
    assert_finite(out.poses)
    reports = msg_to_segment_statuses(out.status)
    assert [r.segment for r in reports] == list(range(len(DESIGN.segments)))
    failed = reports[FAILED_SEGMENT]
    assert failed.status == SegmentStatus.FAILED and failed.pose_index == -1
    assert failed.level == DiagnosticLevel.ERROR and failed.n_markers == 0
    posed = [r for r in reports if r.pose_index >= 0]
    assert [r.pose_index for r in posed] == list(range(len(out.poses.poses)))
    assert len(out.poses.poses) == len(DESIGN.segments) - 1  # the others, ambiguous or ok
    # Read through the index map, each entry is its segment's pose (the true one here).
    poses = out.segment_poses()
    np.testing.assert_array_equal(poses.valid, [r.pose_index >= 0 for r in reports])
    gt = msg_to_poses(frame.gt_poses)
    ok = poses.valid
    np.testing.assert_allclose(poses.t_mm[ok], gt.t_mm[ok], atol=2.0)
    # The shape is still built: the failed segment interpolated between its neighbours.
    assert out.centerline is not None and len(out.centerline.poses) > 10
    assert set(out.targets) == set(HOLES)


def test_nan_and_zero_stay_available_as_opt_in(pose_graph, bag_frames) -> None:
    g, pub = pose_graph
    pose_node = g.nodes[0]
    try:
        for k, encoding in enumerate(("nan", "zero")):
            assert pose_node.set_parameters([Parameter("failed_encoding", value=encoding)])[
                0
            ].successful
            push_markers(g, pub, bag_frames[1], (11, k), drop=(FAILED_SEGMENT,))
            out = g.frames[(11, k)]
            assert len(out.poses.poses) == len(DESIGN.segments)  # index = segment
            reports = msg_to_segment_statuses(out.status)
            assert [r.pose_index for r in reports] == list(range(len(DESIGN.segments)))
            p = out.poses.poses[FAILED_SEGMENT]
            values = [p.position.x, p.orientation.x, p.orientation.w]
            assert np.isnan(values).all() if encoding == "nan" else values == [0.0] * 3
            assert not out.segment_poses().valid[FAILED_SEGMENT]
            assert out.centerline is not None
    finally:
        pose_node.set_parameters([Parameter("failed_encoding", value="omit")])
    r = pose_node.set_parameters([Parameter("failed_encoding", value="inf")])[0]
    assert not r.successful and "failed_encoding" in r.reason


def test_unpublished_ambiguous_segments_are_left_out_too(pose_graph, bag_frames) -> None:
    g, pub = pose_graph
    pose_node = g.nodes[0]
    try:
        pose_node.set_parameters([Parameter("publish_ambiguous", value=False)])
        cloud = markers_to_cloud(
            true_markers(bag_frames[2], drop=(FAILED_SEGMENT,)), (12, 0), XRAY_SOURCE_FRAME
        )
        pub.publish(cloud)
        assert wait_for(lambda: g.frames[(12, 0)].poses is not None)
    finally:
        pose_node.set_parameters([Parameter("publish_ambiguous", value=True)])
    out = g.frames[(12, 0)]
    assert_finite(out.poses)
    reports = msg_to_segment_statuses(out.status)
    published = [r.segment for r in reports if r.pose_index >= 0]
    assert published == [r.segment for r in reports if r.status == SegmentStatus.OK]
    assert len(out.poses.poses) == len(published)


# --------------------------------------------------------------------------- graft_mesh alone


def design_poses(design, R0: np.ndarray, t0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every segment's pose for the whole graft at ``p_cam = R0 p_graft + t0``."""
    centres = design.segment_centers()
    n = len(centres)
    return np.repeat(R0[None], n, axis=0), centres @ R0.T + t0


#: The graft across the view: its axis along the image rows, 800 mm from the focal spot.
R_VIEW = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
T_VIEW = np.array([0.0, 60.0, 800.0])


@pytest.fixture(scope="module")
def mesh_graph(bag_frames):
    """graft_mesh alone: no status publisher, so a PoseArray of one pose per segment."""
    with GraphHarness(
        DOMAIN, nodes=("graft_mesh",), ros_arguments=("-p", "mesh_period_s:=0.0"), namespace="/mesh"
    ) as g:
        pub = g.sink.create_publisher(PoseArray, "stent/segment_poses", RELIABLE_QOS)
        assert wait_for(lambda: pub.get_subscription_count() > 0)
        g.publish_carm(bag_frames[0].carm_json)
        time.sleep(0.3)
        yield g, pub


def push_poses(g, pub, design, stamp, frame_id: str = XRAY_SOURCE_FRAME) -> None:
    R, t = design_poses(design, R_VIEW, T_VIEW)
    msg = poses_to_msg(R, t, stamp, frame_id)
    pub.publish(msg)
    key = stamp_key(msg.header)
    assert wait_for(
        lambda: g.frames[key].wires is not None and g.frames[key].mesh_shape is not None
    ), g.nodes[0].stats


def test_marker_arrays_start_with_delete_all_and_after_a_design_change(mesh_graph) -> None:
    g, pub = mesh_graph
    node = g.nodes[0]
    push_poses(g, pub, DESIGN, (20, 0))
    before = g.frames[(20, 0)]
    for array in (before.target_paths, before.wires):
        assert array.markers[0].action == Marker.DELETEALL
        assert all(m.action == Marker.ADD for m in array.markers[1:])
    namespaces = {m.ns for m in before.target_paths.markers[1:]}
    assert namespaces == {"centerline", "target_paths", "target_centers", "target_normals"}
    assert len(before.wires.markers) == 1 + len(DESIGN.segments)
    try:
        # A design without holes and with six stents: the old markers must all go.
        iliac = load_design(resolve_design("iliac"))
        assert node.set_parameters([Parameter("design_file", value="iliac")])[0].successful
        push_poses(g, pub, iliac, (21, 0))
        after = g.frames[(21, 0)]
        assert after.target_paths.markers[0].action == Marker.DELETEALL
        assert [m.ns for m in after.target_paths.markers[1:]] == ["centerline"]
        assert after.wires.markers[0].action == Marker.DELETEALL
        assert len(after.wires.markers) == 1 + len(iliac.segments)
    finally:
        node.set_parameters([Parameter("design_file", value="fenestrated")])


def test_planners_mesh_has_the_markers_vertices_in_the_isocenter_frame(
    mesh_graph, bag_frames
) -> None:
    g, pub = mesh_graph
    push_poses(g, pub, DESIGN, (22, 0))
    out = g.frames[(22, 0)]
    vertices, faces = shape_msg_to_mesh(out.mesh_shape)
    marker_points, _ = marker_to_triangles(out.mesh)
    assert len(faces) * 3 == len(marker_points)
    assert len(vertices) < len(marker_points)  # shared vertices, not one per corner
    iso = FrameMap.isocenter(carm_from_json(bag_frames[0].carm_json))
    np.testing.assert_allclose(
        vertices[faces].reshape(-1, 3), iso.points(marker_points), atol=1e-6, rtol=0
    )


def test_graft_mesh_keeps_any_source_frame_id_and_maps_the_isocenter_one(
    mesh_graph, bag_frames
) -> None:
    g, pub = mesh_graph
    push_poses(g, pub, DESIGN, (23, 0), frame_id="cath1_xray_optical")
    out = g.frames[(23, 0)]
    for msg in (out.centerline, out.mesh, out.target_paths.markers[1]):
        assert msg.header.frame_id == "cath1_xray_optical"
    # The same graft given in the isocenter frame gives the same (mapped) centreline.
    carm = carm_from_json(bag_frames[0].carm_json)
    iso = FrameMap.isocenter(carm)
    R, t = design_poses(DESIGN, R_VIEW, T_VIEW)
    R_i, t_i = iso.poses(R, t)
    msg = poses_to_msg(R_i, t_i, (24, 0), "carm_isocenter")
    pub.publish(copy.deepcopy(msg))
    assert wait_for(lambda: g.frames[(24, 0)].centerline is not None)
    iso_line = path_to_polyline(g.frames[(24, 0)].centerline)
    assert g.frames[(24, 0)].centerline.header.frame_id == "carm_isocenter"
    np.testing.assert_allclose(iso_line, iso.points(path_to_polyline(out.centerline)), atol=1e-6)


def test_a_frame_the_core_refuses_is_a_warn_and_the_summary_says_so(mesh_graph) -> None:
    g, pub = mesh_graph
    node = g.nodes[0]
    n = len(DESIGN.segments)
    before = node.stats.rejected
    pub.publish(poses_to_msg(np.full((n, 3, 3), np.nan), np.full((n, 3), np.nan), (25, 0)))
    assert wait_for(lambda: node.stats.rejected == before + 1)

    def shape_rejections() -> list:
        return [
            st
            for d in list(g.diagnostics)
            for st in d.status
            if st.name == "graft_mesh: graft shape" and "ShapeError" in st.message
        ]

    assert wait_for(shape_rejections)
    rejections = shape_rejections()
    assert {st.level for st in rejections} == {bytes([DiagnosticLevel.WARN])}
    assert rejections[0].hardware_id == "flat_panel_512"  # the C-arm's name
    level, message = node.summary_level()
    assert level == DiagnosticLevel.WARN and "rejected" in message
