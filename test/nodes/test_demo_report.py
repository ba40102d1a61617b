"""The demo's report says that it publishes ambiguous segments, and why (issue #15)."""

from __future__ import annotations

from stent_instantiation.nodes.tools import demo_job


def _report() -> dict:
    empty: dict = {"n": 0}
    return {
        "bag": "stream.mcap",
        "design": "fenestrated",
        "frames": 2,
        "frames_with_paths": 2,
        "wall_s": 1.0,
        "latency_ms": empty,
        "rotation_error_deg": empty,
        "mesh_distance_mm": empty,
        "target_error_mm": empty,
        "raw_displacement_mm": empty,
        "segment_statuses": {"ambiguous": 8},
        "nodes": {},
        "stages_ms": {},
    }


def test_the_demo_publishes_ambiguous_segments_and_the_report_says_why() -> None:
    args = demo_job.DEMO_PARAMETERS
    assert (
        "publish_ambiguous:=true" in args
        and args[args.index("publish_ambiguous:=true") - 1] == "-p"
    )
    md = demo_job._markdown(_report())
    assert demo_job.AMBIGUOUS_NOTE in md
    assert "publish_ambiguous: true" in md and "#15" in md
