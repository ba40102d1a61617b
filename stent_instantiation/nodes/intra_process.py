"""Intra-process hand-off: the graph's nodes in one process pass messages without DDS.

rclpy has no intra-process communication (rclcpp's ``use_intra_process_comms``): a
message from one node to another in the same process is serialised, handed to Fast DDS,
woken up in the receiving node's executor thread and deserialised again. On two cores
those three hops and four executors cost more than the stages between them (docs/ros.md,
"Intra-process hand-off"). This module is the small part of intra-process delivery the
graph needs, written here because rclpy offers none:

- an :class:`IntraProcessBus` is shared by the nodes that ``bringup`` composes in one
  process (``create_pipeline(..., intra_process=True)``, the default); every
  subscription a :class:`~stent_instantiation.nodes.pipeline_node.PipelineNode` makes is
  registered on it under its fully resolved topic name;
- an :class:`IntraProcessPublisher` (each node output) gives a message to the local
  subscriptions of its topic directly, as the same Python object (no copy: receivers
  must not modify it, which the graph's nodes do not), and publishes it on DDS only when
  someone outside needs it: a subscription that is not registered here (another process,
  RViz, a recorder, a harness's own node) or a transient-local (latched) topic, whose
  late joiners DDS serves from its history;
- deliveries are not nested: a publication inside a node's callback is queued, and the
  queue is run by the outermost callback of the thread once it has released its node's
  lock (:meth:`IntraProcessBus.leave`). So a thread holds at most one node's callback lock
  at a time (no lock-order deadlock) and the frames go downstream in publication order
  (a ``CameraInfo`` before its image, a segment status before its poses).

A receiving node's DDS subscription stays (graph introspection shows it and a publisher
in another process still reaches it); when a message was also published on DDS because
someone outside listens, the local receiver drops the DDS copy of what it already got
(:meth:`LocalSubscription.is_copy`, by header stamp). Messages without a header
(``std_msgs/String``, ``shape_msgs/Mesh``) always go over DDS alone.

Threads: the whole chain of a frame runs in the thread of the node whose callback
published it first (the ingest node's, for an image). Every node serialises its own
callbacks with a lock (:meth:`PipelineNode.serialised`), so a node's timer or parameter
callback on its own executor thread never runs during a frame handed to it.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from rclpy.lifecycle import LifecyclePublisher
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

#: How many handed-off stamps a receiver remembers to recognise their DDS copies.
KEPT_COPIES = 64


def header_stamp(msg: Any) -> tuple[int, int] | None:
    """``(sec, nanosec)`` of the message's header, None when it has no header."""
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    return (int(stamp.sec), int(stamp.nanosec))


def cdr_stamp(data: bytes, offset: int = 4) -> tuple[int, int] | None:
    """``(sec, nanosec)`` at byte ``offset`` of little-endian CDR ``data``, else None.

    The default is right for a serialised message whose first field is a
    ``std_msgs/Header`` (its stamp follows the 4-byte encapsulation); :func:`starts_with_header`
    tells which types are. None when ``data`` is not little-endian CDR or too short.
    """
    if len(data) < offset + 8 or data[:2] != b"\x00\x01":
        return None
    return (
        int.from_bytes(data[offset : offset + 4], "little", signed=True),
        int.from_bytes(data[offset + 4 : offset + 8], "little"),
    )


_HEADER_FIRST: dict[Any, bool] = {}


def starts_with_header(msg_type: Any) -> bool:
    """Whether the message class's first field is a ``std_msgs/Header``."""
    known = _HEADER_FIRST.get(msg_type)
    if known is None:
        fields = list(getattr(msg_type, "get_fields_and_field_types", dict)().items())
        known = bool(fields) and fields[0] == ("header", "std_msgs/Header")
        _HEADER_FIRST[msg_type] = known
    return known


def message_stamp(msg: Any, msg_type: Any) -> tuple[int, int] | None:
    """The header stamp of a message object, or of CDR bytes of a ``msg_type``."""
    if isinstance(msg, bytes):
        return cdr_stamp(msg) if starts_with_header(msg_type) else None
    return header_stamp(msg)


