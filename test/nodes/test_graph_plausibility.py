"""The graph applies ``solve``'s plausibility after the shape stage too (issue #19).

``segment_pose`` + ``graft_mesh`` are fed 2D markers: the singular real-background frame
that ``Instantiator.solve`` refuses only after the shape stage (its segment pairs given
the same detections are pulled on top of each other) publishes poses but no path, the
reason on ``/diagnostics``; a good frame (the shipped bag's true markers) publishes the
paths ``solve`` gives. ``graft_mesh`` alone is fed a PoseArray whose shape stage makes
two segments failed: the graft is published without them and a WARN names them.

DDS on loopback, domains 95 (the pair) and 96 (``graft_mesh`` alone).
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseArray
from sensor_msgs.msg import PointCloud2

from msg_adapters import (
    XRAY_SOURCE_FRAME,
    DiagnosticLevel,
    MarkerDetections,
    markers_to_cloud,
    msg_to_poses,
    path_to_polyline,
    poses_to_msg,
)
from stent_instantiation.geometry.carm import CArm, load_carm, project_points
from stent_instantiation.geometry.design import load_design
from stent_instantiation.geometry.mesh import build_mesh
from stent_instantiation.io.markers_json import read_markers_file
from stent_instantiation.io.resources import resolve_carm, resolve_design
from stent_instantiation.nodes.carm_source import carm_from_json
from stent_instantiation.nodes.pipeline_node import RELIABLE_QOS
from stent_instantiation.nodes.tools.graph_run import GraphHarness, read_bag_frames
from stent_instantiation.pipeline import (
    Instantiator,
    plausible_shape,
)
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.shape.builder import ShapeBuilder, ShapeError

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
DATA = Path(__file__).parents[1] / "data"
REPRO = DATA / "fuzz" / "solve"
BAG = DATA / "sim_fenestrated.mcap"
DESIGN = load_design(resolve_design("fenestrated"))
HOLES = [h.name for h in DESIGN.holes]
SHAPE_TASK = "graft_mesh: graft shape"
POSED = (SegmentStatus.OK, SegmentStatus.AMBIGUOUS)


def wait_for(predicate, timeout_s: float = 10.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def carm_json(path: Path) -> str:
    """A ``fluoro/carm`` message for a C-arm file (its keys as JSON)."""
    return json.dumps(yaml.safe_load(path.read_text()))


def graft_mesh_statuses(g: GraphHarness, sec: int) -> list:
    """``graft_mesh``'s statuses on ``/diagnostics`` for the frame stamped ``(sec, 0)``."""
    return [
        st
        for d in list(g.diagnostics)
        if (d.header.stamp.sec, d.header.stamp.nanosec) == (sec, 0)
        for st in d.status
        if st.name == SHAPE_TASK
    ]


def use_carm(g: GraphHarness, text: str) -> CArm:
    """Publish ``text`` on ``fluoro/carm`` and wait until every node took it."""
    carm = carm_from_json(text)
    g.publish_carm(text)
    assert wait_for(lambda: all(n.carm_source.carm == carm for n in g.nodes))
    return carm


@pytest.fixture(scope="module")
def bag_frame():
    return read_bag_frames(str(BAG))[0]


@pytest.fixture(scope="module")
def pose_graph():
    """segment_pose + graft_mesh, fed markers; ambiguous poses published (as solve uses them)."""
    args = ("-p", "publish_ambiguous:=true", "-p", "mesh_period_s:=0.0")
    with GraphHarness(
        95, nodes=("segment_pose", "graft_mesh"), target_names=HOLES, ros_arguments=args
    ) as g:
        pub = g.sink.create_publisher(PointCloud2, "stent/markers_2d", RELIABLE_QOS)
        assert wait_for(lambda: pub.get_subscription_count() > 0)
        assert wait_for(lambda: g.sink.count_publishers("stent/target_paths") > 0)
        yield g, pub


