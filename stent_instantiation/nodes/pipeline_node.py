"""What every node of the graph shares: declared parameters, counters, latency, diagnostics.

A :class:`PipelineNode` declares its parameters with descriptors (description, range or
allowed values), validates run-time changes (``apply_parameters`` may refuse one with a
reason), counts frames in / out / dropped / rejected, keeps a window of per-stage
latencies, and publishes a ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` every
``diagnostics_period_s`` and at once when a frame is rejected. A node never dies on a
bad frame: the callback reports it and returns.

Topic names are relative (``stent/...``, ``fluoro/...``): a node in a namespace
(``-r __ns:=/cath1``, or ``namespace=`` in the constructor) publishes and subscribes
under it. ``/diagnostics`` alone is absolute, as ROS expects (one aggregator for the
robot). Every node has the parameters ``source_frame`` and ``isocenter_frame`` (the two
frame ids, msg_adapters.frames) and ``hardware_id``.

Lifecycle: every node is a ``rclpy.lifecycle.LifecycleNode`` (a managed node). The
constructor only declares parameters and the diagnostics publisher; ``configure`` loads
what the node needs (design, C-arm, model: :meth:`PipelineNode.configure`) and creates
its publishers (lifecycle publishers) and subscriptions; ``activate`` starts processing;
``deactivate`` stops it (frames arriving meanwhile are counted as ``frames_inactive`` and
not processed) and keeps every state (design, model, smoother); ``cleanup`` releases it
all; ``shutdown`` cleans up from any state. With the read-only parameter ``autostart``
(default true) the node configures and activates itself at construction, so plain
start-up needs no lifecycle manager; a failed autostart raises the configure error.

Diagnostics are named as diagnostic_updater names them: ``"<node name>: <task>"``
(the node's :attr:`PipelineNode.DIAGNOSTIC_TASK`, e.g. ``"segment_pose: segment poses"``),
with ``hardware_id`` the parameter, or the C-arm's name when it is empty. Levels of the
periodic summary: OK (frames processed, none rejected or dropped), WARN (frames have been
rejected or dropped; a rejection is also sent at once, WARN for a bad input or a frame the
core refuses with a documented error, ERROR for any other error while processing it, a
bug), STALE (no input frame yet, or none during the last
:data:`STALE_PERIODS` periods).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.lifecycle import (
    LifecycleNode,
    LifecyclePublisher,
    LifecycleState,
    TransitionCallbackReturn,
)
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from msg_adapters import (
    CARM_ISOCENTER_FRAME,
    XRAY_SOURCE_FRAME,
    DiagnosticLevel,
    diagnostic_array,
    diagnostic_status,
    stamp_to_seconds,
)
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.io.resources import DEFAULT_CARM
from stent_instantiation.nodes.intra_process import (
    IntraProcessBus,
    IntraProcessPublisher,
    LocalSubscription,
)
from stent_instantiation.stopwatch import elapsed_ms

if TYPE_CHECKING:  # pragma: no cover - carm_source imports this module
    from stent_instantiation.nodes.carm_source import CArmSource

#: The ROS-wide diagnostics topic (absolute: the only topic that ignores namespaces).
DIAGNOSTICS_TOPIC = "/diagnostics"
#: Hardware id of the diagnostics when ``hardware_id`` is empty and the C-arm has no name.
DEFAULT_HARDWARE_ID = "stent_instantiation"
#: The summary turns STALE after this many diagnostics periods without an input frame.
STALE_PERIODS = 5
#: Latencies kept per stage for the diagnostics percentiles.
LATENCY_WINDOW = 300

#: Reliable, keep-last 10: poses, markers, paths between nodes.
RELIABLE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: Reliable + transient-local, keep-last 1: meshes, paths and static data for late joiners.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def image_qos(kind: str, depth: int = 2) -> QoSProfile:
    """Subscriber QoS for images, keep-last ``depth``.

    ``kind``: ``"sensor_data"`` (best effort, matches every publisher) or ``"reliable"``
    (only matches reliable publishers, never loses a frame on the wire).

    Raises:
        ValueError: another ``kind``.
    """
    if kind == "sensor_data":
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=depth,
            reliability=qos_profile_sensor_data.reliability,
            durability=DurabilityPolicy.VOLATILE,
        )
    if kind == "reliable":
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=depth,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
    raise ValueError(f"qos must be 'sensor_data' or 'reliable', got {kind!r}")


@dataclass(frozen=True)
class Param:
    """One declared parameter.

    Attributes:
        name: parameter name.
        default: default value; its type is the parameter's type (int is not double).
        description: one line for ``ros2 param describe``.
        bounds: ``(low, high)`` inclusive for int/float parameters, or None.
        choices: allowed values of a string parameter, or None.
        read_only: changes at run time are refused.
    """

    name: str
    default: Any
    description: str
    bounds: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False

    def descriptor(self) -> ParameterDescriptor:
        """The ROS descriptor (ranges enforced by rclpy itself)."""
        text = self.description
        if self.choices:
            text += f" (one of: {', '.join(self.choices)})"
        d = ParameterDescriptor(description=text, read_only=self.read_only)
        if self.bounds is not None:
            lo, hi = self.bounds
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
            elif isinstance(self.default, float):
                d.floating_point_range = [
                    FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)
                ]
        return d


@dataclass
class NodeStats:
    """Counters and latency windows of one node (ms).

    ``inactive`` counts input frames that arrived while the node was not active (they
    are not processed and not in ``frames_in``).
    """

    frames_in: int = 0
    frames_out: int = 0
    dropped: int = 0
    rejected: int = 0
    inactive: int = 0
    last_reason: str = ""
    latency_ms: dict[str, deque] = field(default_factory=dict)

    def add_latency(self, stage: str, ms: float) -> None:
        """Record one latency sample of ``stage`` (ms)."""
        self.latency_ms.setdefault(stage, deque(maxlen=LATENCY_WINDOW)).append(float(ms))

    def percentiles(self) -> dict[str, float]:
        """``{"<stage>_p50_ms", "<stage>_p95_ms"}`` over the window."""
        out = {}
        for stage, values in self.latency_ms.items():
            if values:
                arr = np.fromiter(values, float)
                out[f"{stage}_p50_ms"] = float(np.percentile(arr, 50))
                out[f"{stage}_p95_ms"] = float(np.percentile(arr, 95))
        return out


def design_file_param() -> Param:
    """The ``design_file`` parameter (the nodes that need the design)."""
    return Param("design_file", "fenestrated", "design file or shipped name")


def carm_file_param(use: str) -> Param:
    """The ``carm_file`` parameter; ``use`` says what the node takes from it."""
    return Param("carm_file", DEFAULT_CARM, f"C-arm file or shipped name ({use})")


class FrameRejectedError(Exception):
    """A frame that cannot be processed (the reason goes to ``/diagnostics``)."""


#: The parameters of every node (frame ids, hardware id, diagnostics period).
COMMON_PARAMS = (
    Param(
        "diagnostics_period_s",
        1.0,
        "period of the /diagnostics summary (s)",
        bounds=(0.05, 60.0),
        read_only=True,
    ),
    Param(
        "source_frame",
        XRAY_SOURCE_FRAME,
        "frame id of the X-ray source (camera, REP 103 optical: z from the focal spot to the "
        "detector, x right, y down in the image) when the input header has none; a non-empty "
        "input frame_id is kept",
    ),
    Param(
        "isocenter_frame",
        CARM_ISOCENTER_FRAME,
        "frame id of the isocenter / patient frame (the fixed frame; set it alike on every node)",
    ),
    Param(
        "hardware_id",
        "",
        "hardware_id of the diagnostics ('' = the C-arm's name)",
    ),
    Param(
        "autostart",
        True,
        "configure and activate at start-up (false: wait for a lifecycle manager)",
        read_only=True,
    ),
)


def _state_label(state: Any) -> str:
    return state[1] if isinstance(state, tuple) else str(state)


class PipelineNode(LifecycleNode):
    """Base of the graph's nodes (module docstring).

    Subclasses put everything they load and every publisher and subscription in
    :meth:`configure` (run by the ``configure`` transition), and drop what they loaded in
    :meth:`release` (``cleanup``); their constructor only calls this one.

    Args:
        node_name: the node's name.
        params: the node's own parameters (:data:`COMMON_PARAMS` are added).
        intra_process_bus: the bus of the nodes composed in this process
            (:mod:`stent_instantiation.nodes.intra_process`; ``create_pipeline`` makes one):
            the node's outputs go to their local subscribers without DDS. None: DDS only.
        **kwargs: passed to ``rclpy.node.Node`` (``context``, ``namespace``,
            ``parameter_overrides``, ...).

    Raises:
        Exception: with ``autostart``, the error that made ``configure`` fail.

    Attributes:
        DIAGNOSTIC_TASK: the task part of the summary's name, ``"<node>: <task>"``.
        carm_source: the node's C-arm (set by the nodes that follow one, once configured).
    """

    DIAGNOSTIC_TASK = "frames"

    def __init__(
        self,
        node_name: str,
        params: Sequence[Param],
        intra_process_bus: IntraProcessBus | None = None,
        **kwargs: Any,
    ) -> None:
        # Every callback of the node holds it: with intra-process hand-off a frame runs in
        # the upstream node's thread while this node's executor may run a timer.
        self._callback_lock = threading.RLock()
        self.intra_process_bus = intra_process_bus
        self._local_subs: list[LocalSubscription] = []
        super().__init__(node_name, **kwargs)
        self._params = {p.name: p for p in (*COMMON_PARAMS, *params)}
        for p in self._params.values():
            self.declare_parameter(p.name, p.default, p.descriptor())
        self.stats = NodeStats()
        self.carm_source: CArmSource | None = None
        self.configured = False
        self.active = False
        self.configure_error: BaseException | None = None
        self._entities: list[Any] = []  # publishers and subscriptions made in configure
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, RELIABLE_QOS)
        self._diag_timer = self.create_timer(
            self.param("diagnostics_period_s"), self.serialised(self.publish_diagnostics)
        )
        self._last_stamp: Any = None
        self._last_input = -math.inf  # time.monotonic() of the last frame
        self.add_on_set_parameters_callback(self._on_set_parameters)
        change = getattr(self, "_service_change_state", None)
        if change is not None:  # an invalid transition id answers failure, not an exception
            change.callback = self._guarded(change.callback)
        if self.param("autostart"):
            self.autostart()

    def serialised(self, callback: Callable[..., Any]) -> Callable[..., Any]:
        """``callback`` holding the node's callback lock (and the bus's turn, if any).

        The node's callbacks never run at the same time, whichever thread calls them;
        messages they publish to local subscribers are delivered once the lock is
        released (:meth:`IntraProcessBus.leave`).
        """

        def run(*args: Any) -> Any:
            with self.serial_section():
                return callback(*args)

        return run

    @contextmanager
    def serial_section(self) -> Iterator[None]:
        """The node's callback lock, as :meth:`serialised` takes it, for a block of code.

        Lifecycle transitions and parameter changes run in it too: what they publish to
        local subscribers is delivered after the lock is released, never under it.
        """
        bus = self.intra_process_bus
        if bus is not None:
            bus.enter()
        try:
            with self._callback_lock:
                yield
        finally:
            if bus is not None:
                bus.leave()

    def destroy_node(self) -> None:
        """Leave the intra-process bus, then destroy the node (after a running callback)."""
        with self._callback_lock:
            self._leave_bus()
            super().destroy_node()

    def _leave_bus(self) -> None:
        bus = self.intra_process_bus
        if bus is not None:
            for local in self._local_subs:
                bus.unregister(local)
        self._local_subs.clear()

    # ------------------------------------------------------------------ lifecycle
    @staticmethod
    def _guarded(callback: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
        def change_state(request: Any, response: Any) -> Any:
            try:
                return callback(request, response)
            except Exception:  # rclpy raises RCLError for a transition not valid here
                response.success = False
                return response

        return change_state

    def autostart(self) -> None:
        """Configure and activate (``autostart``); raises what made ``configure`` fail."""
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise self.configure_error or RuntimeError(f"{self.get_name()}: configure failed")
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise RuntimeError(f"{self.get_name()}: activate failed")

    def lifecycle_state(self) -> str:
        """The current state's label (``unconfigured``, ``inactive``, ``active``, ...)."""
        return _state_label(self._state_machine.current_state)

    def configure(self) -> None:
        """Load what the node needs and create its topics (override; raise to refuse)."""

    def release(self) -> None:
        """Drop what :meth:`configure` loaded (override; publishers are destroyed here)."""

    def on_transition(self) -> None:
        """Called on every lifecycle transition that keeps the node (activate, deactivate).

        Override to forget per-stream state (the ``segment_pose`` node's tracker).
        """

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """``configure``: validate the parameters and run :meth:`configure`."""
        with self.serial_section():
            self.configure_error = None
            try:
                self.check_choices()
                self.configure()
            except Exception as exc:  # refused: back to unconfigured, the reason logged
                self.configure_error = exc
                self.get_logger().error(f"configure failed: {type(exc).__name__}: {exc}")
                self._release_all()
                return TransitionCallbackReturn.FAILURE
            self.configured = True
            return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """``activate``: enable the lifecycle publishers and start processing frames."""
        with self.serial_section():
            result = super().on_activate(state)
            self.active = result == TransitionCallbackReturn.SUCCESS
            self.on_transition()
            return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """``deactivate``: stop processing; every loaded state is kept."""
        with self.serial_section():
            self.active = False
            self.on_transition()
            return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """``cleanup``: destroy the topics and drop what ``configure`` loaded."""
        with self.serial_section():
            self._release_all()
            return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """``shutdown`` (from any state): stop and release everything."""
        with self.serial_section():
            self.active = False
            if self.configured:
                self._release_all()
            return super().on_shutdown(state)

    def _release_all(self) -> None:
        self.active = False
        self._leave_bus()
        for entity in reversed(self._entities):
            if isinstance(entity, LifecyclePublisher):
                self.destroy_lifecycle_publisher(entity)
            elif isinstance(entity, Publisher):
                self.destroy_publisher(entity)
            else:
                self.destroy_subscription(entity)
        self._entities.clear()
        self.release()
        self.carm_source = None
        self.configured = False

    def output(self, msg_type: Any, topic: str, qos: QoSProfile) -> LifecyclePublisher:
        """A lifecycle publisher (publishes only while active), released on cleanup.

        With an intra-process bus, an :class:`IntraProcessPublisher` (local subscribers
        get the message directly; DDS only when someone else listens).
        """
        bus = self.intra_process_bus
        if bus is None:
            pub = self.create_lifecycle_publisher(msg_type, topic, qos)
        else:  # as LifecycleNode.create_lifecycle_publisher, with our publisher class
            handler: list[IntraProcessPublisher] = []
            events = PublisherEventCallbacks(
                matched=lambda info: handler[0].on_matched(info) if handler else None
            )
            pub = self.create_publisher(
                msg_type,
                topic,
                qos,
                event_callbacks=events,
                publisher_class=IntraProcessPublisher,
            )
            pub.attach(bus)
            handler.append(pub)
            self._managed_entities.add(pub)
        if self.active:  # made while active (a new design's topics): enable it now
            pub.on_activate(None)
        self._entities.append(pub)
        return pub

    def drop_output(self, pub: LifecyclePublisher) -> None:
        """Destroy a publisher made by :meth:`output` before cleanup."""
        if pub in self._entities:
            self._entities.remove(pub)
        self.destroy_lifecycle_publisher(pub)

    def subscribe(
        self,
        msg_type: Any,
        topic: str,
        callback: Callable[[Any], None],
        qos: QoSProfile,
        frames: bool = True,
        raw: bool = False,
        with_info: bool = False,
    ) -> Any:
        """A subscription released on cleanup; ``frames``: processed only while active.

        ``raw``: the callback takes the serialised CDR bytes (rclpy's ``raw=True``).
        ``with_info``: the callback takes ``(msg, info)``, rclpy's ``MessageInfo`` (a
        message handed over in the process gets the hand-off's time as its timestamps).

        A message of a ``frames`` input that arrives while the node is not active is
        counted (``stats.inactive``, the ``frames_inactive`` diagnostic value) and dropped.
        """
        bus = self.intra_process_bus
        local: list[LocalSubscription] = []  # set once the subscription exists

        def receive(msg: Any, *info: Any) -> None:
            if local and not bus.handing_off and local[0].is_copy(msg):
                return  # the DDS copy of a message handed to this node already
            if frames and not self.active:
                self.stats.inactive += 1
                return
            callback(msg, *info)

        serial = self.serialised(receive)
        if with_info:  # rclpy passes the MessageInfo to a callback of two parameters

            def entry(msg: Any, info: Any) -> None:
                serial(msg, info)

        else:

            def entry(msg: Any) -> None:
                serial(msg)

        sub = self.create_subscription(msg_type, topic, entry, qos, raw=raw)
        self._entities.append(sub)
        if bus is not None:
            local.append(bus.register(self, sub, with_info=with_info))
            self._local_subs.append(local[0])
        return sub

    # ------------------------------------------------------------------ parameters
    def param(self, name: str) -> Any:
        """The current value of a declared parameter."""
        return self.get_parameter(name).value

    def _on_set_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        values = {}
        for p in changes:
            spec = self._params.get(p.name)
            if spec is None:
                continue
            if spec.read_only:
                return SetParametersResult(
                    successful=False, reason=f"{p.name} is read-only (set it at start-up)"
                )
            if spec.choices is not None and p.value not in spec.choices:
                return SetParametersResult(
                    successful=False,
                    reason=f"{p.name}: {p.value!r} is not one of {', '.join(spec.choices)}",
                )
            values[p.name] = p.value
        if not values:
            return SetParametersResult(successful=True)
        try:
            with self.serial_section():
                if self.configured:  # unconfigured: read at configure
                    self.apply_parameters(values)
        except Exception as exc:  # a refused change must not kill the node
            return SetParametersResult(successful=False, reason=f"{exc}")
        return SetParametersResult(successful=True)

    def check_choices(self) -> None:
        """Validate the string parameters given at start-up (raises ValueError)."""
        for spec in self._params.values():
            if spec.choices is not None and self.param(spec.name) not in spec.choices:
                raise ValueError(
                    f"parameter {spec.name}: {self.param(spec.name)!r} is not one of "
                    f"{', '.join(spec.choices)}"
                )

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        """Apply run-time changes (already range-checked); raise to refuse with a reason.

        The default accepts them: the node reads parameters when it needs them.
        """

    def source_frame_of(self, frame_id: str) -> str:
        """The source frame id of an input: its header's ``frame_id``, or ``source_frame``."""
        return frame_id or self.param("source_frame")

    def hardware_id(self) -> str:
        """The diagnostics' hardware id: the parameter, else the C-arm's name."""
        configured = self.param("hardware_id")
        if configured:
            return configured
        name = self.carm_source.carm.name if self.carm_source is not None else ""
        return name or DEFAULT_HARDWARE_ID

    def diagnostic_name(self, task: str | None = None) -> str:
        """``"<node name>: <task>"`` (diagnostic_updater's convention)."""
        return f"{self.get_name()}: {task or self.DIAGNOSTIC_TASK}"

    # ------------------------------------------------------------------ frames
    def run_frame(self, stamp: Any, work: Callable[[], bool]) -> None:
        """Run one frame's ``work`` (returns True when it published an output).

        Counts the frame, books the ``callback`` latency and turns
        :class:`FrameRejectedError` and the core's documented input errors
        (``StentInstantiationError``, e.g. no segment with a usable pose) into a WARN
        rejection on ``/diagnostics``, and any other error (a bug) into an ERROR one.
        """
        self.stats.frames_in += 1
        self._last_stamp = stamp
        self._last_input = time.monotonic()
        t0 = time.perf_counter()
        try:
            published = work()
        except FrameRejectedError as exc:
            self.reject(stamp, str(exc), DiagnosticLevel.WARN)
            return
        except StentInstantiationError as exc:
            self.reject(stamp, f"{type(exc).__name__}: {exc}", DiagnosticLevel.WARN)
            return
        except Exception as exc:  # a node never dies on a bad frame
            self.reject(stamp, f"{type(exc).__name__}: {exc}", DiagnosticLevel.ERROR)
            return
        self.stats.add_latency("callback", elapsed_ms(t0))
        if published:
            self.stats.frames_out += 1

    def drop(self) -> None:
        """Count an input frame dropped unprocessed (back-pressure)."""
        self.stats.frames_in += 1
        self.stats.dropped += 1
        self._last_input = time.monotonic()

    def reject(self, stamp: Any, reason: str, level: DiagnosticLevel) -> None:
        """Count a rejected frame and publish the reason on ``/diagnostics`` at once."""
        self.stats.rejected += 1
        t = stamp_to_seconds(stamp) if stamp is not None else math.nan
        self.stats.last_reason = f"frame {t:.6f}: {reason}"
        self.get_logger().warning(f"rejected frame {t:.6f}: {reason}", throttle_duration_sec=1.0)
        self._publish([self._status(level, f"rejected frame: {reason}")], stamp)

    def warn(self, message: str, stamp: Any = None) -> None:
        """Publish a WARN status on ``/diagnostics`` at once (not a rejected frame)."""
        self.get_logger().warning(message, throttle_duration_sec=1.0)
        self._publish([self._status(DiagnosticLevel.WARN, message)], stamp)

    # ------------------------------------------------------------------ diagnostics
    def diagnostic_values(self) -> dict[str, Any]:
        """Extra key/values of the node's summary status (override to add)."""
        return {}

    def extra_statuses(self) -> list[DiagnosticStatus]:
        """Further statuses of the periodic summary (override, e.g. per-segment)."""
        return []

    def _status(self, level: DiagnosticLevel, message: str) -> DiagnosticStatus:
        s = self.stats
        values = {
            "frames_in": s.frames_in,
            "frames_out": s.frames_out,
            "dropped": s.dropped,
            "rejected": s.rejected,
            "frames_inactive": s.inactive,
            "lifecycle_state": self.lifecycle_state(),
            "last_reject_reason": s.last_reason,
            **s.percentiles(),
            **self.diagnostic_values(),
        }
        return diagnostic_status(
            self.diagnostic_name(),
            self.hardware_id(),
            level,
            message,
            {"node": self.get_fully_qualified_name(), **values},
        )

    def summary_level(self) -> tuple[DiagnosticLevel, str]:
        """Level and message of the periodic summary (levels: module docstring)."""
        s = self.stats
        if not self.active:
            return DiagnosticLevel.STALE, f"{self.lifecycle_state()}: not processing"
        if s.frames_in == 0:
            return DiagnosticLevel.STALE, "waiting for input"
        quiet_s = time.monotonic() - self._last_input
        if quiet_s > STALE_PERIODS * self.param("diagnostics_period_s"):
            return DiagnosticLevel.STALE, f"no input for {quiet_s:.1f} s"
        if s.rejected or s.dropped:
            return (
                DiagnosticLevel.WARN,
                f"{s.rejected} rejected, {s.dropped} dropped of {s.frames_in} frames",
            )
        return DiagnosticLevel.OK, "running"

    def publish_diagnostics(self) -> None:
        """The periodic summary (its levels: module docstring) and the extra statuses."""
        level, message = self.summary_level()
        self._publish([self._status(level, message), *self.extra_statuses()], self._last_stamp)

    def _publish(self, statuses: list[DiagnosticStatus], stamp: Any) -> None:
        if stamp is None:
            stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(diagnostic_array(stamp, statuses))
