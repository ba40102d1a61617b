"""Intrinsics from ``sensor_msgs/CameraInfo``: conversion, the sibling topic, the graph.

CameraInfo with other intrinsics (fx scaled 1.1, the principal point moved) changes the
graph's poses exactly as the core's classification + RPnP on a C-arm built from those
intrinsics does, and the difference from the configured C-arm is a WARN diagnostic with
both values. DDS on loopback, domains 89 and 90.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image

from msg_adapters import cloud_to_markers, image_to_msg
from msg_adapters.camera_info import (
    CameraInfoConversionError,
    Intrinsics,
    camera_info_to_intrinsics,
    carm_with_intrinsics,
    intrinsics_differences,
    intrinsics_to_camera_info,
)
from stent_instantiation.classify import classify_markers
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.nodes.bringup import PerNodeExecutors, create_pipeline
from stent_instantiation.nodes.carm_source import carm_from_json
from stent_instantiation.nodes.fluoro_ingest import camera_info_topic
from stent_instantiation.nodes.pipeline_node import RELIABLE_QOS
from stent_instantiation.nodes.tools.graph_run import GraphHarness, read_bag_frames, stamp_key
from stent_instantiation.pipeline import InstantiatorConfig, refine_segment_poses

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
BAG = Path(__file__).parents[1] / "data" / "sim_fenestrated.mcap"
DESIGN = load_design(resolve_design("fenestrated"))
CARM = load_carm(resolve_carm(DEFAULT_CARM))


def test_camera_info_binning_and_roi_give_the_image_intrinsics() -> None:
    full = Intrinsics(2000.0, 2100.0, 1030.0, 1010.0, 2048, 2048)
    msg = intrinsics_to_camera_info(full, (1, 2), "xray_source")
    assert camera_info_to_intrinsics(msg) == full
    msg.binning_x, msg.binning_y = 2, 4
    msg.roi.x_offset, msg.roi.y_offset, msg.roi.width, msg.roi.height = 24, 16, 1000, 2000
    got = camera_info_to_intrinsics(msg)
    assert got == Intrinsics(1000.0, 525.0, 503.0, 248.5, 500, 500)
    msg.roi.width = 2040  # 24 + 2040 > 2048
    with pytest.raises(CameraInfoConversionError, match="roi"):
        camera_info_to_intrinsics(msg)
    msg = intrinsics_to_camera_info(full, (1, 2), "xray_source")
    msg.k = [0.0] * 9
    with pytest.raises(CameraInfoConversionError, match="fx"):
        camera_info_to_intrinsics(msg)


def test_carm_with_intrinsics_keeps_the_geometry_and_takes_the_pinhole() -> None:
    base = Intrinsics.of_carm(CARM)
    assert carm_with_intrinsics(CARM, base, "x") is CARM
    other = Intrinsics(base.fx * 1.1, base.fy * 1.1, base.cx + 12.0, base.cy - 7.0, 512, 512)
    carm = carm_with_intrinsics(CARM, other, "fluoro/camera_info")
    assert np.allclose(carm.f_px, [other.fx, other.fy])  # fx = SID / pixel spacing
    assert carm.principal_point_px == pytest.approx((other.cx, other.cy))
    assert carm.source_to_detector_mm == CARM.source_to_detector_mm
    assert carm.source_to_isocenter_mm == CARM.source_to_isocenter_mm
    assert Intrinsics.of_carm(carm) == pytest.approx(other)
    diffs = intrinsics_differences(CARM, other, 0.5, "C-arm flat_panel_512")
    assert [d.split()[0] for d in diffs] == ["fx", "fy", "cx", "cy"]
    assert f"{other.fx:.6g} px (camera_info)" in diffs[0]
    assert f"{base.fx:.6g} px (C-arm flat_panel_512)" in diffs[0]
    assert intrinsics_differences(CARM, base, 0.5) == []


def test_camera_info_topic_is_the_image_sibling() -> None:
    assert camera_info_topic("/fluoro/image_raw") == "/fluoro/camera_info"
    assert camera_info_topic("/cath1/carm/image") == "/cath1/carm/camera_info"
    assert camera_info_topic("image_raw") == "camera_info"
    assert camera_info_topic("/image_raw") == "/camera_info"


def _core_poses(carm, markers_msg, labeled_msg):
    """The node's core calls (classification with the graph's labels, refinement)."""
    markers = cloud_to_markers(labeled_msg, required=("u", "v"))
    scores = cloud_to_markers(markers_msg).score
    known = np.column_stack([markers.segment, markers.type])
    cls = classify_markers(DESIGN, carm, markers.uv, scores, known=known)
    markers_local = np.stack([DESIGN.segment_markers_local(i) for i in range(len(DESIGN.segments))])
    refined = refine_segment_poses(
        DESIGN, carm, markers.uv, cls, InstantiatorConfig(), markers_local
    )
    return refined.R, refined.t


@pytest.mark.slow
def test_camera_info_with_other_intrinsics_changes_the_poses_accordingly() -> None:
    frames = read_bag_frames(str(BAG))[:4]
    carm = carm_from_json(frames[0].carm_json)
    base = Intrinsics.of_carm(carm)
    other = Intrinsics(base.fx * 1.1, base.fy * 1.1, base.cx + 15.0, base.cy - 10.0, 512, 512)
    other_carm = carm_with_intrinsics(carm, other, "test")
    args = ("-p", "image_qos:=reliable", "-p", "publish_ambiguous:=true", "-p", "warm_start:=false")
    with GraphHarness(90, ros_arguments=args) as g:
        info_pub = g.sink.create_publisher(CameraInfo, "fluoro/camera_info", RELIABLE_QOS)
        assert g.wait_for_graph()
        g.publish_carm(frames[0].carm_json)
        deadline = time.monotonic() + 5.0
        while g.nodes[0].count_subscribers("/fluoro/camera_info") == 0:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.3)
        for f in frames:
            info_pub.publish(intrinsics_to_camera_info(other, f.image.header.stamp, "xray_source"))
        time.sleep(0.3)
        g.feed([f.image for f in frames])
        g.settle(0.5)
        outputs = dict(g.frames)
        diagnostics = list(g.diagnostics)
        ingest = g.nodes[0]
        assert ingest.camera_info_used == len(frames) and ingest.camera_info_missing == 0
    moved = []
    for f in frames:
        out = outputs[stamp_key(f.image.header)]
        poses = out.segment_poses()
        assert poses.valid.sum() >= 4
        R, t = _core_poses(other_carm, out.markers_2d, out.labeled)
        _, t0 = _core_poses(carm, out.markers_2d, out.labeled)
        v = poses.valid
        assert np.allclose(poses.t_mm[v], t[v], atol=1e-3)
        assert np.allclose(poses.R[v], R[v], atol=1e-6)
        moved.append(np.linalg.norm(poses.t_mm[v] - t0[v], axis=1).min())
    # 10 % more focal length: the segments are ~10 % further (tens of mm), not the same.
    assert min(moved) > 20.0
    warnings = [
        st.message for d in diagnostics for st in d.status if "camera_info differs" in st.message
    ]
    assert len(warnings) == 1  # once per distinct difference
    assert f"fx {other.fx:.6g} px (camera_info) vs {base.fx:.6g} px" in warnings[0]
    assert "using camera_info" in warnings[0]


def test_frames_without_camera_info_when_required_are_rejected() -> None:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=89)
    params = [Parameter("camera_info_required", value=True)]
    nodes = create_pipeline(ctx, names=["fluoro_ingest"], parameter_overrides=params)
    (ingest,) = nodes
    runner = PerNodeExecutors(nodes, ctx)
    runner.start()
    feeder = rclpy.create_node("camera_info_feeder", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(feeder)
    got: list[Image] = []
    feeder.create_subscription(Image, "stent/image", got.append, RELIABLE_QOS)
    images = feeder.create_publisher(Image, "fluoro/image_raw", RELIABLE_QOS)
    infos = feeder.create_publisher(CameraInfo, "fluoro/camera_info", RELIABLE_QOS)
    rng = np.random.default_rng(3)

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)

    try:
        spin(0.6)
        frame = rng.integers(1000, 3000, (512, 512)).astype(np.uint16)
        images.publish(image_to_msg(frame, "mono16", (7, 0)))
        spin(0.5)
        assert got == [] and ingest.stats.rejected == 1
        assert "camera_info_required" in ingest.stats.last_reason
        infos.publish(intrinsics_to_camera_info(Intrinsics.of_carm(CARM), (8, 0), "xray_source"))
        spin(0.3)
        images.publish(image_to_msg(frame, "mono16", (8, 0)))
        spin(0.5)
        assert [m.header.stamp.sec for m in got] == [8]
        assert ingest.camera_info_mismatch == ""  # the same intrinsics as the C-arm
    finally:
        runner.stop()
        runner.join(2.0)
        ingest.destroy_node()
        rclpy.try_shutdown(context=ctx)
