"""Play a rosbag2 bag (MCAP file or directory) into a running ROS 2 graph (``play``).

:class:`BagPlayer` verifies the whole bag first (:class:`~.bag_verify.VerifiedBag`: MCAP
structure, every CRC, decompression, every message against its schema, image sizes; a
corrupt bag is refused before any message is published, with a :class:`BagError` naming
the bag and the byte offset), then reads the verified messages, deserialises each into its
rclpy class
(:func:`rclpy.serialization.deserialize_message`; the class is imported from the type
name, ``sensor_msgs/msg/Image`` -> ``sensor_msgs.msg.Image``) and publishes it on its
topic. Publishers are reliable, keep-last 10; ``/sim/design``, ``/tf_static`` and
``/fluoro/carm`` are also transient-local, so a node that starts late still gets the
design, the C-arm pose and the C-arm.

``/tf_static`` (``tf2_msgs/msg/TFMessage``) is published where ``tf2_msgs`` imports; where
it does not (a PyPI install without it), the player skips that topic and says so once (a
warning naming the topic; :attr:`BagPlayer.skipped`). Types of :data:`OPTIONAL_TYPES` are
skipped this way; any other type without an rclpy class refuses the bag, as does an
optional one that ``PlayOptions.topics`` asks for by name.

Two modes (:class:`PlayOptions`):

- ``rate > 0``: the recorded timing (bag log times) scaled by ``1 / rate`` (``1.0`` is
  real time, ``2.0`` twice as fast);
- ``rate == 0`` (fast): as fast as the graph takes it, without dropping a frame. After an
  image, the player publishes the rest of that frame (the messages with the same log
  time) and then waits, before the next frame, until a message stamped with that
  image's stamp arrives on ``wait_topic`` (default ``/stent/target_paths``,
  visualization_msgs/MarkerArray: any marker's header stamp counts; for other types the
  message's header stamp), or until ``wait_timeout_s`` (default 1 s) has passed.

Messages keep their recorded header stamps (the player never stamps with the clock), so a
replay is deterministic; a looped bag repeats its stamps.

Use inside a process (tests): create the node with a context, add it to an executor, call
:meth:`BagPlayer.start` (a worker thread publishes) and spin until :attr:`BagPlayer.done`
is set. The command line is :func:`add_play_arguments` / :func:`run_play`.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.nodes.tools.bag_verify import (
    BagChannel,
    BagError,
    BagMessage,
    BagReport,
    VerifiedBag,
    bag_files,
    verify_bag,
)

__all__ = [
    "DEFAULT_IMAGE_TOPIC",
    "DEFAULT_LATCHED_TOPICS",
    "DEFAULT_WAIT_TOPIC",
    "DEFAULT_WAIT_TYPE",
    "OPTIONAL_TYPES",
    "BagError",
    "BagPlayError",
    "BagPlayer",
    "PlayOptions",
    "PlayStats",
    "add_play_arguments",
    "message_class",
    "open_bag",
    "run_play",
    "unchecked_note",
]

#: The topic whose stamps mark frame boundaries in fast mode.
DEFAULT_IMAGE_TOPIC = "/fluoro/image_raw"
#: The graph's output awaited in fast mode, and its type.
DEFAULT_WAIT_TOPIC = "/stent/target_paths"
DEFAULT_WAIT_TYPE = "visualization_msgs/msg/MarkerArray"
#: Topics published transient-local.
DEFAULT_LATCHED_TOPICS = ("/sim/design", "/tf_static", "/fluoro/carm")
#: Message types skipped (with one warning) where their package does not import.
OPTIONAL_TYPES = frozenset({"tf2_msgs/msg/TFMessage"})

Stamp = tuple[int, int]


#: A bag cannot be opened, verified or played (missing, corrupt, unknown types or topics,
#: bad options): the same class as :class:`~.bag_verify.BagError`.
BagPlayError = BagError


@dataclass(frozen=True)
class PlayOptions:
    """How :class:`BagPlayer` plays a bag.

    Attributes:
        rate: > 0: recorded timing scaled (1.0 = real time); 0: fast mode (module docstring).
        wait_topic: fast mode: the output topic awaited after each image.
        wait_type: its message type (``pkg/msg/Name``).
        wait_timeout_s: fast mode: longest wait for the output of one image, s (> 0).
        image_topic: the bag topic whose messages start frames (header stamp matched).
        topics: publish only these bag topics (None: all).
        loops: times to play the bag (>= 1; 0 = until stopped).
        prefix: prepended to every published topic name (``"/replay"`` publishes
            ``/fluoro/image_raw`` as ``/replay/fluoro/image_raw``); "" for none. The
            wait topic is not prefixed.
        wait_for_subscribers_s: before the first message, wait up to this long until
            every publisher has a subscriber (and, in fast mode, the wait topic a
            publisher), s; 0 to start at once.
        latched_topics: bag topics published transient-local.
        qos_depth: keep-last depth of every publisher and of the wait subscription.
        require_checksums: refuse a bag whose message bytes are not all covered by CRCs
            (``rosbags``-written bags have none; ``record-sim`` writes them).
    """

    rate: float = 1.0
    wait_topic: str = DEFAULT_WAIT_TOPIC
    wait_type: str = DEFAULT_WAIT_TYPE
    wait_timeout_s: float = 1.0
    image_topic: str = DEFAULT_IMAGE_TOPIC
    topics: tuple[str, ...] | None = None
    loops: int = 1
    prefix: str = ""
    wait_for_subscribers_s: float = 2.0
    latched_topics: tuple[str, ...] = DEFAULT_LATCHED_TOPICS
    qos_depth: int = 10
    require_checksums: bool = False

    def __post_init__(self) -> None:
        if not (self.rate >= 0.0 and self.rate != float("inf")):
            raise BagPlayError(f"rate must be >= 0 (0 = fast mode), got {self.rate!r}")
        if not self.wait_timeout_s > 0.0:
            raise BagPlayError(f"wait_timeout_s must be > 0, got {self.wait_timeout_s!r}")
        if self.loops < 0:
            raise BagPlayError(f"loops must be >= 0 (0 = until stopped), got {self.loops!r}")
        if self.prefix and (not self.prefix.startswith("/") or self.prefix.endswith("/")):
            raise BagPlayError(
                f"prefix must start with '/' and not end with one (e.g. '/replay'), "
                f"got {self.prefix!r}"
            )
        if self.wait_for_subscribers_s < 0.0:
            raise BagPlayError(
                f"wait_for_subscribers_s must be >= 0, got {self.wait_for_subscribers_s!r}"
            )
        if self.qos_depth < 1:
            raise BagPlayError(f"qos_depth must be >= 1, got {self.qos_depth!r}")
        if self.topics is not None:
            object.__setattr__(self, "topics", tuple(self.topics))

    @property
    def fast(self) -> bool:
        """True in fast mode (``rate == 0``)."""
        return self.rate == 0.0


@dataclass
class PlayStats:
    """What a play did.

    Attributes:
        published: bag topic -> messages published.
        frames: images published (messages on ``image_topic``).
        outputs_matched: fast mode: images whose output arrived before the timeout.
        timeouts: fast mode: images whose output did not arrive in time.
        loops: complete passes over the bag.
        wall_s: wall-clock duration of the play, s.
        stopped: True when :meth:`BagPlayer.stop` ended it early.
    """

    published: dict[str, int] = field(default_factory=dict)
    frames: int = 0
    outputs_matched: int = 0
    timeouts: int = 0
    loops: int = 0
    wall_s: float = 0.0
    stopped: bool = False


def open_bag(path: str | Path) -> Reader:
    """Verify a bag (:func:`~.bag_verify.verify_bag`), then open it with ``rosbags``.

    The bag is an ``.mcap`` (or ``.db3``) file or a rosbag2 directory; a directory without
    ``metadata.yaml`` that holds exactly one ``.mcap`` file is read as that file. For
    readers that want ``rosbags``' API; :class:`BagPlayer` reads through
    :class:`~.bag_verify.VerifiedBag` instead.

    Raises:
        BagPlayError: the path does not exist, is not a bag, or the bag is corrupt; the
            message names the path, what is wrong and (for corruption) the byte offset.
    """
    p = Path(path)
    verify_bag(p)
    if p.is_dir() and not (p / "metadata.yaml").exists():
        p = bag_files(p)[1][0]
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:  # rosbags raises ReaderError, KeyError, struct errors...
        text = " ".join(str(exc).split())
        raise BagError(f"cannot read bag {p}: {type(exc).__name__}: {text}", bag=p) from exc
    return reader


def unchecked_note(report: BagReport) -> str:
    """Why the bag's message bytes are not all covered by CRCs (one line; "" if they are)."""
    if report.checksummed:
        return ""
    why = "SQLite storage" if report.storage == "sqlite3" else "its CRC fields are 0"
    return (
        f"{report.path} has no checksums ({why}): it passed the structure and message "
        "checks, but a bit flip inside compressed message data cannot be detected"
    )


