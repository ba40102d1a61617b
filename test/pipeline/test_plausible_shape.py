"""``plausible_shape``: the post-shape plausibility of ``solve``, callable by the graph too."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.markers_json import read_markers_file
from stent_instantiation.io.resources import resolve_carm, resolve_design
from stent_instantiation.pipeline import (
    Instantiator,
    InstantiatorConfig,
    classify_frame,
    plausible_shape,
    refine_segment_poses,
)
from stent_instantiation.pose.plausibility import PlausibilityConfig
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.shape.builder import ShapeBuilder, ShapeError

REPRO = Path(__file__).resolve().parents[1] / "data" / "fuzz" / "solve"
DESIGN = load_design(resolve_design("fenestrated"))
CARM = load_carm(resolve_carm("flat_panel_512"))
OK, FAILED = SegmentStatus.OK, SegmentStatus.FAILED
#: The graft across the view, its axis along the image rows, 800 mm from the focal spot.
R_VIEW = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
T_VIEW = np.array([0.0, 60.0, 800.0])


@pytest.fixture(scope="module")
def builder() -> ShapeBuilder:
    return ShapeBuilder(DESIGN)


def graft_poses(double: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The design's poses across the view; ``double``: segment 4 on segment 2's ray, deeper.

    The doubled pose passes every check before the shape stage (nothing tests depth
    across segments); the continuity constraints then pull segments 2 and 4 together.
    """
    centres = DESIGN.segment_centers()
    R = np.repeat(R_VIEW[None], len(centres), axis=0)
    t = centres @ R_VIEW.T + T_VIEW
    if double:
        t[4] = t[2] + 150.0 * t[2] / np.linalg.norm(t[2])
    return R, t


def test_plausible_poses_give_the_plain_shape(builder) -> None:
    R, t = graft_poses()
    n = len(R)
    result = plausible_shape(builder, CARM, R, t, np.ones(n), [OK] * n)
    plain = builder.build(R, t, [OK] * n, np.ones(n))
    assert result.failed_after_shape == ()
    assert result.statuses == (OK,) * n and result.reasons == ("",) * n
    np.testing.assert_array_equal(result.shape.centerline_mm, plain.centerline_mm)


def test_segments_moved_onto_each_other_are_failed_and_interpolated(builder) -> None:
    R, t = graft_poses(double=True)
    n = len(R)
    statuses = [OK, SegmentStatus.AMBIGUOUS, OK, FAILED, OK]
    reasons = ["", "almost as good", "", "no markers matched", ""]
    given = (list(statuses), list(reasons))
    result = plausible_shape(builder, CARM, R, t, np.ones(n), statuses, reasons)
    assert (statuses, reasons) == given  # the arguments are not changed
    assert result.failed_after_shape == (2, 4)
    assert result.statuses == (OK, SegmentStatus.AMBIGUOUS, FAILED, FAILED, FAILED)
    assert [s.status for s in result.shape.segments] == [
        OK,
        SegmentStatus.AMBIGUOUS,
        *[SegmentStatus.INTERPOLATED] * 3,
    ]
    assert result.reasons[:2] == ("", "almost as good") and result.reasons[3] == reasons[3]
    for i in (2, 4):
        assert result.reasons[i].startswith("after the shape stage: implausible pose: centre")
        assert f"from segment {6 - i}'s" in result.reasons[i]
    # Without the post-shape neighbours' check the collapsed pair would be published.
    lax = InstantiatorConfig(plausibility=PlausibilityConfig(neighbours_after_shape=False))
    assert plausible_shape(builder, CARM, R, t, np.ones(n), statuses, config=lax).statuses == (
        tuple(statuses)
    )


def test_a_frame_left_without_adjacent_segments_names_the_shape_stage(builder) -> None:
    R, t = graft_poses(double=True)
    n = len(R)
    with pytest.raises(ShapeError) as err:
        plausible_shape(builder, CARM, R, t, np.ones(n), [FAILED, FAILED, OK, OK, OK])
    message = str(err.value)
    assert message.startswith(
        "no two adjacent stent segments have a usable pose (only segment(s) 3)"
    )
    assert "(segment 2: after the shape stage: implausible pose: centre" in message
    assert "; segment 4: after the shape stage: implausible pose: centre" in message
    assert "\n" not in message
    # Too few before the shape stage: the rule's own message, nothing built.
    with pytest.raises(ShapeError, match=r"^no two adjacent .* \(only segment\(s\) 0, 2\): too li"):
        plausible_shape(builder, CARM, R, t, np.ones(n), [OK, FAILED, OK, FAILED, FAILED])
    with pytest.raises(ShapeError, match="4 statuses and 5 reasons for design 'fenestrated'"):
        plausible_shape(builder, CARM, R, t, np.ones(n), [OK] * 4, [""] * 5)


def test_the_singular_frame_is_refused_as_solve_refuses_it() -> None:
    """The refined poses of the frame ``solve`` refuses after the shape stage: same error."""
    carm = load_carm(REPRO / "carm_1150_780.yaml")
    solver = Instantiator(DESIGN, carm)
    uv, _ = read_markers_file(REPRO / "solve_singular_markers.json", DESIGN)
    with pytest.raises(ShapeError) as from_solve:
        solver.solve(uv)
    cls = classify_frame(DESIGN, carm, uv)
    refined = refine_segment_poses(DESIGN, carm, uv, cls)
    with pytest.raises(ShapeError) as from_poses:
        plausible_shape(
            solver.shape_builder,
            carm,
            refined.R,
            refined.t,
            refined.radial_scale,
            refined.statuses(cls),
            refined.reasons(cls),
        )
    assert str(from_poses.value) == str(from_solve.value)
    assert re.search(
        r"after the shape stage: implausible pose: centre \d+\.\d mm away|"
        r"P\(right\) 0\.0\d\d < 0\.01: almost surely wrong",
        str(from_solve.value),
    )