@dataclass(eq=False)
class LocalSubscription:
    """A node's subscription as the bus knows it.

    Attributes:
        node: the receiving node (its ``get_logger`` names errors).
        subscription: the rclpy subscription; its ``callback`` attribute is called (a
            wrapper put there later, such as a benchmark's CPU timer, applies).
        msg_type: the subscription's message class (others are not handed to it).
        with_info: its callback takes ``(msg, info)`` (rclpy's ``MessageInfo``); a handed
            message gets an info whose timestamps are the hand-off's time.
        alive: False once unregistered: a message still queued for it is not delivered.
    """

    node: Any
    subscription: Any
    msg_type: Any
    with_info: bool = False
    alive: bool = True
    _copies: deque = field(default_factory=lambda: deque(maxlen=KEPT_COPIES))

    def takes(self, msg: Any, msg_type: Any) -> bool:
        """Whether a message of the publisher's ``msg_type`` (an object or CDR bytes) is for it."""
        if isinstance(msg, bytes):
            return msg_type is self.msg_type
        return isinstance(msg, self.msg_type)

    def deliver(self, msg: Any) -> None:
        """Call the subscription's callback with ``msg`` as it takes it."""
        msg = self.convert(msg)
        if self.with_info:
            now = time.time_ns()
            info = {
                "source_timestamp": now,
                "received_timestamp": now,
                "publication_sequence_number": 0,
                "reception_sequence_number": 0,
            }
            self.subscription.callback(msg, info)
        else:
            self.subscription.callback(msg)

    @property
    def raw(self) -> bool:
        """The subscription takes serialised bytes (``raw=True``)."""
        return bool(getattr(self.subscription, "raw", False))

    def convert(self, msg: Any) -> Any:
        """``msg`` as this subscription takes it (bytes for a raw one, else the object)."""
        if isinstance(msg, bytes) != self.raw:
            return serialize_message(msg) if self.raw else deserialize_message(msg, self.msg_type)
        return msg

    def expect_copy(self, stamp: tuple[int, int]) -> None:
        """The message of ``stamp`` also goes over DDS: its copy will be dropped."""
        self._copies.append(stamp)

    def is_copy(self, msg: Any) -> bool:
        """True (and forgotten) when ``msg`` is the DDS copy of a handed-off message."""
        stamp = message_stamp(msg, self.msg_type)
        if stamp is None:
            return False
        try:  # another thread may append (and so evict) meanwhile
            self._copies.remove(stamp)
        except ValueError:
            return False
        return True


class _ThreadState(threading.local):
    def __init__(self) -> None:
        self.depth = 0  # node callbacks running in this thread (nested through the queue)
        self.draining = False
        self.queue: deque[tuple[LocalSubscription, Any]] = deque()
        self.handing_off = False  # a callback now running was called by the bus