def _check_checksums(report: BagReport, required: bool) -> None:
    note = unchecked_note(report)
    if required and note:
        raise BagError(
            f"{note}; refused (require_checksums / --require-checksums)", bag=report.path
        )


def message_class(msgtype: str) -> type:
    """The rclpy message class of a type name: ``"sensor_msgs/msg/Image"`` -> ``Image``.

    Raises:
        BagPlayError: the name is not ``pkg/msg/Name`` or the class cannot be imported.
    """
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise BagPlayError(f"message type {msgtype!r} is not of the form pkg/msg/Name")
    try:
        cls = getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError) as exc:
        raise BagPlayError(
            f"message type {msgtype!r}: no rclpy message class ({exc}); is its package installed?"
        ) from exc
    return cls


def _stamp_of(stamp: Any) -> Stamp:
    return int(stamp.sec), int(stamp.nanosec)


def output_stamps(msg: Any) -> list[Stamp]:
    """Header stamps ``(sec, nanosec)`` carried by an output message.

    The header's, and every marker's of a MarkerArray; empty when there is none.
    """
    stamps: list[Stamp] = []
    header = getattr(msg, "header", None)
    if header is not None:
        stamps.append(_stamp_of(header.stamp))
    for marker in getattr(msg, "markers", None) or ():
        stamps.append(_stamp_of(marker.header.stamp))
    return stamps


