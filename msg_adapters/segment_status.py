"""The per-segment statuses of ``stent/segment_status``: one encoder, one decoder.

``segment_pose`` publishes, with each frame's ``stent/segment_poses``, one
``diagnostic_msgs/DiagnosticStatus`` per stent segment in a ``DiagnosticArray`` (same
stamp, frame id = the poses' source frame). The data travel as ``KeyValue`` fields; the
name and the message are for people and are never parsed:

- ``name``: ``"<node name>: segment <i>"`` (diagnostic_updater's ``"<node>: <task>"``);
- ``hardware_id``: the node's hardware id (its ``hardware_id`` parameter);
- ``level``: OK for ``ok``; WARN for ``ambiguous`` or ``interpolated``, and for an ``ok``
  segment that jumped; ERROR for ``failed`` (:func:`segment_level`);
- ``message``: the status word, `` jump`` appended after a jump (for people);
- ``values``, in this order: ``segment`` (int), ``status`` (``ok`` / ``ambiguous`` /
  ``failed`` / ``interpolated``), ``confidence`` (0..1), ``pose_index`` (int: the
  segment's entry in the ``PoseArray`` of the same stamp, -1 when it is not in it),
  ``reason`` (text, may be empty), ``jump`` (``True`` / ``False``),
  ``reprojection_rms_px``, ``n_markers`` (int), ``margin``, ``radial_scale`` (1 = the
  design radius).

Floats are written with ``repr`` (the shortest string that reads back to the same
float), so :func:`msg_to_segment_statuses` returns exactly what
:func:`segment_status_msg` was given. Required on reading: ``segment``, ``status`` and
``pose_index``; the others default to the :class:`SegmentReport` defaults.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from msg_adapters.diagnostics import (
    DiagnosticLevel,
    as_level,
    diagnostic_array,
    diagnostic_status,
    status_values,
)
from msg_adapters.errors import DiagnosticsConversionError
from msg_adapters.header import StampLike
from stent_instantiation.pose.status import SegmentStatus

#: KeyValue keys a segment status must carry.
REQUIRED_KEYS = ("segment", "status", "pose_index")


def segment_level(status: SegmentStatus, jump: bool = False) -> DiagnosticLevel:
    """The diagnostic level of a segment status (module docstring)."""
    if status == SegmentStatus.FAILED:
        return DiagnosticLevel.ERROR
    if status == SegmentStatus.OK and not jump:
        return DiagnosticLevel.OK
    return DiagnosticLevel.WARN


@dataclass(frozen=True)
class SegmentReport:
    """One stent segment's status in one frame (module docstring).

    Attributes:
        segment: the segment index in the design.
        status: ok / ambiguous / failed / interpolated.
        pose_index: the segment's entry in the frame's ``PoseArray``; -1: not in it.
        confidence: 0..1, how sure the classification is.
        reason: why the segment is not ``ok`` (may be empty).
        jump: the pose moved more than the jump thresholds since the previous frame.
        reprojection_rms_px: RMS reprojection error of its markers (px).
        n_markers: markers assigned to the segment.
        margin: cost margin to the next best assignment.
        radial_scale: the segment's radial compression (1 = the design radius).
        level: the diagnostic level; None: :func:`segment_level` of status and jump.
    """

    segment: int
    status: SegmentStatus
    pose_index: int
    confidence: float = math.nan
    reason: str = ""
    jump: bool = False
    reprojection_rms_px: float = math.nan
    n_markers: int = 0
    margin: float = math.nan
    radial_scale: float = 1.0
    level: DiagnosticLevel | None = None

    def __post_init__(self) -> None:
        """Fill ``level`` from the status and the jump flag when it is not given."""
        if self.level is None:
            object.__setattr__(self, "level", segment_level(self.status, self.jump))


#: The KeyValue fields, in message order, with their types.
_VALUE_FIELDS = (
    ("segment", int),
    ("status", SegmentStatus),
    ("confidence", float),
    ("pose_index", int),
    ("reason", str),
    ("jump", bool),
    ("reprojection_rms_px", float),
    ("n_markers", int),
    ("margin", float),
    ("radial_scale", float),
)
_DEFAULTS = {f.name: f.default for f in fields(SegmentReport)}


def _encode(value: object, kind: type) -> str:
    if kind is float:
        return repr(float(value))  # type: ignore[arg-type]
    if kind is bool:
        return str(bool(value))
    if kind is int:
        return str(int(value))  # type: ignore[call-overload]
    if kind is SegmentStatus:
        return SegmentStatus(value).value
    return str(value)


def segment_status_msg(
    reports: Sequence[SegmentReport],
    stamp: StampLike,
    frame_id: str,
    *,
    node_name: str,
    hardware_id: str,
) -> DiagnosticArray:
    """The ``DiagnosticArray`` of one frame's segment statuses (module docstring).

    Args:
        reports: one per segment, in any order.
        stamp: the frame's stamp (that of its image).
        frame_id: the header frame id (the poses' source frame).
        node_name: the publishing node's name (status names ``"<node>: segment <i>"``).
        hardware_id: the hardware id of every status.

    Raises:
        DiagnosticsConversionError: an item that is not a :class:`SegmentReport`, or an
            empty node name.
    """
    if not isinstance(node_name, str) or not node_name:
        raise DiagnosticsConversionError(f"node_name: expected a non-empty str, got {node_name!r}")
    statuses = []
    for k, r in enumerate(reports):
        if not isinstance(r, SegmentReport):
            raise DiagnosticsConversionError(
                f"reports[{k}]: expected SegmentReport, got {type(r).__name__}"
            )
        values = {key: _encode(getattr(r, key), kind) for key, kind in _VALUE_FIELDS}
        statuses.append(
            diagnostic_status(
                f"{node_name}: segment {r.segment}",
                hardware_id,
                r.level,
                r.status.value + (" jump" if r.jump else ""),
                values,
            )
        )
    return diagnostic_array(stamp, statuses, frame_id)


def _decode(text: str, kind: type, where: str, key: str) -> object:
    try:
        if kind is float:
            return float(text)
        if kind is int:
            return int(text)
        if kind is bool:
            if text not in ("True", "False"):
                raise ValueError(text)
            return text == "True"
        if kind is SegmentStatus:
            return SegmentStatus(text)
    except ValueError:
        raise DiagnosticsConversionError(
            f"{where}: {key}: {text!r} is not a {getattr(kind, '__name__', kind)}"
        ) from None
    return text


def segment_report(status: DiagnosticStatus, where: str = "status") -> SegmentReport:
    """The :class:`SegmentReport` of one ``DiagnosticStatus`` (its level and values).

    Raises:
        DiagnosticsConversionError: a required key missing, a value of the wrong type, a
            bad level; the message names ``where``, the key and the value.
    """
    values = status_values(status)
    missing = [k for k in REQUIRED_KEYS if k not in values]
    if missing:
        raise DiagnosticsConversionError(
            f"{where} ({status.name!r}): missing {missing} (has {sorted(values)})"
        )
    got = {
        key: _decode(values[key], kind, f"{where} ({status.name!r})", key)
        for key, kind in _VALUE_FIELDS
        if key in values
    }
    return SegmentReport(**{**_DEFAULTS, **got, "level": as_level(status.level)})


def msg_to_segment_statuses(msg: DiagnosticArray) -> list[SegmentReport]:
    """The segment statuses of a ``stent/segment_status`` message, ordered by segment.

    Raises:
        DiagnosticsConversionError: a status that does not decode
            (:func:`segment_report`), or segments that are not ``0 .. n-1`` each once.
    """
    reports = [segment_report(st, f"status[{k}]") for k, st in enumerate(msg.status)]
    reports.sort(key=lambda r: r.segment)
    got = [r.segment for r in reports]
    if got != list(range(len(reports))):
        raise DiagnosticsConversionError(
            f"segment: expected each of 0 .. {len(reports) - 1} once, got {got}"
        )
    return reports
