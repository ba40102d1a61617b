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


def test_the_report_gives_the_ok_share_after_the_lock_and_the_wrong_ok_count() -> None:
    r = _report()
    r["stream_statuses"] = {
        "settle_s": 0.5,
        "statuses": 110,
        "ok": 88,
        "wrong_and_ok": 1,
        "unjudged_ok": 0,
        "ok_fraction": 0.8,
        "wrong_given_ok": 1 / 88,
    }
    md = demo_job._markdown(r)
    assert "After the first 0.5 s" in md
    assert "**88 of 110 segment statuses `ok` (80.0 %)**" in md
    assert "wrong and `ok`: 1 of 88 judged `ok` statuses (1.14 %)" in md


def test_the_demo_design_is_the_plain_graft_and_the_coded_one_builds() -> None:
    from stent_instantiation.geometry.design import load_design
    from stent_instantiation.geometry.mesh import build_mesh
    from stent_instantiation.io.resources import resolve_design
    from stent_instantiation.shape.builder import ShapeBuilder

    assert demo_job.demo_design() == demo_job.DEMO_DESIGN == "fenestrated"
    coded = load_design(resolve_design(demo_job.CODED_DEMO_DESIGN))
    assert coded.shape_coded
    # The coded stream's segmentation node gets the shipped shape classifier; plain: nothing.
    assert demo_job._shapes_model(coded) == ("-p", "shape_classifier:=default")
    assert demo_job._shapes_model(load_design(resolve_design("fenestrated"))) == ()
    ShapeBuilder(coded, build_mesh(coded, 4.0, 6.0, 4))  # the --design option works