class BagPlayer(Node):
    """A node that publishes the messages of a bag on their topics.

    The whole bag is verified before the node is created (module docstring); during the
    play each chunk is handed out only if its bytes are still those verified, else the
    play ends with :attr:`error` set to a :class:`BagError` before any of that chunk's
    messages is published.

    Args:
        bag_path: the bag (``.mcap`` file or rosbag2 directory).
        options: how to play it (:class:`PlayOptions`).
        node_name: the node's name.
        context: the rclpy context (None: the default one).
        verified: the bag, verified already (:class:`~.bag_verify.VerifiedBag` of
            ``bag_path``); None: verify it here.
        **node_kwargs: passed to :class:`rclpy.node.Node`.

    Raises:
        BagPlayError: missing, unreadable or corrupt bag, no CRCs where
            ``options.require_checksums``, unknown message types, filtered topics that the
            bag does not have.
    """

    def __init__(
        self,
        bag_path: str | Path,
        options: PlayOptions | None = None,
        *,
        node_name: str = "bag_player",
        context: Context | None = None,
        verified: VerifiedBag | None = None,
        **node_kwargs: Any,
    ) -> None:
        self.options = options or PlayOptions()
        self.bag_path = Path(bag_path)
        self._bag = verified if verified is not None else VerifiedBag(self.bag_path)
        #: What the verify pass checked (:class:`~.bag_verify.BagReport`).
        self.report = self._bag.report
        _check_checksums(self.report, self.options.require_checksums)
        connections = self._select_connections(self._bag.channels)
        classes, skipped = self._message_classes(connections)
        self._connections = [c for c in connections if c.topic in classes]
        #: Bag topic -> why it is not published (an optional type that does not import).
        self.skipped = skipped
        wait_cls = message_class(self.options.wait_type) if self.options.fast else None
        super().__init__(node_name, context=context, **node_kwargs)
        for topic, reason in skipped.items():
            self.get_logger().warning(f"skipping {topic}: {reason}")
        self._classes = classes
        self._publishers_by_topic: dict[str, Publisher] = {}
        for topic, cls in classes.items():
            latched = topic in self.options.latched_topics
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=self.options.qos_depth,
                reliability=ReliabilityPolicy.RELIABLE,
                durability=(
                    DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
                ),
            )
            self._publishers_by_topic[topic] = self.create_publisher(
                cls, self.options.prefix + topic, qos
            )
        self._cond = threading.Condition()
        self._received: set[Stamp] = set()
        self._stop = threading.Event()
        #: Set when the play has finished (or failed, or was stopped).
        self.done = threading.Event()
        #: Statistics of the play (complete once :attr:`done` is set).
        self.stats = PlayStats(published=dict.fromkeys(classes, 0))
        #: The exception that ended the play thread, if any.
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None
        if wait_cls is not None:
            self.create_subscription(
                wait_cls,
                self.options.wait_topic,
                self._on_output,
                QoSProfile(
                    history=HistoryPolicy.KEEP_LAST,
                    depth=self.options.qos_depth,
                    reliability=ReliabilityPolicy.RELIABLE,
                ),
            )

    # -------------------------------------------------------------- set-up
    def _select_connections(self, connections: Iterable[BagChannel]) -> list[BagChannel]:
        conns = list(connections)
        wanted = self.options.topics
        if wanted is None:
            return conns
        have = sorted({c.topic for c in conns})
        missing = [t for t in wanted if t not in have]
        if missing:
            raise BagPlayError(f"topics {missing} are not in {self.bag_path}; it has {have}")
        return [c for c in conns if c.topic in wanted]

    def _message_classes(
        self, connections: Iterable[BagChannel]
    ) -> tuple[dict[str, type], dict[str, str]]:
        """Topic -> rclpy class, and topic -> reason for the optional types skipped."""
        classes: dict[str, type] = {}
        skipped: dict[str, str] = {}
        asked = set(self.options.topics or ())
        for c in connections:
            try:
                classes[c.topic] = message_class(c.msgtype)
            except BagPlayError:
                if c.msgtype not in OPTIONAL_TYPES or c.topic in asked:
                    raise
                package = c.msgtype.split("/")[0]
                skipped[c.topic] = f"{c.msgtype} is not available here ({package} does not import)"
        return classes, skipped

    @property
    def topics(self) -> dict[str, str]:
        """Bag topic -> published topic name."""
        return {t: self.options.prefix + t for t in self._publishers_by_topic}

    @property
    def message_classes(self) -> dict[str, type]:
        """Bag topic -> rclpy message class."""
        return dict(self._classes)

    def _on_output(self, msg: Any) -> None:
        stamps = output_stamps(msg)
        if not stamps:
            return
        with self._cond:
            self._received.update(stamps)
            if len(self._received) > 10_000:  # bound the memory of long plays
                self._received = set(stamps)
            self._cond.notify_all()

    # -------------------------------------------------------------- play
    def start(self) -> threading.Thread:
        """Play in a worker thread (spin the node meanwhile); returns the thread."""
        if self._thread is not None:
            raise BagPlayError("this player has already been started")
        self._thread = threading.Thread(target=self._run, name="bag_player", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self) -> None:
        """Ask a running play to end after the current message."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()

    def _run(self) -> None:
        try:
            self.play()
        except BaseException as exc:  # reported through .error, the node stays usable
            self.error = exc
            self.get_logger().error(f"play failed: {type(exc).__name__}: {exc}")
        finally:
            self.done.set()

    def _wait_for_graph(self) -> None:
        deadline = time.monotonic() + self.options.wait_for_subscribers_s
        while time.monotonic() < deadline and not self._stop.is_set():
            # The image topic is what the graph consumes; ground-truth topics may have no
            # subscriber at all (waiting for every topic would always time out).
            image_pub = self._publishers_by_topic.get(self.options.image_topic)
            pubs = [image_pub] if image_pub is not None else self._publishers_by_topic.values()
            ready = all(p.get_subscription_count() > 0 for p in pubs)
            if self.options.fast:
                ready = ready and self.count_publishers(self.options.wait_topic) > 0
            if ready:
                return
            self._stop.wait(0.02)

    def _wait_output(self, stamp: Stamp) -> bool:
        """Fast mode: wait for an output stamped ``stamp``; True if it came in time."""
        deadline = time.monotonic() + self.options.wait_timeout_s
        with self._cond:
            while stamp not in self._received and not self._stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0.0:
                    break
                self._cond.wait(left)
            ok = stamp in self._received
            self._received.discard(stamp)
        if ok:
            self.stats.outputs_matched += 1
        elif not self._stop.is_set():
            self.stats.timeouts += 1
            self.get_logger().warn(
                f"no output on {self.options.wait_topic} for stamp {stamp[0]}.{stamp[1]:09d} "
                f"within {self.options.wait_timeout_s:g} s; going on"
            )
        return ok

    def play(self) -> PlayStats:
        """Publish the bag (blocking); returns :attr:`stats`.

        The node must be spun by an executor meanwhile in fast mode (the outputs arrive
        through its subscription); :meth:`start` runs this in a thread.
        """
        opts = self.options
        t_begin = time.monotonic()
        self._wait_for_graph()
        loop = 0
        while (opts.loops == 0 or loop < opts.loops) and not self._stop.is_set():
            self._play_once()
            if self._stop.is_set():
                break
            loop += 1
            self.stats.loops = loop
        self.stats.stopped = self._stop.is_set()
        self.stats.wall_s = time.monotonic() - t_begin
        return self.stats

    def _play_once(self) -> None:
        opts = self.options
        pending: Stamp | None = None  # fast mode: the last image, output not yet seen
        pending_ts = 0
        t0_wall: float | None = None
        t0_bag = 0
        for m in self._bag.messages(c.topic for c in self._connections):
            ts = m.log_time_ns
            if self._stop.is_set():
                return
            if opts.fast:
                if pending is not None and ts > pending_ts:
                    self._wait_output(pending)
                    pending = None
            else:
                if t0_wall is None:
                    t0_wall, t0_bag = time.monotonic(), ts
                delay = t0_wall + (ts - t0_bag) / 1e9 / opts.rate - time.monotonic()
                if delay > 0.0 and self._stop.wait(delay):
                    return
            msg = self._deserialize(m)
            self._publishers_by_topic[m.topic].publish(msg)
            self.stats.published[m.topic] += 1
            if m.topic == opts.image_topic:
                self.stats.frames += 1
                if opts.fast:
                    pending, pending_ts = _stamp_of(msg.header.stamp), ts
        if pending is not None:
            self._wait_output(pending)

    def _deserialize(self, m: BagMessage) -> Any:
        try:
            return deserialize_message(m.data, self._classes[m.topic])
        except Exception as exc:  # rclpy raises several types; verified bytes should not
            raise BagError(
                f"cannot read bag {self.bag_path}: message on {m.topic!r} does not deserialise "
                f"with rclpy ({type(exc).__name__}: {' '.join(str(exc).split())[:100]}) "
                f"at byte {m.offset}",
                bag=self.bag_path,
                offset=m.offset,
            ) from exc

    def destroy_node(self) -> None:
        """Stop a running play and destroy the node (nothing stays open between chunks)."""
        self.stop()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        super().destroy_node()


# ---------------------------------------------------------------------- command line


def add_play_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``play`` arguments to ``parser``."""
    parser.add_argument("bag", type=Path, help="bag: an .mcap file or a rosbag2 directory")
    parser.add_argument(
        "--rate",
        type=float,
        default=1.0,
        help="playback rate: 1.0 real time, 2.0 twice as fast, 0 = fast mode (default 1.0)",
    )
    parser.add_argument(
        "--fast",
        action="store_true",
        help="fast mode (--rate 0): each next frame once the graph answered the last one",
    )
    parser.add_argument(
        "--wait-topic",
        default=DEFAULT_WAIT_TOPIC,
        help=f"fast mode: output topic awaited after each image (default {DEFAULT_WAIT_TOPIC})",
    )
    parser.add_argument(
        "--wait-type",
        default=DEFAULT_WAIT_TYPE,
        help=f"message type of --wait-topic (default {DEFAULT_WAIT_TYPE})",
    )
    parser.add_argument(
        "--wait-timeout",
        type=float,
        default=1.0,
        help="fast mode: longest wait for one image's output, s (default 1)",
    )
    parser.add_argument(
        "--image-topic",
        default=DEFAULT_IMAGE_TOPIC,
        help=f"bag topic that starts a frame (default {DEFAULT_IMAGE_TOPIC})",
    )
    parser.add_argument("--topics", nargs="+", default=None, help="publish only these topics")
    parser.add_argument(
        "--loop", type=int, default=1, help="times to play the bag, 0 = until stopped (default 1)"
    )
    parser.add_argument(
        "--prefix", default="", help="prefix for every published topic, e.g. /replay"
    )
    parser.add_argument(
        "--wait-subscribers",
        type=float,
        default=2.0,
        help="wait up to this long for subscribers before the first message, s (default 2)",
    )
    parser.add_argument(
        "--require-checksums",
        action="store_true",
        help="refuse a bag whose message bytes are not all covered by CRCs (docs/bags.md)",
    )
    parser.add_argument(
        "--domain-id",
        type=int,
        default=None,
        help="ROS domain id (default: ROS_DOMAIN_ID from the environment)",
    )


