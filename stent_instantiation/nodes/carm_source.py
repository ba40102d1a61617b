"""The C-arm geometry a node works with: a file, updated by ``fluoro/carm`` messages.

A C-arm driver (or a bag, ``record-sim``) publishes the current geometry as JSON in a
``std_msgs/String`` on ``fluoro/carm`` (relative: ``/fluoro/carm`` in the root namespace,
``/cath1/fluoro/carm`` for nodes in ``/cath1``; the C-arm file's keys, DESIGN.md), reliable and
transient-local, whenever the view changes. Nodes start from the ``carm_file`` parameter
and take each valid message as the new geometry (the view angles matter: the classifier's
head prior and the isocenter frame use them); an invalid message is reported and ignored.
"""

from __future__ import annotations

import json
from collections.abc import Callable

from std_msgs.msg import String

from msg_adapters import DiagnosticLevel
from stent_instantiation.geometry.carm import CArm, load_carm
from stent_instantiation.io.resources import resolve_carm
from stent_instantiation.nodes.pipeline_node import LATCHED_QOS, PipelineNode

#: The C-arm geometry topic (relative: it follows the node's namespace).
CARM_TOPIC = "fluoro/carm"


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
    """

    def __init__(self, node: PipelineNode, on_change: Callable[[CArm], None] | None = None):
        self._node = node
        self._on_change = on_change
        self.carm: CArm = load_carm(resolve_carm(node.param("carm_file")))
        self.updates = 0
        node.create_subscription(String, CARM_TOPIC, self._on_msg, LATCHED_QOS)

    def set_file(self, value: str) -> None:
        """Take the geometry of a C-arm file (raises on a bad file: the change is refused)."""
        self._set(load_carm(resolve_carm(value)))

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
        self.updates += 1
        self._set(carm)
