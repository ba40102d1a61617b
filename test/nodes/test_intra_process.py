"""Intra-process hand-off (nodes/intra_process.py): the bus alone, then the graph with it.

The ROS tests run in domains 198-201 (DDS on loopback).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from msg_adapters import path_to_polyline
from stent_instantiation.nodes.intra_process import IntraProcessBus, header_stamp
from stent_instantiation.nodes.tools.graph_run import GraphHarness, read_bag_frames, stamp_key

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
BAG = Path(__file__).parents[1] / "data" / "sim_fenestrated.mcap"


class _Logger:
    def __init__(self) -> None:
        self.errors: list[str] = []

    def error(self, text: str) -> None:
        self.errors.append(text)


class _Msg:
    def __init__(self, sec: int, nanosec: int = 0) -> None:
        self.header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec))


def _subscription(topic: str, callback) -> SimpleNamespace:
    return SimpleNamespace(topic_name=topic, msg_type=_Msg, callback=callback)


def _node() -> SimpleNamespace:
    logger = _Logger()
    return SimpleNamespace(get_logger=lambda: logger, logger=logger)


def test_deliveries_are_queued_not_nested_and_keep_publication_order() -> None:
    bus = IntraProcessBus()
    log: list[str] = []
    depth = {"now": 0, "max": 0}
    subs = {}

    def handler(name: str, then: list[tuple[str, int]]):
        def callback(msg: _Msg) -> None:
            bus.enter()  # as PipelineNode.serialised does around every callback
            try:
                depth["now"] += 1
                depth["max"] = max(depth["max"], depth["now"])
                log.append(f"{name}:{msg.header.stamp.sec}")
                for topic, sec in then:
                    for local in bus.subscriptions(topic):
                        bus.post(local, _Msg(sec))
                depth["now"] -= 1
            finally:
                bus.leave()

        return callback

    # a -> (b, c) ; b -> d : breadth first, one callback at a time
    for name, topic, then in (
        ("A", "/a", [("/b", 2), ("/c", 3)]),
        ("B", "/b", [("/d", 4)]),
        ("C", "/c", []),
        ("D", "/d", []),
    ):
        subs[name] = bus.register(_node(), _subscription(topic, handler(name, then)))
    for local in bus.subscriptions("/a"):
        bus.post(local, _Msg(1))
    assert log == ["A:1", "B:2", "C:3", "D:4"]
    assert depth["max"] == 1  # never a callback inside another
    assert bus.delivered == 4


def test_a_failing_callback_is_logged_and_the_queue_goes_on() -> None:
    bus = IntraProcessBus()
    got: list[int] = []
    bad_node = _node()

    def bad(msg: _Msg) -> None:
        raise RuntimeError("boom")

    bus.register(bad_node, _subscription("/x", bad))
    bus.register(_node(), _subscription("/x", lambda m: got.append(m.header.stamp.sec)))
    for local in bus.subscriptions("/x"):
        bus.post(local, _Msg(7))
    assert got == [7]
    assert len(bad_node.logger.errors) == 1
    assert "/x" in bad_node.logger.errors[0] and "RuntimeError: boom" in bad_node.logger.errors[0]


def test_dds_copies_of_handed_off_messages_are_recognised_once() -> None:
    bus = IntraProcessBus()
    local = bus.register(_node(), _subscription("/x", lambda m: None))
    local.expect_copy((5, 10))
    assert not local.is_copy(_Msg(5, 11))  # another frame
    assert local.is_copy(_Msg(5, 10))
    assert not local.is_copy(_Msg(5, 10))  # only one copy was expected
    assert not local.is_copy(SimpleNamespace(data="no header"))
    assert header_stamp(SimpleNamespace(data="x")) is None


def test_unregister_and_thread_local_queues() -> None:
    bus = IntraProcessBus()
    seen: list[str] = []
    a = bus.register(
        _node(), _subscription("/x", lambda m: seen.append(threading.current_thread().name))
    )
    b = bus.register(_node(), _subscription("/x", lambda m: seen.append("b")))
    bus.unregister(a)
    assert bus.subscriptions("/x") == (b,)
    bus.unregister(b)
    assert bus.subscriptions("/x") == ()
    c = bus.register(
        _node(), _subscription("/y", lambda m: seen.append(threading.current_thread().name))
    )
    t = threading.Thread(target=lambda: bus.post(c, _Msg(1)), name="other")
    t.start()
    t.join()
    assert seen == ["other"]  # delivered in the thread that posted it


@pytest.fixture(scope="module")
def bag_frames():
    return read_bag_frames(str(BAG))[:12]


def _run(domain: int, bag_frames, intra_process: bool, record=None):
    with GraphHarness(
        domain,
        ros_arguments=("-p", "image_qos:=reliable", "-p", "publish_ambiguous:=true"),
        record=record,
        target_names=(),
        intra_process=intra_process,
    ) as g:
        assert g.wait_for_graph()
        g.publish_carm(bag_frames[0].carm_json)
        g.settle(0.3)
        g.feed([f.image for f in bag_frames])
        assert g.wait_for_paths([f.image for f in bag_frames])
        g.settle(0.3)
        bus = g.nodes[0].intra_process_bus
        counts = {n.get_name(): (n.stats.frames_in, n.stats.frames_out) for n in g.nodes}
        subscribers = g.sink.count_subscribers("stent/markers_2d")
        return dict(g.frames), counts, bus, subscribers


@pytest.mark.slow
def test_the_graph_hands_frames_over_in_process_with_the_same_outputs(bag_frames) -> None:
    n = len(bag_frames)
    # Only the final outputs recorded: nothing between the nodes needs DDS.
    frames, counts, bus, subscribers = _run(
        198, bag_frames, True, record=("target_paths", "centerline")
    )
    assert all(c == (n, n) for c in counts.values()), counts
    assert subscribers == 1  # segment_pose's DDS subscription stays (introspection)
    # camera info x3, image, markers, status, poses and the centreline (CDR bytes) per frame
    assert bus.delivered == 8 * n, sorted(bus.delivered_by_topic.items())
    assert bus.published_on_dds == n  # the centreline: recorded here (outside the bus)
    frames_dds, counts_dds, bus_dds, _ = _run(
        199, bag_frames, False, record=("target_paths", "centerline")
    )
    assert bus_dds is None and all(c == (n, n) for c in counts_dds.values()), counts_dds
    for f in bag_frames:  # the same frames in the same order: the same outputs
        key = stamp_key(f.image.header)
        a, b = _points(frames[key].target_paths), _points(frames_dds[key].target_paths)
        assert len(a) == len(b) >= 1
        for pa, pb in zip(a, b, strict=True):
            np.testing.assert_allclose(pa, pb, atol=1e-9)


def _points(msg) -> list[np.ndarray]:
    """Every marker's points of a target-paths MarkerArray."""
    return [np.array([(p.x, p.y, p.z) for p in m.points]).reshape(-1, 3) for m in msg.markers]


