"""The C-arm geometry a node works with: a file, updated by ``fluoro/carm`` messages.

A C-arm driver (or a bag, ``record-sim``) publishes the current geometry as JSON in a
``std_msgs/String`` on ``fluoro/carm`` (relative: ``/fluoro/carm`` in the root namespace,
``/cath1/fluoro/carm`` for nodes in ``/cath1``; the C-arm file's keys, DESIGN.md), reliable and
transient-local, whenever the view changes. Nodes start from the ``carm_file`` parameter
and take each valid message as the new geometry (the view angles matter: the classifier's
head prior and the isocenter frame use them); an invalid message is reported and ignored.

Pose from TF: where ``tf2_msgs`` imports, the nodes also subscribe ``/tf_static``
(transient-local); the transform from ``isocenter_frame`` to ``source_frame`` gives the
view (angles, source-to-isocenter distance: msg_adapters.transforms), and **wins over
``fluoro/carm``** from then on (a later ``fluoro/carm`` message updates the rest of the
geometry, the pose from TF is kept). Never silently: a ``fluoro/carm`` message (or a new
``carm_file``) whose view disagrees with the pose from TF (angles beyond
``ANGLE_TOLERANCE_DEG``, SOD beyond ``SOD_TOLERANCE_MM``) is a WARN diagnostic naming
both views, once per distinct disagreement, and counted (``tf_overrides``); so is a TF
pose that replaces a different view taken from ``fluoro/carm``. Without ``tf2_msgs``
(this project's machines) the node logs once that it follows ``fluoro/carm`` only:
``fluoro/carm`` is the fallback.

Intrinsics: ``fluoro_ingest`` matches each image with the driver's ``CameraInfo`` by stamp
and publishes the intrinsics it used on ``stent/camera_info`` (same stamp as
``stent/image``). The downstream nodes keep the last few by stamp;
:meth:`CArmSource.carm_at` gives the C-arm of a frame: the current geometry (SID, SOD,
angles) with that frame's focal lengths, principal point and size (the latest received
when the frame's own has not arrived, counted as ``intrinsics_fallbacks`` and a WARN
diagnostic once until a frame's own arrives again; the configured ones before any).
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import String

from msg_adapters import DiagnosticLevel, stamp_to_seconds
from msg_adapters.camera_info import (
    Intrinsics,
    camera_info_to_intrinsics,
    carm_with_intrinsics,
)
from msg_adapters.transforms import TF_STATIC_TOPIC, tf_message_class, transform_to_carm
from stent_instantiation.geometry.carm import CArm, load_carm
from stent_instantiation.io.resources import resolve_carm
from stent_instantiation.nodes.pipeline_node import LATCHED_QOS, RELIABLE_QOS, PipelineNode

#: The C-arm geometry topic (relative: it follows the node's namespace).
CARM_TOPIC = "fluoro/carm"
#: The intrinsics ``fluoro_ingest`` used for each frame (beside ``stent/image``).
GRAPH_CAMERA_INFO_TOPIC = "stent/camera_info"
#: Intrinsics kept by stamp.
KEPT_INTRINSICS = 32
#: A ``fluoro/carm`` view further than this from the pose from TF disagrees (degrees).
ANGLE_TOLERANCE_DEG = 0.01
#: Likewise for the source-to-isocenter distance (mm).
SOD_TOLERANCE_MM = 0.1
#: ``/tf_static`` as tf2 listeners subscribe it.
TF_STATIC_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def stamp_key(stamp: Any) -> tuple[int, int]:
    """``(sec, nanosec)`` of a ``builtin_interfaces/Time``."""
    return (int(stamp.sec), int(stamp.nanosec))


def view_text(carm: CArm) -> str:
    """The view of ``carm`` as a diagnostic names it (angles, SOD)."""
    return (
        f"primary {carm.primary_angle_deg:.4g} deg, secondary {carm.secondary_angle_deg:.4g} "
        f"deg, SOD {carm.source_to_isocenter_mm:.6g} mm"
    )


def views_disagree(a: CArm, b: CArm) -> bool:
    """Whether the views of ``a`` and ``b`` differ beyond the tolerances (module docstring)."""
    return (
        abs(a.primary_angle_deg - b.primary_angle_deg) > ANGLE_TOLERANCE_DEG
        or abs(a.secondary_angle_deg - b.secondary_angle_deg) > ANGLE_TOLERANCE_DEG
        or abs(a.source_to_isocenter_mm - b.source_to_isocenter_mm) > SOD_TOLERANCE_MM
    )


def carm_from_json(text: str) -> CArm:
    """The C-arm of a ``fluoro/carm`` message (raises ``ValueError`` naming the key)."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{CARM_TOPIC}: not JSON ({exc})") from exc
    if not isinstance(doc, dict):
        raise ValueError(f"{CARM_TOPIC}: expected a JSON object, got {type(doc).__name__}")
    doc = doc.get("carm", doc)  # either the C-arm keys or {"carm": {...}, ...}
    return CArm.from_dict(doc, source=CARM_TOPIC)