def _options_from_args(args: argparse.Namespace) -> PlayOptions:
    return PlayOptions(
        rate=0.0 if args.fast else float(args.rate),
        wait_topic=args.wait_topic,
        wait_type=args.wait_type,
        wait_timeout_s=float(args.wait_timeout),
        image_topic=args.image_topic,
        topics=tuple(args.topics) if args.topics else None,
        loops=int(args.loop),
        prefix=args.prefix,
        wait_for_subscribers_s=float(args.wait_subscribers),
        require_checksums=bool(getattr(args, "require_checksums", False)),
    )


def run_play(args: argparse.Namespace) -> int:
    """Run ``play`` with parsed arguments; returns 0, or 130 when interrupted.

    The bag is verified whole before ROS starts; a bag without checksums is played with a
    one-line warning on stderr (refused with ``--require-checksums``).

    Raises:
        BagPlayError: bad options, a missing, unreadable or corrupt bag (before any node is
            created; the message names the bag, what is wrong and the byte offset), or a
            chunk that changed on disk during the play (before any of its messages).
    """
    options = _options_from_args(args)
    verified = VerifiedBag(args.bag)  # a clear error before ROS starts
    _check_checksums(verified.report, options.require_checksums)
    note = unchecked_note(verified.report)
    if note:
        print(f"play: warning: {note}", file=sys.stderr)
    # A driver in its own process: the large-image profile, as bringup sets it (docs/ros.md).
    from stent_instantiation.nodes.bringup import set_dds_environment

    line = set_dds_environment()
    if line:
        print(f"play: {line}", file=sys.stderr)
    rclpy.init(domain_id=args.domain_id)
    player: BagPlayer | None = None
    status = 0
    try:
        player = BagPlayer(args.bag, options, verified=verified)
        executor = SingleThreadedExecutor()
        executor.add_node(player)
        player.start()
        while not player.done.is_set():
            executor.spin_once(timeout_sec=0.05)
        if player.error is not None:
            raise player.error
        s = player.stats
        print(
            f"play: {sum(s.published.values())} messages, {s.frames} frames, {s.loops} loop(s) "
            f"in {s.wall_s:.1f} s"
            + (f"; outputs {s.outputs_matched}, timeouts {s.timeouts}" if options.fast else ""),
            file=sys.stderr,
        )
    except (KeyboardInterrupt, ExternalShutdownException):
        status = 130
    finally:
        if player is not None:
            player.destroy_node()
        rclpy.try_shutdown()
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m stent_instantiation.nodes.tools.bag_play`` (the same as ``play``)."""
    parser = argparse.ArgumentParser(prog="play", description="Publish a bag into a ROS graph.")
    add_play_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_play(args)
    except StentInstantiationError as exc:
        print(f"play: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