def test_the_frame_solve_refuses_after_the_shape_stage_publishes_no_path(pose_graph) -> None:
    g, pub = pose_graph
    carm = use_carm(g, carm_json(REPRO / "carm_1150_780.yaml"))
    uv, _ = read_markers_file(REPRO / "solve_singular_markers.json", DESIGN)
    # The core refuses the frame: after the shape stage (the pairs found on the same
    # detections put on top of each other), or, since the drift check classifies this frame
    # with the wide model, already at classification (P(right) ~0: failed).
    refused = r"after the shape stage: implausible pose: centre|< 0\.01: almost surely wrong"
    with pytest.raises(ShapeError, match=refused):
        Instantiator(DESIGN, carm).solve(uv)

    pose_node, mesh_node = g.nodes[0], g.nodes[1]
    before = pose_node.stats.rejected + mesh_node.stats.rejected
    pub.publish(markers_to_cloud(MarkerDetections(uv), (40, 0), XRAY_SOURCE_FRAME))
    # Refused by segment_pose (no two adjacent posed segments left) or by graft_mesh.
    assert wait_for(lambda: pose_node.stats.rejected + mesh_node.stats.rejected == before + 1)
    g.settle(0.3)
    out = g.frames[(40, 0)]
    assert out.centerline is None and out.target_paths is None and not out.targets
    assert out.mesh is None
    if mesh_node.stats.rejected:  # graft_mesh got the poses: its diagnostic says why
        [status] = graft_mesh_statuses(g, 40)
        assert status.level == bytes([DiagnosticLevel.WARN])
        assert status.message.startswith("rejected frame: ShapeError: no stent segment has")
        assert re.search(refused, status.message)
    else:  # segment_pose refused it: nothing reached graft_mesh
        assert out.poses is None or len(out.poses.poses) == 0
        assert "no stent segment could be posed" in pose_node.stats.last_reason, pose_node.stats


def true_markers(frame) -> MarkerDetections:
    """Every marker of the bag frame's true poses, projected and labelled."""
    carm = carm_from_json(frame.carm_json)
    gt = msg_to_poses(frame.gt_poses)
    uv, seg, typ = [], [], []
    for i in range(len(DESIGN.segments)):
        local = DESIGN.segment_markers_local(i)
        uv.append(project_points(local @ gt.R[i].T + gt.t_mm[i], carm))
        seg += [i] * len(local)
        typ += list(range(len(local)))
    return MarkerDetections(np.vstack(uv), np.array(seg), np.array(typ))


def test_a_good_frame_publishes_the_paths_solve_gives(pose_graph, bag_frame) -> None:
    g, pub = pose_graph
    carm = use_carm(g, bag_frame.carm_json)
    markers = true_markers(bag_frame)
    known = np.column_stack([markers.segment, markers.type])
    expected = Instantiator(DESIGN, carm, reference_mesh=build_mesh(DESIGN, 4.0, 6.0, 4)).solve(
        markers.uv, known=known
    )
    assert all(s.status in POSED and not s.reason for s in expected.segments)

    mesh_node = g.nodes[1]
    rejected, frames_out = mesh_node.stats.rejected, mesh_node.stats.frames_out
    pub.publish(markers_to_cloud(markers, (41, 0), XRAY_SOURCE_FRAME))
    assert wait_for(lambda: g.has_paths((41, 0))), mesh_node.stats
    assert wait_for(lambda: mesh_node.stats.frames_out == frames_out + 1), mesh_node.stats
    assert mesh_node.stats.rejected == rejected
    out = g.frames[(41, 0)]
    np.testing.assert_allclose(
        path_to_polyline(out.centerline), expected.shape.centerline_mm, atol=1e-3, rtol=0
    )
    for target in expected.shape.targets:
        np.testing.assert_allclose(
            path_to_polyline(out.targets[target.name]), target.path_mm, atol=1e-3, rtol=0
        )
    g.settle(0.2)
    assert not [st for st in graft_mesh_statuses(g, 41) if "after the shape stage" in st.message]
    assert mesh_node.diagnostic_values()["segments_failed_after_shape"] == 0


# --------------------------------------------------------------------------- graft_mesh alone

#: The graft across the view (test_outputs.py): its axis along the image rows, 800 mm deep.
R_VIEW = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
T_VIEW = np.array([0.0, 60.0, 800.0])


def doubled_segment_poses() -> tuple[np.ndarray, np.ndarray]:
    """The graft's poses, segment 4 on segment 2's viewing ray 150 mm deeper.

    Every pose is plausible (its own checks and its neighbours'); the shape stage's
    continuity constraints pull segments 2 and 4 onto each other.
    """
    centres = DESIGN.segment_centers()
    R = np.repeat(R_VIEW[None], len(centres), axis=0)
    t = centres @ R_VIEW.T + T_VIEW
    t[4] = t[2] + 150.0 * t[2] / np.linalg.norm(t[2])
    return R, t


