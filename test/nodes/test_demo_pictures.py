"""The demo report's pictures (demo_job): inputs from the graph's messages, no graph run."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread
from sensor_msgs.msg import Image
from visualization_msgs.msg import MarkerArray

from msg_adapters import (
    SegmentReport,
    mesh_to_marker,
    polyline_to_path,
    poses_to_msg,
    segment_status_msg,
)
from stent_instantiation.geometry.mesh import build_mesh
from stent_instantiation.nodes.tools import demo_job
from stent_instantiation.nodes.tools.graph_accuracy import frame_accuracy
from stent_instantiation.nodes.tools.graph_run import BagFrame, FrameOutputs
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.shape.builder import ShapeBuilder

OK, AMB, FAILED, INTERP = (
    SegmentStatus.OK,
    SegmentStatus.AMBIGUOUS,
    SegmentStatus.FAILED,
    SegmentStatus.INTERPOLATED,
)


def _status(statuses: list[SegmentStatus]):
    reports = [SegmentReport(i, s, -1 if s == FAILED else i) for i, s in enumerate(statuses)]
    return segment_status_msg(
        reports, (1, 0), "xray_source", node_name="segment_pose", hardware_id=""
    )


@pytest.fixture(scope="module")
def builder(design) -> ShapeBuilder:
    return ShapeBuilder(design, build_mesh(design, 4.0, 6.0, 4))


def _true_poses(design) -> tuple[np.ndarray, np.ndarray]:
    """The graft upright in the image (axis along -y), 800 mm from the source."""
    c, s = math.cos(math.pi / 2), math.sin(math.pi / 2)
    Rx = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    n = len(design.segments)
    R = np.repeat(Rx[None], n, axis=0)
    t = design.segment_centers() @ Rx.T + [0.0, 0.0, 800.0]
    return R, t


def test_status_rows_come_from_the_status_message() -> None:
    msg = _status([OK, AMB, FAILED])
    with_shape = FrameOutputs(status=msg, target_paths=MarkerArray())
    assert demo_job._status_row(with_shape, 3) == [OK, AMB, INTERP]
    assert demo_job._status_row(FrameOutputs(status=msg), 3) == [OK, AMB, FAILED]
    assert demo_job._status_row(FrameOutputs(), 3) == [None, None, None]
    # A segment the design does not have is left out; a missing one stays None.
    assert demo_job._status_row(FrameOutputs(status=msg), 4) == [OK, AMB, FAILED, None]


def test_pictures_of_a_frame_shifted_from_the_truth(tmp_path: Path, design, carm, builder) -> None:
    R, t = _true_poses(design)
    n = len(design.segments)
    truth = builder.build(R, t, [OK] * n)
    shift = np.array([3.0, -2.0, 25.0])  # a raw displacement: aligned away, distance ~0
    graft = truth.mesh.graft
    out = FrameOutputs(
        status=_status([OK] * (n - 1) + [FAILED]),
        target_paths=MarkerArray(),
        mesh=mesh_to_marker(graft.vertices + shift, graft.faces, (1, 0)),
        centerline=polyline_to_path(truth.centerline_mm + shift, (1, 0)),
        targets={tg.name: polyline_to_path(tg.path_mm + shift, (1, 0)) for tg in truth.targets},
    )
    frame = BagFrame(Image(), "", poses_to_msg(R, t, (1, 0)), "")
    log = io.StringIO()
    doc = demo_job._write_pictures(
        tmp_path, [frame, frame], [out, FrameOutputs()], builder, carm, log
    )
    assert doc["graft_views"]["frame"] == 0  # the last frame that has a mesh
    # Not exactly 0: the mesh message's centre is face-weighted (graph_accuracy's rule).
    assert doc["graft_views"]["mean_distance_mm"] < 0.05
    assert "pictures:" in log.getvalue()
    views = imread(tmp_path / doc["graft_views"]["file"])
    assert views.shape[:2] == (760, 1100)
    strip = imread(tmp_path / doc["status_strip"]["file"])
    assert strip.shape[0] >= 160 and strip.shape[1] > 2 * 28
    md = "\n".join(demo_job._pictures_markdown(doc))
    assert "![Frame 0" in md and "(graft_views.png)" in md and "(status_strip.png)" in md
    assert demo_job._pictures_markdown({}) == []


def test_the_picture_distance_is_the_accuracy_tables(tmp_path, design, carm, builder) -> None:
    # A graft 10 % wider than the truth: every vertex about 0.1 r off, after alignment.
    R, t = _true_poses(design)
    n = len(design.segments)
    truth = builder.build(R, t, [OK] * n)
    wide = builder.build(R, t, [OK] * n, np.full(n, 1.1))
    frame = BagFrame(Image(), "", poses_to_msg(R, t, (1, 0)), "")
    out = FrameOutputs(
        status=_status([OK] * n),
        poses=poses_to_msg(R, t, (1, 0)),
        mesh=mesh_to_marker(wide.mesh.graft.vertices, wide.mesh.graft.faces, (1, 0)),
    )
    pic = demo_job._graft_picture(frame, out, builder, carm)
    table = frame_accuracy(out, frame, builder).mesh_distance_mm
    assert pic.distance_mm.mean() == pytest.approx(table, rel=1e-9)
    radius = np.linalg.norm(
        (truth.mesh.graft.vertices - truth.mesh.graft.vertices.mean(axis=0))[:, [0, 2]], axis=1
    )
    assert pic.distance_mm.shape == (len(pic.vertices_mm),)
    assert 0.05 * radius.mean() < pic.distance_mm.mean() < 0.15 * radius.mean()
    # Mapped to the patient frame: a rigid motion, so the mesh keeps its shape.
    verts = wide.mesh.graft.vertices[wide.mesh.graft.faces].reshape(-1, 3)
    np.testing.assert_allclose(
        np.linalg.norm(pic.vertices_mm - pic.vertices_mm[0], axis=1),
        np.linalg.norm(verts - verts[0], axis=1),
        atol=1e-3,
    )
    assert pic.targets == [] and pic.centerline_mm is None
