"""Drive the graph in this process and collect everything it publishes, per frame.

Used by the graph tests, the latency benchmark and the demo: a :class:`GraphHarness`
brings up the four nodes (or talks to nodes running in other processes), publishes
``fluoro/carm`` and ``fluoro/image_raw`` itself (reliable, like a driver or a bag),
either at a fixed frame rate or as fast as the graph takes it (the next image after the
previous one's output or a timeout), and records, keyed by the image stamp, every output
with its arrival time. Latency = arrival of a frame's ``stent/target_paths`` minus the
publication of its image (both on this process's monotonic clock). Every topic is
relative: with ``namespace="/cath1"`` the nodes and the harness's own node live in
``/cath1`` and the topics are ``/cath1/fluoro/...``, ``/cath1/stent/...``.

Run as a module (:func:`drive_main`) it is a driver process for a graph running elsewhere
(``test/nodes/test_two_process.py``).
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Path
from rclpy.context import Context
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image, PointCloud2
from shape_msgs.msg import Mesh
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters import SegmentPoses, msg_to_poses, msg_to_segment_statuses
from stent_instantiation.nodes.bringup import PerNodeExecutors, create_pipeline, ros_args
from stent_instantiation.nodes.intra_process import cdr_stamp
from stent_instantiation.nodes.pipeline_node import (
    DIAGNOSTICS_TOPIC,
    LATCHED_QOS,
    RELIABLE_QOS,
    PipelineNode,
)

Stamp = tuple[int, int]


def stamp_key(header: Any) -> Stamp:
    """``(sec, nanosec)`` of a header."""
    return (int(header.stamp.sec), int(header.stamp.nanosec))


def _message_key(msg: Any) -> Stamp:
    """A recorded message's frame: its header's stamp (a MarkerArray: its first marker's)."""
    return stamp_key(msg.markers[0].header if hasattr(msg, "markers") else msg.header)


@dataclass
class FrameOutputs:
    """What the graph published for one image stamp (None: nothing)."""

    published_at: float = float("nan")
    markers_2d: PointCloud2 | None = None
    labeled: PointCloud2 | None = None
    status: DiagnosticArray | None = None
    poses: PoseArray | None = None
    centerline: Path | None = None
    target_paths: MarkerArray | None = None
    mesh: Marker | None = None
    mesh_shape: Mesh | None = None
    wires: MarkerArray | None = None
    targets: dict[str, Path] = field(default_factory=dict)
    arrivals: dict[str, float] = field(default_factory=dict)

    def came(self, attr: str) -> bool:
        """Whether the output ``attr`` (a field name) arrived, kept or not."""
        return attr in self.arrivals

    @property
    def latency_ms(self) -> float:
        """Image publication to target-path arrival (ms), NaN without output."""
        return (self.arrivals.get("target_paths", math.nan) - self.published_at) * 1e3

    def segment_poses(self) -> SegmentPoses:
        """One pose per segment: the PoseArray through its statuses' ``pose_index`` map.

        Without a status message the PoseArray is read with index = segment.

        Raises:
            ValueError: no poses were published for the frame.
        """
        if self.poses is None:
            raise ValueError("no segment poses were published for this frame")
        if self.status is None:
            return msg_to_poses(self.poses)
        index = [r.pose_index for r in msg_to_segment_statuses(self.status)]
        return msg_to_poses(self.poses, pose_index=index)


class GraphHarness:
    """The graph (module docstring) in its own context and DDS domain.

    Args:
        domain_id: the DDS domain (tests and benchmarks each use their own).
        params_file: ROS parameter file for the nodes (None: defaults).
        namespace: the namespace of the nodes and of this harness's node (None: root).
        context: an initialised context to share (several harnesses in one process and
            domain); None: a new one, initialised here and shut down by :meth:`close`.
        nodes: which nodes to create here (None: all four; ``()``: none, the graph runs in
            other processes).
        target_names: hole names whose ``/stent/targets/<name>`` paths are recorded.
        ros_arguments: further ``--ros-args`` for the nodes (``-p name:=value``).
        record: which :class:`FrameOutputs` fields to subscribe (None: all); a benchmark
            records only ``target_paths`` (receiving a mesh costs this process time).
        node_executor: each node thread's executor (``bringup.PerNodeExecutors`` kind:
            ``"single"`` or ``"events"``).
        measure_cpu: book the CPU time (``time.thread_time``, s) of every subscription and
            timer callback of the nodes created here in :attr:`callback_cpu_s`, by node name.
        keep_messages: keep every recorded message in :attr:`frames` (the tests read
            them). False (a benchmark): the recorded topics are taken as serialised bytes
            and only their arrival times are kept (stamps read from the CDR), so that
            this process neither deserialises them nor keeps a growing heap of message
            objects, whose full garbage collections (100-160 ms at 300 frames, measured)
            would show up as latency.
        intra_process: the nodes created here hand messages to each other in the process
            (``create_pipeline``'s option, the default); False: over DDS.
    """

    def __init__(
        self,
        domain_id: int,
        params_file: str | None = None,
        nodes: Sequence[str] | None = None,
        target_names: Sequence[str] = (),
        ros_arguments: Sequence[str] = (),
        record: Sequence[str] | None = None,
        namespace: str | None = None,
        context: Context | None = None,
        node_executor: str = "single",
        measure_cpu: bool = False,
        keep_messages: bool = True,
        intra_process: bool = True,
    ) -> None:
        self._owns_context = context is None
        self.target_names = tuple(target_names)
        self.context = Context() if context is None else context
        if self._owns_context:
            rclpy.init(
                context=self.context,
                domain_id=domain_id,
                args=ros_args(params_file, ros_arguments),
            )
        self.nodes: list[PipelineNode] = (
            []
            if nodes == ()
            else create_pipeline(
                self.context, names=nodes, namespace=namespace, intra_process=intra_process
            )
        )
        self.callback_cpu_s: dict[str, float] = {n.get_name(): 0.0 for n in self.nodes}
        self._nested_cpu = threading.local()  # CPU of callbacks nested in the running one
        if measure_cpu:
            for node in self.nodes:
                self._hook_cpu(node)
        self.frames: dict[Stamp, FrameOutputs] = defaultdict(FrameOutputs)
        self.diagnostics: list[DiagnosticArray] = []
        self._lock = threading.Lock()
        self._done = threading.Condition(self._lock)
        sink = rclpy.create_node("graph_harness", context=self.context, namespace=namespace or "")
        self.sink = sink
        self._image_pub = sink.create_publisher(Image, "fluoro/image_raw", RELIABLE_QOS)
        self._carm_pub = sink.create_publisher(String, "fluoro/carm", LATCHED_QOS)
        # Deep reader queues: a keep-last reader overwrites what it has not taken yet, and
        # the recorder must see every frame's output (the latched topics' publishers keep 1).
        deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        deep_latched = QoSProfile(
            depth=100,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        subs = (
            (PointCloud2, "stent/markers_2d", "markers_2d", deep),
            (PointCloud2, "stent/markers_2d_labeled", "labeled", deep),
            (DiagnosticArray, "stent/segment_status", "status", deep),
            (PoseArray, "stent/segment_poses", "poses", deep),
            (Path, "stent/centerline", "centerline", deep_latched),
            (MarkerArray, "stent/target_paths", "target_paths", deep_latched),
            (Marker, "stent/graft_mesh", "mesh", deep_latched),
            (MarkerArray, "stent/stent_wires", "wires", deep_latched),
        )
        for msg_type, topic, attr, qos in subs:
            if record is None or attr in record:
                if keep_messages:
                    sink.create_subscription(msg_type, topic, self._recorder(attr), qos)
                else:
                    sink.create_subscription(
                        msg_type, topic, self._raw_recorder(attr, msg_type), qos, raw=True
                    )
        for name in target_names:
            from stent_instantiation.nodes.graft_mesh import topic_name

            sink.create_subscription(
                Path,
                f"stent/targets/{topic_name(name)}",
                self._target_recorder(name),
                deep_latched,
            )
        if record is None or "mesh_shape" in record:
            # No header: it belongs to the frame of the mesh marker that came just before.
            sink.create_subscription(
                Mesh, "stent/graft_mesh_shape", self._on_mesh_shape, deep_latched
            )
        sink.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diag, deep)
        self._last_mesh_key: Stamp | None = None
        self.executor = PerNodeExecutors([*self.nodes, sink], self.context, kind=node_executor)
        self.executor.start()

    def _hook_cpu(self, node: PipelineNode) -> None:
        """Wrap ``node``'s subscription and timer callbacks to book their thread CPU time.

        Wraps the entities that exist now (the nodes are configured by the time the
        harness has made them); a node configured again later is not measured.
        """
        name = node.get_name()
        lock = threading.Lock()
        nested = self._nested_cpu

        def timed(callback: Any) -> Any:
            # functools.wraps keeps the callback's signature, by which rclpy passes a
            # MessageInfo to a callback of two parameters
            @functools.wraps(callback)
            def run(*args: Any) -> Any:
                # Exclusive time: a callback handed a message in the process runs inside
                # the publisher's callback (intra-process bus); it is booked to its own
                # node, not to both.
                t0 = time.thread_time()
                outer, nested.s = getattr(nested, "s", 0.0), 0.0
                try:
                    return callback(*args)
                finally:
                    dt = time.thread_time() - t0
                    own = dt - nested.s
                    nested.s = outer + dt
                    with lock:
                        self.callback_cpu_s[name] += own

            return run

        for entity in [*node.subscriptions, *node.timers]:
            entity.callback = timed(entity.callback)

    def thread_cpu_s(self) -> dict[str, float]:
        """CPU time (s) so far of each node's spinning thread (and the harness's own node)."""
        return self.executor.thread_cpu_s()

    # ------------------------------------------------------------------ recording
    def _book(self, key: Stamp, attr: str, now: float, msg: Any = None) -> None:
        """Record the arrival of ``attr`` for frame ``key`` (and the message, if kept)."""
        with self._done:
            out = self.frames[key]
            out.arrivals[attr] = now
            if msg is not None:
                setattr(out, attr, msg)
            if attr == "mesh":
                self._last_mesh_key = key
            if attr == "target_paths":
                self._done.notify_all()

    def _recorder(self, attr: str) -> Any:
        def record(msg: Any) -> None:
            self._book(_message_key(msg), attr, time.monotonic(), msg)

        return record

    def _raw_recorder(self, attr: str, msg_type: Any) -> Any:
        """Book the arrival of serialised messages of ``attr`` (``keep_messages=False``)."""
        # The stamp's place in little-endian CDR: after the 4-byte encapsulation; a
        # MarkerArray's first marker (graft_mesh sends DELETEALL first) after its count.
        at = 8 if msg_type is MarkerArray else 4

        def record(data: bytes) -> None:
            now = time.monotonic()
            key = cdr_stamp(data, at)
            if key is None:  # not little-endian CDR (or too short): read it the slow way
                key = _message_key(deserialize_message(data, msg_type))
            self._book(key, attr, now)

        return record

    def _target_recorder(self, name: str) -> Any:
        def record(msg: Path) -> None:
            with self._lock:
                self.frames[stamp_key(msg.header)].targets[name] = msg

        return record

    def _on_mesh_shape(self, msg: Mesh) -> None:
        with self._lock:
            if self._last_mesh_key is not None:
                self.frames[self._last_mesh_key].mesh_shape = msg

    def _on_diag(self, msg: DiagnosticArray) -> None:
        with self._lock:
            self.diagnostics.append(msg)

    def node_counts(self) -> dict[str, dict[str, int]]:
        """Each node's newest ``frames_in`` / ``dropped`` / ``rejected`` on ``/diagnostics``.

        Keyed by the node's fully qualified name; works for nodes in other processes.
        """
        out: dict[str, dict[str, int]] = {}
        with self._lock:
            arrays = list(self.diagnostics)
        for array in reversed(arrays):
            for status in array.status:
                values = {kv.key: kv.value for kv in status.values}
                node = values.get("node")
                if node and node not in out and "frames_in" in values:
                    out[node] = {k: int(values[k]) for k in ("frames_in", "dropped", "rejected")}
        return out

    # ------------------------------------------------------------------ feeding
    def has_paths(self, key: Stamp) -> bool:
        """Whether frame ``key``'s centreline and every recorded target path arrived.

        Each path is a topic of its own: DDS does not keep their order across topics, so
        the centreline (published last) may arrive before a target path.
        """
        out = self.frames.get(key)
        return (
            out is not None
            and out.centerline is not None
            and all(name in out.targets for name in self.target_names)
        )

    def wait_for_graph(self, timeout_s: float = 10.0) -> bool:
        """Wait until the graph is connected; returns whether it is within ``timeout_s``.

        Connected: the ingest node subscribes the image topic and the sink sees a
        publisher of the graph's last output topic.
        """
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if (
                self._image_pub.get_subscription_count() > 0
                and self.sink.count_publishers("stent/target_paths") > 0
            ):
                return True
            time.sleep(0.05)
        return False

    def prime(self, image: Image, timeout_s: float = 20.0) -> bool:
        """Push copies of ``image`` through the graph until one comes out.

        The copies are stamped ``(0, k)`` and dropped from :attr:`frames`. Once one comes
        out every connection between the nodes is matched, also across processes.
        Returns whether one came out within ``timeout_s``.
        """
        import copy

        t_end = time.monotonic() + timeout_s
        k = 0
        while time.monotonic() < t_end:
            k += 1
            msg = copy.deepcopy(image)
            msg.header.stamp.sec, msg.header.stamp.nanosec = 0, k
            self.feed([msg], timeout_s=1.0)
            with self._lock:
                came = self.frames[(0, k)].came("target_paths")
            if came:
                break
        self.settle(0.3)
        with self._lock:
            for key in [key for key in self.frames if key[0] == 0]:
                del self.frames[key]
        return came

    def publish_carm(self, carm_json: str) -> None:
        """Publish the C-arm geometry (``/fluoro/carm``, transient-local)."""
        self._carm_pub.publish(String(data=carm_json))

    def feed(
        self,
        images: Iterable[Image],
        rate_hz: float | None = None,
        timeout_s: float = 2.0,
        expect_output: Sequence[bool] | None = None,
        gap_s: float = 0.2,
    ) -> None:
        """Publish ``images``, at a fixed rate or as fast as the graph takes them.

        With ``rate_hz``, one every ``1 / rate_hz`` s. Without, each after the previous
        one's target paths arrived or ``timeout_s`` passed, or ``gap_s`` after a frame
        whose ``expect_output`` is False.
        """
        period = None if rate_hz is None else 1.0 / rate_hz
        t_next = time.monotonic()
        for k, msg in enumerate(images):
            key = stamp_key(msg.header)
            if period is not None:
                delay = t_next - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                t_next += period
            with self._lock:
                self.frames[key].published_at = time.monotonic()
            self._image_pub.publish(msg)
            if period is None and expect_output is not None and not expect_output[k]:
                time.sleep(gap_s)  # nothing to wait for: just do not burst
            elif period is None:
                t_end = time.monotonic() + timeout_s
                with self._done:
                    while not self.frames[key].came("target_paths") and time.monotonic() < t_end:
                        self._done.wait(timeout=0.05)

    def wait_for_paths(
        self, images: Iterable[Image], also: Sequence[str] = (), timeout_s: float = 30.0
    ) -> bool:
        """Wait until every image's paths arrived (:meth:`has_paths`), at most ``timeout_s``.

        ``also``: further :class:`FrameOutputs` fields to wait for (``"mesh"`` when the
        mesh is published every frame). Returns whether they all came. For a test that
        reads each frame's outputs: a fixed :meth:`settle` is too short on a loaded machine.
        """
        keys = [stamp_key(m.header) for m in images]
        t_end = time.monotonic() + timeout_s

        def complete(key: Stamp) -> bool:
            return self.has_paths(key) and all(self.frames[key].came(a) for a in also)

        with self._done:
            while not all(complete(k) for k in keys):
                if time.monotonic() >= t_end:
                    return False
                self._done.wait(timeout=0.05)
        return True

    def settle(self, seconds: float = 0.5) -> None:
        """Let late messages arrive."""
        time.sleep(seconds)

    def close(self) -> None:
        """Destroy the nodes and shut the context down (if this harness made it)."""
        if self._owns_context:
            rclpy.try_shutdown(context=self.context)
        self.executor.stop()
        self.executor.join(2.0)
        self.executor.shutdown()
        for node in [*self.nodes, self.sink]:
            node.destroy_node()

    def __enter__(self) -> GraphHarness:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


@dataclass(frozen=True)
class BagFrame:
    """One frame of a ``record-sim`` bag.

    Attributes:
        image: the ``/fluoro/image_raw`` message.
        carm_json: the ``/fluoro/carm`` text before it ("" if none).
        gt_poses: ``/sim/ground_truth/segment_poses`` (None if absent).
        gt_frame_json: ``/sim/ground_truth/frame`` text ("" if absent).
    """

    image: Image
    carm_json: str
    gt_poses: PoseArray | None
    gt_frame_json: str


def read_bag_frames(path: str) -> list[BagFrame]:
    """The frames of a bag recorded by ``record-sim`` (other topics are skipped)."""
    from rclpy.serialization import deserialize_message

    from stent_instantiation.nodes.tools.bag_play import open_bag

    reader = open_bag(path)
    by_stamp: dict[int, dict[str, Any]] = defaultdict(dict)
    order: list[int] = []
    carm = ""
    wanted = {
        "/fluoro/image_raw": Image,
        "/fluoro/carm": String,
        "/sim/ground_truth/segment_poses": PoseArray,
        "/sim/ground_truth/frame": String,
    }
    try:
        conns = [c for c in reader.connections if c.topic in wanted]
        for conn, t_ns, raw in reader.messages(connections=conns):
            msg = deserialize_message(bytes(raw), wanted[conn.topic])
            if conn.topic == "/fluoro/carm":
                carm = msg.data
                continue
            if conn.topic == "/fluoro/image_raw":
                order.append(t_ns)
                by_stamp[t_ns]["carm"] = carm
            by_stamp[t_ns][conn.topic] = msg
    finally:
        reader.close()
    return [
        BagFrame(
            by_stamp[t]["/fluoro/image_raw"],
            by_stamp[t].get("carm", ""),
            by_stamp[t].get("/sim/ground_truth/segment_poses"),
            getattr(by_stamp[t].get("/sim/ground_truth/frame"), "data", ""),
        )
        for t in order
    ]


def drive_main(argv: Sequence[str] | None = None) -> int:
    """A driver process: simulated frames into a graph running elsewhere, results as JSON.

    ``python -m stent_instantiation.nodes.tools.graph_run --frames 30 --fps 15
    --domain-id 42 --json out.json``: renders ``--frames`` frames of the simulated stream,
    waits for the graph (``stent_instantiation_bringup`` or the node scripts, same
    domain), publishes the C-arm, ``--warmup`` frames of the stream (not counted: the
    graph locks on to the stream) and the images (reliable) at ``--fps`` and writes each
    frame's latency (ms, null: no target paths) and the nodes' counts from
    ``/diagnostics`` (``frames_in``, ``dropped``, ``rejected`` during the run). The DDS
    environment is this process's own (docs/ros.md, "Large images between processes").
    Exit status 1 when the graph did not come up.
    """
    import argparse
    import gc
    import json
    import sys

    from msg_adapters import image_to_msg
    from stent_instantiation.geometry.carm import load_carm
    from stent_instantiation.geometry.design import load_design
    from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
    from stent_instantiation.nodes.tools.bag_record import frame_stamp_ns
    from stent_instantiation.sim.stream import FluoroStream

    parser = argparse.ArgumentParser(description=drive_main.__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--design", default="fenestrated")
    parser.add_argument("--domain-id", type=int, required=True)
    parser.add_argument(
        "--warmup",
        type=int,
        default=5,
        help="frames of the stream published first and not counted (the graph locks on)",
    )
    parser.add_argument("--timeout", type=float, default=60.0, help="for the graph to come up")
    parser.add_argument("--json", required=True)
    args = parser.parse_args(argv)
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    stream = FluoroStream(
        load_design(resolve_design(args.design)), carm, fps=args.fps, seed=args.seed
    )
    images = []
    for k, sf in enumerate(stream.frames(args.warmup + args.frames)):
        ns = frame_stamp_ns(k, args.fps)
        images.append(image_to_msg(sf.frame.image, "mono16", (ns // 10**9, ns % 10**9)))
    with GraphHarness(args.domain_id, nodes=(), record=("target_paths",), keep_messages=False) as g:
        gc.freeze()  # the frames and start-up objects: not scanned by full collections
        if not g.wait_for_graph(args.timeout):
            print("driver: the graph did not come up", file=sys.stderr)
            return 1
        g.publish_carm(json.dumps(carm.to_dict()))
        if not g.prime(images[0], timeout_s=args.timeout):
            print("driver: no frame came through the graph", file=sys.stderr)
            return 1
        warmup, images = images[: args.warmup], images[args.warmup :]
        g.feed(warmup, rate_hz=args.fps)
        g.settle(1.5)  # a diagnostics period: the counts after priming and warming up
        before = g.node_counts()
        g.feed(images, rate_hz=args.fps)
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end:
            with g._lock:
                done = all(g.frames[stamp_key(m.header)].came("target_paths") for m in images)
            if done:
                break
            time.sleep(0.1)
        g.settle(1.5)
        after = g.node_counts()
        latency = [g.frames[stamp_key(m.header)].latency_ms for m in images]
    counts = {
        node: {k: v - before.get(node, {}).get(k, 0) for k, v in c.items()}
        for node, c in after.items()
    }
    result = {
        "frames": len(images),
        "latency_ms": [None if math.isnan(x) else x for x in latency],
        "counts": counts,
    }
    with open(args.json, "w", encoding="utf-8") as f:
        json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(drive_main())
