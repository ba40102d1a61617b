"""Intrinsics from ``sensor_msgs/CameraInfo``: conversion, the sibling topic, the graph.

CameraInfo with other intrinsics (fx scaled 1.1, the principal point moved), each sent a
few ms *after* its image as image_transport's ``CameraPublisher`` does, changes the
graph's poses exactly as the core's classification + RPnP on a C-arm built from those
intrinsics does, in every node, and the difference from the configured C-arm is a WARN
diagnostic with both values. The ingest node alone: a CameraInfo after its image (soon,
and later than ``camera_info_wait_s``, with ``camera_info_required`` true and false), no
wait without a publisher, an explicit remap of the CameraInfo topic, a non-zero ``D``.
DDS on loopback, domains 93 and 94.
"""

from __future__ import annotations

import os
import time
from dataclasses import astuple
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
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
    uncorrected_distortion,
)
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.nodes.bringup import PerNodeExecutors, create_pipeline, ros_args
from stent_instantiation.nodes.carm_source import carm_from_json
from stent_instantiation.nodes.fluoro_ingest import camera_info_topic
from stent_instantiation.nodes.pipeline_node import DIAGNOSTICS_TOPIC, RELIABLE_QOS
from stent_instantiation.nodes.tools.graph_run import GraphHarness, read_bag_frames, stamp_key
from stent_instantiation.pipeline import InstantiatorConfig, classify_frame, refine_segment_poses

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


def _core_poses(carm, markers_msg):
    """The node's core calls (a cold classification of the frame's markers, refinement)."""
    markers = cloud_to_markers(markers_msg)
    cls = classify_frame(DESIGN, carm, markers.uv, markers.score)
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
    # A generous wait: this test is about which intrinsics are used, not about timing
    # (on 2 loaded cores an executor can be late by more than the default 0.1 s).
    args = (
        *("-p", "image_qos:=reliable", "-p", "publish_ambiguous:=true"),
        *("-p", "warm_start:=false", "-p", "camera_info_wait_s:=2.0"),
        # each frame classified on its own, as the core reference below (no tracking)
        *("-p", "tracking:=false"),
    )
    with GraphHarness(94, ros_arguments=args) as g:
        info_pub = g.sink.create_publisher(CameraInfo, "fluoro/camera_info", RELIABLE_QOS)
        image_pub = g.sink.create_publisher(Image, "fluoro/image_raw", RELIABLE_QOS)
        assert g.wait_for_graph()
        g.publish_carm(frames[0].carm_json)
        deadline = time.monotonic() + 5.0
        while (
            g.nodes[0].count_subscribers("/fluoro/camera_info") == 0
            or g.nodes[0].count_publishers("/fluoro/camera_info") == 0
            or image_pub.get_subscription_count() == 0
        ):
            assert time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.3)
        for f in frames:  # as a CameraPublisher: the image, then its info a few ms later
            image_pub.publish(f.image)
            time.sleep(0.005)
            info_pub.publish(intrinsics_to_camera_info(other, f.image.header.stamp, "xray_source"))
            key = stamp_key(f.image.header)
            deadline = time.monotonic() + 20.0
            while g.frames[key].target_paths is None and time.monotonic() < deadline:
                time.sleep(0.02)
        g.settle(0.5)
        outputs = dict(g.frames)
        diagnostics = list(g.diagnostics)
        ingest, segmentation, pose = g.nodes[:3]
        assert ingest.camera_info_used == len(frames) and ingest.camera_info_missing == 0
        assert ingest.camera_info_timeouts == 0 and ingest.camera_info_late == 0
        # Every downstream node used the intrinsics chosen for that stamp, none the latest.
        for node in (segmentation, pose):
            assert node.carm_source.intrinsics_fallbacks == 0
            for f in frames:
                used = Intrinsics.of_carm(node.carm_source.carm_at(f.image.header.stamp))
                assert astuple(used) == pytest.approx(astuple(other))
    moved = []
    for f in frames:
        out = outputs[stamp_key(f.image.header)]
        poses = out.segment_poses()
        assert poses.valid.sum() >= 4
        R, t = _core_poses(other_carm, out.markers_2d)
        _, t0 = _core_poses(carm, out.markers_2d)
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
    fallbacks = [
        st.message for d in diagnostics for st in d.status if "latest received" in st.message
    ]
    assert fallbacks == []


def test_frames_without_camera_info_when_required_are_rejected() -> None:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=93)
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


