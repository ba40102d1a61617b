"""msg_adapters.segment_status: the one encoder/decoder of ``stent/segment_status``.

Round trips through CDR (exact floats, levels, names as diagnostic_updater writes them)
and the decoder's messages on malformed statuses.
"""

from __future__ import annotations

from dataclasses import astuple

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import deserialize_message, serialize_message

import msg_adapters as ma
from stent_instantiation.pose.status import SegmentStatus

STAMP = Time(sec=1_700_000_000, nanosec=123_456_789)


def _cdr_round_trip(msg: object) -> object:
    return deserialize_message(serialize_message(msg), type(msg))


def _stamp_equal(header, stamp: Time = STAMP) -> bool:
    return header.stamp.sec == stamp.sec and header.stamp.nanosec == stamp.nanosec


def _reports() -> list[ma.SegmentReport]:
    return [
        ma.SegmentReport(0, SegmentStatus.OK, 0, confidence=0.987654321012, radial_scale=0.93),
        ma.SegmentReport(
            1,
            SegmentStatus.AMBIGUOUS,
            1,
            confidence=1 / 3,
            reason="another assignment is almost as good (margin 2.8)",
            reprojection_rms_px=0.4142135623730951,
            n_markers=5,
            margin=2.8,
        ),
        ma.SegmentReport(2, SegmentStatus.FAILED, -1, reason="no markers matched"),
        ma.SegmentReport(3, SegmentStatus.OK, 2, jump=True, radial_scale=1.0000000000000002),
    ]


def test_segment_status_round_trips_exactly() -> None:
    reports = _reports()
    msg = ma.segment_status_msg(
        reports[::-1], STAMP, "cath1_xray", node_name="segment_pose", hardware_id="carm_a"
    )
    assert isinstance(msg, DiagnosticArray) and msg.header.frame_id == "cath1_xray"
    assert _stamp_equal(msg.header)
    st = {s.name: s for s in msg.status}
    assert set(st) == {f"segment_pose: segment {i}" for i in range(4)}
    assert {s.hardware_id for s in msg.status} == {"carm_a"}
    levels = [ma.status_level(st[f"segment_pose: segment {i}"]) for i in range(4)]
    lv = ma.DiagnosticLevel
    assert levels == [lv.OK, lv.WARN, lv.ERROR, lv.WARN]  # the last: an ok segment that jumped
    assert st["segment_pose: segment 3"].message == "ok jump"
    keys = [kv.key for kv in msg.status[0].values]
    assert keys[:4] == ["segment", "status", "confidence", "pose_index"]
    back = ma.msg_to_segment_statuses(_cdr_round_trip(msg))
    # Floats exactly (repr), NaN (not given) as NaN, ordered by segment.
    assert [r.segment for r in back] == [0, 1, 2, 3]
    np.testing.assert_equal([astuple(r) for r in back], [astuple(r) for r in reports])
    assert back[1] == reports[1]  # every float given: plain equality
    assert back[1].confidence == 1 / 3 and back[2].pose_index == -1


def test_segment_status_decoder_names_what_is_wrong() -> None:
    msg = ma.segment_status_msg(_reports(), STAMP, "", node_name="n", hardware_id="")
    bad = _cdr_round_trip(msg)
    next(kv for kv in bad.status[1].values if kv.key == "pose_index").value = "1.5"
    with pytest.raises(ma.DiagnosticsConversionError, match=r"status\[1\].*pose_index: '1.5'"):
        ma.msg_to_segment_statuses(bad)
    bad = _cdr_round_trip(msg)
    bad.status[0].values = [kv for kv in bad.status[0].values if kv.key != "segment"]
    with pytest.raises(ma.DiagnosticsConversionError, match=r"missing \['segment'\]"):
        ma.msg_to_segment_statuses(bad)
    bad = _cdr_round_trip(msg)
    next(kv for kv in bad.status[2].values if kv.key == "status").value = "broken"
    with pytest.raises(ma.DiagnosticsConversionError, match="status: 'broken'"):
        ma.msg_to_segment_statuses(bad)
    bad = _cdr_round_trip(msg)
    next(kv for kv in bad.status[3].values if kv.key == "segment").value = "1"
    with pytest.raises(ma.DiagnosticsConversionError, match=r"each of 0 \.\. 3 once"):
        ma.msg_to_segment_statuses(bad)
    # Only the required keys: the rest take the defaults.
    bare = DiagnosticStatus(name="x", level=b"\x02")
    bare.values = [
        KeyValue(key=k, value=v)
        for k, v in (("segment", "0"), ("status", "failed"), ("pose_index", "-1"))
    ]
    (r,) = ma.msg_to_segment_statuses(DiagnosticArray(status=[bare]))
    assert (r.status, r.pose_index, r.radial_scale, r.jump) == (
        SegmentStatus.FAILED,
        -1,
        1.0,
        False,
    )
    with pytest.raises(ma.DiagnosticsConversionError, match="node_name"):
        ma.segment_status_msg(_reports(), STAMP, "", node_name="", hardware_id="")
