"""The nodes as managed (lifecycle) nodes, driven through ``lifecycle_msgs/srv/ChangeState``.

Transitions in order (configure, activate, deactivate, activate, cleanup) and out of
order (activate before configure is refused and the node stays unconfigured), frames that
arrive while a node is inactive (not processed, counted), state kept over a deactivate,
``autostart`` and ``bringup``'s ``drive_lifecycle``. DDS on loopback, domain 89.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image

from msg_adapters import DiagnosticLevel, image_to_msg
from stent_instantiation.nodes.bringup import (
    BRINGUP_TRANSITIONS,
    PerNodeExecutors,
    create_pipeline,
    drive_lifecycle,
)
from stent_instantiation.nodes.pipeline_node import RELIABLE_QOS

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
DOMAIN = 89


class Manager:
    """A client node calling the nodes' lifecycle services (what a lifecycle manager does)."""

    def __init__(self, context: Context) -> None:
        self.node = rclpy.create_node("lifecycle_test_manager", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.images: list[Image] = []
        self._lock = threading.Lock()
        self.node.create_subscription(Image, "stent/image", self._on_image, RELIABLE_QOS)
        self.image_pub = self.node.create_publisher(Image, "fluoro/image_raw", RELIABLE_QOS)

    def _on_image(self, msg: Image) -> None:
        with self._lock:
            self.images.append(msg)

    def _call(self, srv_type, service: str, request):
        client = self.node.create_client(srv_type, service)
        assert client.wait_for_service(timeout_sec=5.0), service
        future = client.call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=5.0)
        self.node.destroy_client(client)
        assert future.done(), service
        return future.result()

    def change(self, node: str, label: str = "", transition_id: int = 0) -> bool:
        request = ChangeState.Request(transition=Transition(id=transition_id, label=label))
        return self._call(ChangeState, f"/{node}/change_state", request).success

    def state(self, node: str) -> str:
        return self._call(GetState, f"/{node}/get_state", GetState.Request()).current_state.label

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)


@pytest.fixture
def context():
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _frame(k: int) -> Image:
    rng = np.random.default_rng(k)
    image = rng.integers(1000, 3000, (512, 512)).astype(np.uint16)
    return image_to_msg(image, "mono16", (100 + k, 0))


def _unmanaged(context: Context, names: list[str]):
    nodes = create_pipeline(context, names=names, autostart=False)
    executors = PerNodeExecutors(nodes, context)
    executors.start()
    return nodes, executors


def _stop(nodes, executors: PerNodeExecutors) -> None:
    executors.stop()
    executors.join(2.0)
    for node in nodes:
        node.destroy_node()


def test_transitions_in_order_through_the_change_state_service(context) -> None:
    nodes, executors = _unmanaged(context, ["marker_segmentation"])
    (seg,) = nodes
    manager = Manager(context)
    try:
        # Nothing heavy in the constructor: no model, no C-arm, no topics yet.
        assert manager.state("marker_segmentation") == "unconfigured"
        assert seg._detector is None and seg.carm_source is None
        assert seg.count_publishers("/stent/markers_2d") == 0
        assert manager.change("marker_segmentation", "configure")
        assert manager.state("marker_segmentation") == "inactive"
        detector = seg._detector
        assert detector is not None and seg.carm_source is not None
        assert seg.count_publishers("/stent/markers_2d") == 1
        assert not seg.active
        assert manager.change("marker_segmentation", "activate")
        assert manager.state("marker_segmentation") == "active" and seg.active
        assert manager.change("marker_segmentation", "deactivate")
        assert manager.state("marker_segmentation") == "inactive" and not seg.active
        assert seg._detector is detector  # the model is kept
        assert manager.change("marker_segmentation", "activate")
        assert seg.active and seg._detector is detector
        # cleanup is only valid from inactive: refused while active, the model kept.
        assert not manager.change("marker_segmentation", "cleanup")
        assert manager.state("marker_segmentation") == "active"
        assert manager.change("marker_segmentation", "deactivate")
        assert manager.change("marker_segmentation", "cleanup")
        assert manager.state("marker_segmentation") == "unconfigured"
        assert seg._detector is None and seg.carm_source is None
        assert seg.count_publishers("/stent/markers_2d") == 0
        assert manager.change("marker_segmentation", "shutdown")
        assert manager.state("marker_segmentation") == "finalized"
    finally:
        _stop(nodes, executors)


