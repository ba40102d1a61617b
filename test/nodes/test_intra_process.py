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
# Every frame must come out: reliable images, ambiguous poses published, and a deep
# back-pressure limit (a loaded machine delays frames rather than dropping them).
EVERY_FRAME = (
    "-p",
    "image_qos:=reliable",
    "-p",
    "publish_ambiguous:=true",
    "-p",
    "max_in_flight:=10",
)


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
    # Posted inside a callback (depth > 0): queued in this thread; another thread's
    # drain does not take it, this thread's leave() delivers it.
    seen.clear()
    bus.enter()
    bus.post(c, _Msg(2))
    t = threading.Thread(target=bus.drain, name="thief")
    t.start()
    t.join()
    assert seen == []
    bus.leave()
    assert seen == [threading.current_thread().name]
    # An unregistered subscription gets nothing that was still queued for it.
    seen.clear()
    bus.enter()
    bus.post(c, _Msg(3))
    bus.unregister(c)
    bus.leave()
    assert seen == [] and not c.alive


def test_messages_are_converted_to_what_each_subscription_takes() -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import Header

    bus = IntraProcessBus()
    got: dict[str, object] = {}
    raw_sub = SimpleNamespace(
        topic_name="/h", msg_type=Header, raw=True, callback=lambda m: got.update(raw=m)
    )
    obj_sub = SimpleNamespace(
        topic_name="/h", msg_type=Header, raw=False, callback=lambda m: got.update(obj=m)
    )
    info_sub = SimpleNamespace(
        topic_name="/h", msg_type=Header, raw=False, callback=lambda m, i: got.update(info=i)
    )
    raw_local = bus.register(_node(), raw_sub)
    obj_local = bus.register(_node(), obj_sub)
    info_local = bus.register(_node(), info_sub, with_info=True)
    msg = Header(frame_id="xray_source")
    msg.stamp.sec, msg.stamp.nanosec = 12, 34
    for local in (raw_local, obj_local, info_local):
        bus.post(local, msg)  # an object: bytes for the raw one
    assert isinstance(got["raw"], bytes)
    assert deserialize_message(got["raw"], Header) == msg
    assert got["obj"] is msg  # the same object, no copy
    assert got["info"]["received_timestamp"] > 0
    data = serialize_message(msg)
    bus.post(obj_local, data)  # CDR bytes: deserialised for an object subscription
    assert got["obj"] == msg
    assert obj_local.takes(data, Header) and not obj_local.takes(data, _Msg)
    assert not obj_local.takes(_Msg(1), Header)


@pytest.fixture
def ros_context():
    """An initialised rclpy context of its own (domain 201), shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=201)
    yield context
    rclpy.shutdown(context=context)


@pytest.fixture(scope="module")
def bag_frames():
    return read_bag_frames(str(BAG))[:12]


def _run(domain: int, bag_frames, intra_process: bool, record=None):
    with GraphHarness(
        domain,
        ros_arguments=EVERY_FRAME,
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
    # recorded here, so also on DDS: markers, status, poses and the centreline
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
        ros_arguments=EVERY_FRAME,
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
        # target paths go out before the centreline: wait for the last one handed over
        while time.monotonic() < t_end and (
            bus.delivered_by_topic.get("/stent/centerline", 0) < len(frames)
        ):
            time.sleep(0.05)
        assert bus.delivered_by_topic["/stent/centerline"] == len(frames)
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
        assert bus.published_on_dds == 1, (bus.delivered_by_topic, list(bus.errors))


def test_a_node_serialises_its_callbacks_and_parameter_changes_across_threads(
    ros_context,
) -> None:
    from rclpy.parameter import Parameter

    from stent_instantiation.nodes.fluoro_ingest import FluoroIngestNode

    node = FluoroIngestNode(context=ros_context)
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


def test_a_frame_that_waited_frame_periods_in_the_queue_is_dropped(ros_context) -> None:
    from stent_instantiation.nodes.fluoro_ingest import FluoroIngestNode

    node = FluoroIngestNode(context=ros_context)  # max_in_flight 3
    try:
        period = 66_666_667  # 15 fps, ns
        t0 = 1_000_000_000_000
        assert not node.waited_too_long(None) and not node.waited_too_long({})
        for k in range(4):  # arrivals one period apart, each taken at once
            at = t0 + k * period
            assert not node.waited_too_long({"received_timestamp": at}, at)
        last = t0 + 3 * period
        # taken 2.5 periods after its reception: kept; 3.2 periods: dropped
        nxt = last + period
        assert not node.waited_too_long({"received_timestamp": nxt}, nxt + int(2.5 * period))
        nxt = last + 2 * period
        assert node.waited_too_long({"received_timestamp": nxt}, nxt + int(3.2 * period))
    finally:
        node.destroy_node()


def test_cleanup_and_configure_leave_one_registration_per_subscription(ros_context) -> None:
    from stent_instantiation.nodes.bringup import create_pipeline

    nodes = create_pipeline(ros_context, names=["fluoro_ingest", "graft_mesh"])
    try:
        bus = nodes[0].intra_process_bus
        assert len(bus.subscriptions("/stent/centerline")) == 1
        assert len(bus.subscriptions("/stent/segment_poses")) == 1
        mesh = nodes[1]
        mesh.trigger_deactivate()
        mesh.trigger_cleanup()
        assert bus.subscriptions("/stent/segment_poses") == ()
        mesh.trigger_configure()
        mesh.trigger_activate()
        assert len(bus.subscriptions("/stent/segment_poses")) == 1
        nodes[0].destroy_node()
        assert bus.subscriptions("/stent/centerline") == ()
        nodes = nodes[1:]
    finally:
        for node in nodes:
            node.destroy_node()