@pytest.fixture(scope="module")
def mesh_graph():
    """graft_mesh alone (the shipped default C-arm): one pose per segment, all ``ok``."""
    with GraphHarness(
        96, nodes=("graft_mesh",), target_names=HOLES, ros_arguments=("-p", "mesh_period_s:=0.0")
    ) as g:
        pub = g.sink.create_publisher(PoseArray, "stent/segment_poses", RELIABLE_QOS)
        assert wait_for(lambda: pub.get_subscription_count() > 0)
        yield g, pub


def test_segments_the_shape_stage_moves_are_failed_and_named(mesh_graph) -> None:
    g, pub = mesh_graph
    node = g.nodes[0]
    carm = load_carm(resolve_carm("flat_panel_512"))
    R, t = doubled_segment_poses()
    n = len(R)
    builder = ShapeBuilder(DESIGN, build_mesh(DESIGN, 4.0, 6.0, 4))
    expected = plausible_shape(builder, carm, R, t, np.ones(n), [SegmentStatus.OK] * n)
    assert expected.failed_after_shape == (2, 4)
    before = node.diagnostic_values()["segments_failed_after_shape"]
    pub.publish(poses_to_msg(R, t, (50, 0), XRAY_SOURCE_FRAME))
    assert wait_for(lambda: g.frames[(50, 0)].centerline is not None), node.stats
    out = g.frames[(50, 0)]
    np.testing.assert_allclose(
        path_to_polyline(out.centerline), expected.shape.centerline_mm, atol=1e-3, rtol=0
    )
    # Without the check the shape of all five segments as given is published.
    unchecked = builder.build(R, t, [SegmentStatus.OK] * n, np.ones(n))
    assert not np.allclose(unchecked.centerline_mm[-1], expected.shape.centerline_mm[-1], atol=1)
    assert wait_for(
        lambda: any("after the shape stage" in st.message for st in graft_mesh_statuses(g, 50))
    )
    [warn] = [st for st in graft_mesh_statuses(g, 50) if "after the shape stage" in st.message]
    assert warn.level == bytes([DiagnosticLevel.WARN])
    assert warn.message.startswith("segments failed after the shape stage, interpolated: ")
    assert "segment 2: after the shape stage: implausible pose: centre" in warn.message
    assert "segment 4: after the shape stage: implausible pose: centre" in warn.message
    assert node.diagnostic_values()["segments_failed_after_shape"] == before + 2


def test_a_plausible_graft_passes_unchanged(mesh_graph) -> None:
    g, pub = mesh_graph
    node = g.nodes[0]
    centres = DESIGN.segment_centers()
    R = np.repeat(R_VIEW[None], len(centres), axis=0)
    t = centres @ R_VIEW.T + T_VIEW
    builder = ShapeBuilder(DESIGN, build_mesh(DESIGN, 4.0, 6.0, 4))
    unchecked = builder.build(R, t, [SegmentStatus.OK] * len(R), np.ones(len(R)))
    before = node.diagnostic_values()["segments_failed_after_shape"]
    pub.publish(poses_to_msg(R, t, (51, 0), XRAY_SOURCE_FRAME))
    assert wait_for(lambda: g.frames[(51, 0)].centerline is not None), node.stats
    np.testing.assert_allclose(
        path_to_polyline(g.frames[(51, 0)].centerline), unchecked.centerline_mm, atol=1e-3
    )
    assert node.diagnostic_values()["segments_failed_after_shape"] == before


def test_a_frame_left_without_two_adjacent_segments_is_rejected(mesh_graph) -> None:
    """Segments 0, 2 and 4 only (the others' poses NaN): no two adjacent, no path."""
    g, pub = mesh_graph
    node = g.nodes[0]
    centres = DESIGN.segment_centers()
    R = np.repeat(R_VIEW[None], len(centres), axis=0)
    t = centres @ R_VIEW.T + T_VIEW
    t[[1, 3]] = np.nan
    rejected = node.stats.rejected
    pub.publish(poses_to_msg(R, t, (52, 0), XRAY_SOURCE_FRAME))
    assert wait_for(lambda: node.stats.rejected == rejected + 1), node.stats
    g.settle(0.2)
    assert g.frames[(52, 0)].centerline is None and not g.frames[(52, 0)].targets
    [status] = graft_mesh_statuses(g, 52)
    assert "no two adjacent stent segments have a usable pose (only segment(s) 0, 2, 4)" in (
        status.message
    )