class CArmSource:
    """The node's current C-arm (module docstring).

    Args:
        node: the owning node (its ``carm_file`` parameter is the start value).
        on_change: called with the new C-arm after each accepted update.
        intrinsics_topic: where the per-frame intrinsics come from (None: not followed,
            ``fluoro_ingest`` matches the driver's CameraInfo itself).
    """

    def __init__(
        self,
        node: PipelineNode,
        on_change: Callable[[CArm], None] | None = None,
        intrinsics_topic: str | None = GRAPH_CAMERA_INFO_TOPIC,
    ):
        self._node = node
        self._on_change = on_change
        self.carm: CArm = load_carm(resolve_carm(node.param("carm_file")))
        self.updates = 0
        self._intrinsics: OrderedDict[tuple[int, int], Intrinsics] = OrderedDict()
        self._latest: Intrinsics | None = None
        self._latest_key: tuple[int, int] | None = None
        self._fallback_warned = False
        self.intrinsics_fallbacks = 0
        self._cache: tuple[CArm, Intrinsics, CArm] | None = None
        self.tf_pose: Any = None  # the TransformStamped in use, None: fluoro/carm's view
        self.tf_updates = 0
        self.tf_overrides = 0
        self._override_warned: set[str] = set()
        node.subscribe(String, CARM_TOPIC, self._on_msg, LATCHED_QOS, frames=False)
        self._subscribe_tf()
        if intrinsics_topic is not None:
            node.subscribe(CameraInfo, intrinsics_topic, self._on_info, RELIABLE_QOS, frames=False)

    def _subscribe_tf(self) -> None:
        tf_message = tf_message_class()
        if tf_message is None:
            self._node.get_logger().info(
                f"tf2_msgs not available: the C-arm pose follows {CARM_TOPIC} only"
            )
            return
        try:
            self._node.subscribe(
                tf_message, TF_STATIC_TOPIC, self._on_tf, TF_STATIC_QOS, frames=False
            )
        except Exception as exc:  # a tf2_msgs without ROS type support
            self._node.get_logger().warning(f"cannot subscribe {TF_STATIC_TOPIC}: {exc}")

    def _on_tf(self, msg: Any) -> None:
        """A ``tf2_msgs/TFMessage``: take the isocenter -> source transform, if it holds one."""
        parent, child = self._node.param("isocenter_frame"), self._node.param("source_frame")
        for tf in msg.transforms:
            if tf.header.frame_id.lstrip("/") == parent and tf.child_frame_id.lstrip("/") == child:
                try:
                    carm = transform_to_carm(tf, self.carm)
                except Exception as exc:
                    self._node.warn(f"bad {TF_STATIC_TOPIC} transform ignored: {exc}")
                    return
                if self.tf_pose is None and self.updates > 0:  # the view so far: fluoro/carm's
                    self._check_override(self.carm, carm, CARM_TOPIC)
                self.tf_pose = tf
                self.tf_updates += 1
                self._set(carm)
                return

    def _check_override(self, other: CArm, from_tf: CArm, what: str) -> None:
        """WARN (once per distinct disagreement) that ``other``'s view yields to TF's."""
        if not views_disagree(other, from_tf):
            return
        self.tf_overrides += 1
        message = (
            f"{what} view ({view_text(other)}) disagrees with the pose from "
            f"{TF_STATIC_TOPIC} ({view_text(from_tf)}): using {TF_STATIC_TOPIC}"
        )
        if message not in self._override_warned:
            if len(self._override_warned) >= KEPT_INTRINSICS:  # bounded: a drifting view
                self._override_warned.clear()
            self._override_warned.add(message)
            self._node.warn(message)

    def carm_at(self, stamp: Any) -> CArm:
        """The C-arm of the frame stamped ``stamp`` (module docstring)."""
        intrinsics = self._intrinsics.get(stamp_key(stamp))
        if intrinsics is None and self._latest is not None:
            intrinsics = self._latest
            self._fell_back(stamp)
        elif intrinsics is not None:
            self._fallback_warned = False
        if intrinsics is None:
            return self.carm
        if self._cache is not None and self._cache[:2] == (self.carm, intrinsics):
            return self._cache[2]
        carm = carm_with_intrinsics(self.carm, intrinsics, GRAPH_CAMERA_INFO_TOPIC)
        self._cache = (self.carm, intrinsics, carm)
        return carm

    def _fell_back(self, stamp: Any) -> None:
        """Count a fallback to the latest intrinsics; WARN once until a frame's own arrive."""
        self.intrinsics_fallbacks += 1
        if self._fallback_warned:
            return
        self._fallback_warned = True
        sec, nanosec = self._latest_key or (0, 0)
        self._node.warn(
            f"no {GRAPH_CAMERA_INFO_TOPIC} with the frame's stamp {stamp_to_seconds(stamp):.6f}: "
            f"using the latest received (stamp {sec + nanosec * 1e-9:.6f})",
            stamp,
        )

    def _on_info(self, msg: CameraInfo) -> None:
        try:
            intrinsics = camera_info_to_intrinsics(msg)
        except Exception as exc:
            self._node.warn(f"bad {GRAPH_CAMERA_INFO_TOPIC} message ignored: {exc}")
            return
        key = stamp_key(msg.header.stamp)
        self._intrinsics[key] = intrinsics
        self._latest, self._latest_key = intrinsics, key
        while len(self._intrinsics) > KEPT_INTRINSICS:
            self._intrinsics.popitem(last=False)

    def set_file(self, value: str) -> None:
        """Take the geometry of a C-arm file (raises on a bad file: the change is refused)."""
        carm = load_carm(resolve_carm(value))
        if self.tf_pose is not None:  # the view from TF wins
            from_tf = transform_to_carm(self.tf_pose, carm)
            self._check_override(carm, from_tf, f"carm_file {value}")
            carm = from_tf
        self._set(carm)

    def _set(self, carm: CArm) -> None:
        self.carm = carm
        if self._on_change is not None:
            self._on_change(carm)

    def _on_msg(self, msg: String) -> None:
        try:
            carm = carm_from_json(msg.data)
        except Exception as exc:
            self._node.reject(
                None, f"bad {CARM_TOPIC} message ignored: {exc}", DiagnosticLevel.WARN
            )
            return
        if self.tf_pose is not None:  # the view from TF wins (module docstring)
            try:
                from_tf = transform_to_carm(self.tf_pose, carm)
            except Exception as exc:
                self._node.warn(f"{CARM_TOPIC} does not fit the pose from TF, ignored: {exc}")
                return
            self._check_override(carm, from_tf, CARM_TOPIC)
            carm = from_tf
        self.updates += 1
        self._set(carm)