class IngestRig:
    """``fluoro_ingest`` alone, spun on its own thread, and a feeder node that records.

    Args:
        params: parameter overrides of the ingest node.
        ros_arguments: further ``--ros-args`` (remaps).
        camera_info: whether the feeder publishes ``fluoro/camera_info`` at all.
    """

    def __init__(
        self,
        params: dict[str, object],
        ros_arguments: tuple[str, ...] = (),
        camera_info: bool = True,
    ) -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=93, args=ros_args(None, ros_arguments))
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        (self.ingest,) = create_pipeline(
            self.ctx, names=["fluoro_ingest"], parameter_overrides=overrides
        )
        self.runner = PerNodeExecutors([self.ingest], self.ctx)
        self.runner.start()
        self.feeder = rclpy.create_node("camera_info_feeder", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.feeder)
        self.images: list[Image] = []
        self.infos: list[CameraInfo] = []
        self.warnings: list[str] = []
        f = self.feeder
        f.create_subscription(Image, "stent/image", self.images.append, RELIABLE_QOS)
        f.create_subscription(CameraInfo, "stent/camera_info", self.infos.append, RELIABLE_QOS)
        f.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diag, RELIABLE_QOS)
        self.image_pub = f.create_publisher(Image, "fluoro/image_raw", RELIABLE_QOS)
        self.info_pub = (
            f.create_publisher(CameraInfo, "fluoro/camera_info", RELIABLE_QOS)
            if camera_info
            else None
        )
        self.frame = np.random.default_rng(3).integers(1000, 3000, (512, 512)).astype(np.uint16)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.warnings += [st.message for st in msg.status if st.level == DiagnosticStatus.WARN]

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def connect(self) -> None:
        """Wait until the ingest node sees the feeder's publishers and the feeder its outputs."""
        deadline = time.monotonic() + 5.0
        topic = self.ingest.camera_info_sub.topic_name
        while (
            self.image_pub.get_subscription_count() == 0
            or (self.info_pub is not None and self.ingest.count_publishers(topic) == 0)
            or self.feeder.count_publishers("stent/image") == 0
        ):
            assert time.monotonic() < deadline, "the feeder and the ingest node did not match"
            self.spin(0.05)
        self.spin(0.3)

    def publish_image(self, sec: int) -> None:
        self.image_pub.publish(image_to_msg(self.frame, "mono16", (sec, 0)))

    def publish_info(self, sec: int, intrinsics: Intrinsics) -> None:
        assert self.info_pub is not None
        self.info_pub.publish(intrinsics_to_camera_info(intrinsics, (sec, 0), "xray_source"))

    def close(self) -> None:
        self.runner.stop()
        self.runner.join(2.0)
        self.executor.shutdown()
        self.feeder.destroy_node()  # its publishers leave the graph now, not at GC
        self.ingest.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    def __enter__(self) -> IngestRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


OTHER = Intrinsics(1700.0, 1710.0, 270.0, 240.0, 512, 512)


@pytest.mark.parametrize("required", [False, True])
def test_a_camera_info_a_few_ms_after_its_image_is_used(required: bool) -> None:
    params = {"camera_info_required": required, "camera_info_wait_s": 1.0}
    with IngestRig(params) as rig:
        rig.connect()
        t0 = time.monotonic()
        rig.publish_image(11)
        rig.spin(0.005)
        rig.publish_info(11, OTHER)
        while not rig.images and time.monotonic() - t0 < 3.0:
            rig.spin(0.01)
        rig.spin(0.2)
        ingest = rig.ingest
        assert [m.header.stamp.sec for m in rig.images] == [11]
        # released by its info, not by the end of the 1 s wait
        assert time.monotonic() - t0 < 0.9 + 0.2
        assert ingest.stats.rejected == 0 and ingest.camera_info_used == 1
        assert ingest.camera_info_missing == 0 and ingest.camera_info_timeouts == 0
        infos = [m for m in rig.infos if m.header.stamp.sec == 11]
        assert len(infos) == 1 and camera_info_to_intrinsics(infos[0]) == OTHER
        assert any("camera_info differs" in w for w in rig.warnings)


def test_a_camera_info_later_than_the_wait_leaves_the_configured_carm_and_says_so() -> None:
    with IngestRig({"camera_info_wait_s": 0.1}) as rig:
        rig.connect()
        rig.publish_image(21)
        rig.spin(0.5)  # > camera_info_wait_s: the frame went on without it
        ingest = rig.ingest
        assert [m.header.stamp.sec for m in rig.images] == [21]
        assert camera_info_to_intrinsics(rig.infos[-1]) == Intrinsics.of_carm(CARM)
        assert ingest.camera_info_timeouts == 1 and ingest.camera_info_used == 0
        timeouts = [w for w in rig.warnings if "within camera_info_wait_s = 0.1 s" in w]
        assert len(timeouts) == 1 and "configured C-arm" in timeouts[0]
        rig.publish_info(21, OTHER)  # late
        rig.spin(0.3)
        assert ingest.camera_info_late == 1 and len(rig.images) == 1
        assert any("after its image" in w and "raise it" in w for w in rig.warnings)
        # The next frame's info within the wait is used again.
        rig.publish_image(22)
        rig.spin(0.01)
        rig.publish_info(22, OTHER)
        rig.spin(0.4)
        assert [m.header.stamp.sec for m in rig.images] == [21, 22]
        assert camera_info_to_intrinsics(rig.infos[-1]) == OTHER
        assert ingest.camera_info_used == 1 and ingest.camera_info_timeouts == 1