@pytest.mark.slow
def test_a_subscriber_outside_the_bus_gets_every_message_and_nodes_process_each_once(
    bag_frames,
) -> None:
    n = len(bag_frames)
    frames, counts, bus, _ = _run(198, bag_frames, True)  # records every topic over DDS
    assert all(c == (n, n) for c in counts.values()), counts  # no DDS copy processed twice
    # recorded here: markers, status, poses (centreline latched: always on DDS)
    assert bus.published_on_dds == 4 * n
    for f in bag_frames:
        out = frames[stamp_key(f.image.header)]
        assert out.markers_2d is not None and out.poses is not None and out.status is not None
        assert out.centerline is not None
        line = path_to_polyline(out.centerline)
        assert line.shape[1] == 3 and np.isfinite(line).all()


@pytest.mark.slow
def test_a_late_joiner_of_a_latched_topic_gets_the_newest_message(bag_frames) -> None:
    import time

    from nav_msgs.msg import Path as PathMsg
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    frames = bag_frames[:4]
    with GraphHarness(
        200,
        ros_arguments=("-p", "image_qos:=reliable", "-p", "publish_ambiguous:=true"),
        record=("target_paths",),  # nobody outside subscribes to the centreline
    ) as g:
        assert g.wait_for_graph()
        g.publish_carm(frames[0].carm_json)
        g.settle(0.3)
        g.feed([f.image for f in frames])
        t_end = time.monotonic() + 30.0
        keys = [stamp_key(f.image.header) for f in frames]
        while time.monotonic() < t_end and not all(g.frames[k].came("target_paths") for k in keys):
            time.sleep(0.05)
        assert all(g.frames[k].came("target_paths") for k in keys)
        bus = g.nodes[0].intra_process_bus
        assert bus.published_on_dds == 0  # handed to the ingest node only
        got: list = []
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        g.sink.create_subscription(PathMsg, "stent/centerline", got.append, latched)
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end and not got:
            time.sleep(0.05)
        assert got, "the late joiner got no centreline"
        assert stamp_key(got[-1].header) == keys[-1]  # the newest frame's
        assert bus.published_on_dds == 1


def test_a_node_serialises_its_callbacks_and_parameter_changes_across_threads() -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from stent_instantiation.nodes.fluoro_ingest import FluoroIngestNode

    context = Context()
    rclpy.init(context=context, domain_id=201)
    node = FluoroIngestNode(context=context)
    try:
        inside, release, done = threading.Event(), threading.Event(), threading.Event()

        def hold() -> None:  # a frame running in another node's thread, say
            inside.set()
            release.wait(5.0)

        holder = threading.Thread(target=node.serialised(hold))
        holder.start()
        assert inside.wait(5.0)

        def change() -> None:
            node.set_parameters([Parameter("in_flight_timeout_s", value=0.25)])
            done.set()

        changer = threading.Thread(target=change)
        changer.start()
        assert not done.wait(0.3)  # waits for the running callback
        release.set()
        assert done.wait(5.0)
        holder.join(5.0)
        changer.join(5.0)
        assert node.param("in_flight_timeout_s") == 0.25
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