class IntraProcessBus:
    """The local subscriptions of the nodes of one process, by resolved topic name."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._topics: dict[str, tuple[LocalSubscription, ...]] = {}
        self._thread = _ThreadState()
        self.delivered = 0  # messages handed off, in all (a benchmark reads it)
        self.delivered_by_topic: dict[str, int] = {}
        self.published_on_dds = 0  # handed-off messages also published on DDS
        self.errors: deque[str] = deque(maxlen=16)  # failures of publisher events

    # ------------------------------------------------------------------ registry
    def register(self, node: Any, subscription: Any, with_info: bool = False) -> LocalSubscription:
        """Register ``subscription`` of ``node`` under its resolved topic name.

        ``with_info``: its callback takes ``(msg, info)``.
        """
        local = LocalSubscription(node, subscription, subscription.msg_type, with_info)
        with self._lock:
            topic = subscription.topic_name
            self._topics[topic] = (*self._topics.get(topic, ()), local)
        return local

    def unregister(self, local: LocalSubscription) -> None:
        """Forget a subscription (destroyed with its node's cleanup or the node)."""
        local.alive = False
        with self._lock:
            for topic, subs in list(self._topics.items()):
                kept = tuple(s for s in subs if s is not local)
                if kept:
                    self._topics[topic] = kept
                else:
                    self._topics.pop(topic)

    def subscriptions(self, topic: str) -> tuple[LocalSubscription, ...]:
        """The local subscriptions of the resolved ``topic`` (a snapshot)."""
        return self._topics.get(topic, ())

    # ------------------------------------------------------------------ delivery
    @property
    def handing_off(self) -> bool:
        """True inside a callback the bus called (not the DDS executor)."""
        return self._thread.handing_off

    def enter(self) -> None:
        """A node callback starts in this thread (its node's lock about to be taken)."""
        self._thread.depth += 1

    def leave(self) -> None:
        """A node callback ended (its lock released): run the queue if it was the outermost."""
        state = self._thread
        state.depth -= 1
        if state.depth == 0:
            self.drain()

    def post(self, local: LocalSubscription, msg: Any) -> None:
        """Queue ``msg`` for ``local``; delivered at once when no callback runs here."""
        state = self._thread
        state.queue.append((local, msg))
        self.delivered += 1
        topic = local.subscription.topic_name
        self.delivered_by_topic[topic] = self.delivered_by_topic.get(topic, 0) + 1
        if state.depth == 0:
            self.drain()

    def drain(self) -> None:
        """Deliver the queued messages in order (those they publish join the queue)."""
        state = self._thread
        if state.draining:
            return
        state.draining = True
        try:
            while state.queue:
                local, msg = state.queue.popleft()
                if not local.alive:  # its node was cleaned up or destroyed meanwhile
                    continue
                state.handing_off = True
                try:
                    local.deliver(msg)
                except Exception as exc:  # an executor would have died; the graph goes on
                    local.node.get_logger().error(
                        f"intra-process delivery on {local.subscription.topic_name} failed: "
                        f"{type(exc).__name__}: {exc}"
                    )
                finally:
                    state.handing_off = False
        finally:
            state.draining = False


class IntraProcessPublisher(LifecyclePublisher):
    """A lifecycle publisher that hands messages to the bus's local subscriptions first.

    Made by :meth:`PipelineNode.output` when the node has a bus (:meth:`attach` after
    construction). Publishes on DDS too when a subscription outside the bus is matched
    (module docstring); like a ``LifecyclePublisher`` it publishes nothing while the node
    is not active. On a transient-local (latched) topic, the newest message that went to
    local subscribers only is kept and published on DDS as soon as a subscription from
    outside matches (:meth:`on_matched`): a late joiner gets the newest message, as
    DDS's history would have given it.
    """

    bus: IntraProcessBus | None = None
    _unsent: Any = None

    def attach(self, bus: IntraProcessBus) -> None:
        """Hand messages to ``bus``'s local subscriptions of this topic."""
        self.bus = bus
        self._unsent = None
        self._send_lock = threading.Lock()
        self._latched = self.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL

    def publish(self, msg: Any) -> None:
        """Hand ``msg`` to the local subscriptions, and to DDS when needed."""
        if not self.is_activated:
            return
        bus = self.bus
        local = () if bus is None else bus.subscriptions(self.topic_name)
        stamp = message_stamp(msg, self.msg_type) if local else None
        if stamp is None:  # no local subscriber, or no header to recognise copies by
            Publisher.publish(self, msg)
            return
        local = tuple(sub for sub in local if sub.takes(msg, self.msg_type))
        if not local:
            Publisher.publish(self, msg)
            return
        with self._send_lock:
            if self.get_subscription_count() > len(local):  # someone outside listens
                self._to_dds(msg, stamp, local)
            elif self._latched:
                self._unsent = (msg, stamp)
        for sub in local:
            bus.post(sub, msg)

    def _to_dds(self, msg: Any, stamp: tuple[int, int], local: tuple) -> None:
        for sub in local:
            sub.expect_copy(stamp)
        self.bus.published_on_dds += 1
        self._unsent = None
        Publisher.publish(self, msg)

    def on_matched(self, info: Any) -> None:
        """A subscription matched or left: send the kept latched message to a newcomer.

        Runs on the node's executor thread (a publisher event); never raises into it.
        """
        if self.bus is None or not self._latched or not self.is_activated:
            return
        try:
            with self._send_lock:
                if self._unsent is None:
                    return
                msg, stamp = self._unsent
                local = tuple(
                    sub
                    for sub in self.bus.subscriptions(self.topic_name)
                    if sub.takes(msg, self.msg_type)
                )
                if int(info.current_count) > len(local):
                    self._to_dds(msg, stamp, local)
        except Exception as exc:  # e.g. the publisher destroyed by a cleanup meanwhile
            self.bus.errors.append(f"{self.topic_name}: {type(exc).__name__}: {exc}")