def test_out_of_order_transitions_are_refused(context) -> None:
    nodes, executors = _unmanaged(context, ["segment_pose"])
    (pose,) = nodes
    manager = Manager(context)
    try:
        # By label (ros2 lifecycle set) and by id (a lifecycle manager): both refused.
        assert not manager.change("segment_pose", "activate")
        assert not manager.change("segment_pose", transition_id=Transition.TRANSITION_ACTIVATE)
        assert not manager.change("segment_pose", "deactivate")
        assert manager.state("segment_pose") == "unconfigured"
        assert not pose.active and not pose.configured and pose._design is None
        # The node still works after the refusals.
        assert manager.change("segment_pose", transition_id=Transition.TRANSITION_CONFIGURE)
        assert not manager.change("segment_pose", "configure")  # configured already
        assert manager.state("segment_pose") == "inactive"
        assert pose._design.name == "fenestrated"
    finally:
        _stop(nodes, executors)


def test_frames_while_inactive_are_counted_not_processed(context) -> None:
    nodes, executors = _unmanaged(context, ["fluoro_ingest"])
    (ingest,) = nodes
    manager = Manager(context)
    try:
        assert manager.change("fluoro_ingest", "configure")
        manager.spin(0.5)  # discovery

        def feed(first: int, n: int) -> None:
            for k in range(first, first + n):
                manager.image_pub.publish(_frame(k))
                manager.spin(0.1)
            manager.spin(0.5)

        feed(0, 3)  # inactive
        assert manager.images == []
        assert ingest.stats.inactive == 3 and ingest.stats.frames_in == 0
        level, message = ingest.summary_level()
        assert level == DiagnosticLevel.STALE and "inactive" in message
        assert manager.change("fluoro_ingest", "activate")
        feed(3, 2)
        assert [m.header.stamp.sec for m in manager.images] == [103, 104]
        assert ingest.stats.frames_in == 2 and ingest.stats.frames_out == 2
        assert manager.change("fluoro_ingest", "deactivate")
        carm = ingest.carm_source
        feed(5, 2)
        assert len(manager.images) == 2  # nothing new while inactive
        assert ingest.stats.inactive == 5
        assert ingest.carm_source is carm  # the C-arm kept
        values = ingest._status(*ingest.summary_level()).values
        got = {kv.key: kv.value for kv in values}
        assert got["frames_inactive"] == "5" and got["lifecycle_state"] == "inactive"
    finally:
        _stop(nodes, executors)


def test_segment_pose_keeps_its_smoother_over_a_deactivate(context) -> None:
    nodes, _ = [], None
    nodes = create_pipeline(context, names=["segment_pose"], autostart=False)
    (pose,) = nodes
    try:
        drive_lifecycle(nodes, BRINGUP_TRANSITIONS)
        assert pose.lifecycle_state() == "active"
        smoother, design = pose._smoother, pose._design
        drive_lifecycle(nodes, ["deactivate", "activate"])
        assert pose._smoother is smoother and pose._design is design
        drive_lifecycle(nodes, ["deactivate", "cleanup", "configure"])
        assert pose._smoother is not smoother  # a clean-up starts over
        with pytest.raises(RuntimeError, match="segment_pose: configure failed"):
            drive_lifecycle(nodes, ["configure"])  # not valid from inactive
    finally:
        for node in nodes:
            node.destroy_node()


def test_autostart_configures_and_activates_or_raises(context) -> None:
    (node,) = create_pipeline(context, names=["fluoro_ingest"])
    try:
        assert node.lifecycle_state() == "active" and node.param("autostart")
    finally:
        node.destroy_node()
    bad = [Parameter("design_file", value="/nonexistent/design.yaml")]
    with pytest.raises(Exception, match="nonexistent"):
        create_pipeline(context, names=["segment_pose"], parameter_overrides=bad)
    # Without autostart the same node starts; configure is refused with the reason.
    (node,) = create_pipeline(
        context, names=["segment_pose"], autostart=False, parameter_overrides=bad
    )
    try:
        with pytest.raises(RuntimeError, match="nonexistent"):
            drive_lifecycle([node], ["configure"])
        assert node.lifecycle_state() == "unconfigured"
        assert node.set_parameters([Parameter("design_file", value="fenestrated")])[0].successful
        drive_lifecycle([node], ["configure"])
        assert node.lifecycle_state() == "inactive"
    finally:
        node.destroy_node()


def test_bringup_lifecycle_option() -> None:
    import argparse

    from stent_instantiation.nodes.bringup import add_bringup_arguments

    parser = argparse.ArgumentParser()
    add_bringup_arguments(parser)
    assert parser.parse_args([]).lifecycle == "auto"
    assert parser.parse_args(["--lifecycle", "manual"]).lifecycle == "manual"
    with pytest.raises(SystemExit):
        parser.parse_args(["--lifecycle", "sometimes"])
    with pytest.raises(ValueError, match="transition"):
        drive_lifecycle([], ["explode"])