def test_a_camera_info_later_than_the_wait_when_required_rejects_the_frame() -> None:
    with IngestRig({"camera_info_required": True, "camera_info_wait_s": 0.1}) as rig:
        rig.connect()
        rig.publish_image(31)
        rig.spin(0.5)
        ingest = rig.ingest
        assert rig.images == [] and ingest.stats.rejected == 1
        assert "within camera_info_wait_s = 0.1 s" in ingest.stats.last_reason
        assert "camera_info_required" in ingest.stats.last_reason
        assert ingest.camera_info_timeouts == 1
        assert ingest.diagnostic_values()["camera_info_waiting"] == 0
        rig.publish_info(31, OTHER)
        rig.spin(0.3)
        assert rig.images == [] and ingest.camera_info_late == 1


def test_without_a_camera_info_publisher_a_frame_does_not_wait() -> None:
    with IngestRig({"camera_info_wait_s": 5.0}, camera_info=False) as rig:
        rig.connect()
        deadline = time.monotonic() + 5.0  # another test's publisher leaves the graph
        while rig.ingest.count_publishers(rig.ingest.camera_info_sub.topic_name):
            assert time.monotonic() < deadline
            rig.spin(0.05)
        t0 = time.monotonic()
        rig.publish_image(41)
        while not rig.images and time.monotonic() - t0 < 3.0:
            rig.spin(0.01)
        assert [m.header.stamp.sec for m in rig.images] == [41]
        assert time.monotonic() - t0 < 2.0  # not the 5 s wait
        assert rig.ingest.camera_info_missing == 1 and rig.ingest.camera_info_timeouts == 0


@pytest.mark.parametrize(
    ("remaps", "expected"),
    [
        ((), "/fluoro/camera_info"),
        (("-r", "fluoro/image_raw:=/carm/image_raw"), "/carm/camera_info"),
        (("-r", "fluoro/camera_info:=/driver/info"), "/driver/info"),
        (
            ("-r", "fluoro/image_raw:=/carm/image_raw", "-r", "fluoro/camera_info:=/driver/info"),
            "/driver/info",
        ),
    ],
)
def test_an_explicit_camera_info_remap_wins_over_the_image_sibling(
    remaps: tuple[str, ...], expected: str
) -> None:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=94, args=ros_args(None, remaps))
    try:
        (ingest,) = create_pipeline(ctx, names=["fluoro_ingest"])
        assert ingest.camera_info_sub.topic_name == expected
        assert ingest.camera_info_topic_name() == expected
        ingest.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_a_non_zero_distortion_is_reported_once_as_not_corrected() -> None:
    msg = intrinsics_to_camera_info(Intrinsics.of_carm(CARM), (1, 0), "xray_source")
    assert uncorrected_distortion(msg) == ""
    msg.d = []
    assert uncorrected_distortion(msg) == ""
    msg.d = [-0.1, 0.02, 0.0, 0.0, 0.0]
    note = uncorrected_distortion(msg)
    assert note == "distortion_model plumb_bob, d = [-0.1, 0.02, 0, 0, 0]"
    ctx = Context()
    rclpy.init(context=ctx, domain_id=94)
    try:
        (ingest,) = create_pipeline(ctx, names=["fluoro_ingest"])
        warned: list[str] = []
        ingest.warn = lambda message, stamp=None: warned.append(message)
        for sec in (1, 2):
            msg.header.stamp.sec = sec
            ingest._on_camera_info(msg)
        assert len(warned) == 1  # once per distinct D
        assert note in warned[0] and "not corrected" in warned[0]
        assert ingest.diagnostic_values()["camera_info_distortion"] == note
        msg.d = [0.0] * 5
        ingest._on_camera_info(msg)
        assert len(warned) == 1 and ingest.diagnostic_values()["camera_info_distortion"] == ""
        ingest.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_a_downstream_frame_without_its_intrinsics_falls_back_loudly() -> None:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=94)
    try:
        (pose,) = create_pipeline(ctx, names=["segment_pose"])
        source = pose.carm_source
        warned: list[str] = []
        pose.warn = lambda message, stamp=None: warned.append(message)
        t1, t2, t3 = (_stamp(1), _stamp(2), _stamp(3))
        assert source.carm_at(t2) is source.carm  # nothing received: the configured C-arm
        assert source.intrinsics_fallbacks == 0 and warned == []
        source._on_info(intrinsics_to_camera_info(OTHER, (1, 0), "xray_source"))
        assert astuple(Intrinsics.of_carm(source.carm_at(t1))) == pytest.approx(astuple(OTHER))
        assert astuple(Intrinsics.of_carm(source.carm_at(t2))) == pytest.approx(astuple(OTHER))
        assert source.intrinsics_fallbacks == 1 and len(warned) == 1
        assert "stent/camera_info with the frame's stamp 2.000000" in warned[0]
        assert "latest received (stamp 1.000000)" in warned[0]
        source.carm_at(t3)  # still falling back: counted, not repeated
        assert source.intrinsics_fallbacks == 2 and len(warned) == 1
        source.carm_at(t1)  # a frame's own again ...
        source.carm_at(t3)  # ... so the next fallback is said again
        assert source.intrinsics_fallbacks == 3 and len(warned) == 2
        pose.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def _stamp(sec: int) -> object:
    return image_to_msg(np.zeros((2, 2), np.uint16), "mono16", (sec, 0)).header.stamp
