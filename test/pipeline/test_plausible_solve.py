"""Instantiator.solve refuses what cannot be: noise frames, impossible poses (issue #19)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stent_instantiation.classify import ClassifierConfig
from stent_instantiation.classify.noise_frame import NoiseFrameError
from stent_instantiation.geometry.carm import PAPER_PRIMARY_ANGLES_DEG, load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.markers_json import read_markers_file
from stent_instantiation.io.resources import resolve_design
from stent_instantiation.pipeline import (
    Instantiator,
    InstantiatorConfig,
    _kept_detections,
    classify_frame,
    refine_segment_poses,
)
from stent_instantiation.pose.plausibility import PlausibilityConfig
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.shape.builder import ShapeError
from stent_instantiation.sim.detections import segments_correct, synthetic_detections
from stent_instantiation.sim.scene import SceneOptions, make_scene

REPRO = Path(__file__).resolve().parents[1] / "data" / "fuzz" / "solve"
DESIGNS = ("iliac", "fenestrated", "thoracic", "paper_fig3c")
POSED = (SegmentStatus.OK, SegmentStatus.AMBIGUOUS)


@pytest.fixture(scope="module")
def solvers(carm):
    return {name: Instantiator(load_design(resolve_design(name)), carm) for name in DESIGNS}


def test_labelled_cluster_is_not_a_graft_at_7_metres(solvers) -> None:
    """27 labelled centres in 5 px: three segments ``ok`` at z = 7.5 m before."""
    solver = solvers["iliac"]
    uv, known = read_markers_file(REPRO / "iliac_cluster_ok_at_7m.json", solver.design)
    assert (known >= 0).all() and np.ptp(uv, axis=0).max() < 5
    with pytest.raises(ShapeError, match="no stent segment has a usable pose") as err:
        solver.solve(uv, known=known)
    message = str(err.value)
    assert "\n" not in message and "segment 0: implausible pose: a marker at depth" in message
    assert "outside [50, 1145] mm between the focal spot and the detector" in message
    # The node's path: the refined poses carry the verdict, reason and confidence.
    cls = classify_frame(solver.design, solver.carm, uv, known=known)
    assert cls.n_ok >= 3  # what the classifier alone says, on the reprojection RMS
    refined = refine_segment_poses(solver.design, solver.carm, uv, cls)
    assert SegmentStatus.OK not in refined.statuses(cls)
    assert SegmentStatus.AMBIGUOUS not in refined.statuses(cls)
    assert all("implausible pose" in r for r in refined.reasons(cls)[:5])
    assert refined.confidences(cls) == (0.0,) * 6


def test_singular_real_background_frame_ends_in_a_documented_error() -> None:
    """164 detections on a real-anatomy background: LinAlgError "Singular matrix" before.

    The classifier explains it with segments 0 and 3 (and 1 and 4) on the same five
    detections; the shape stage puts each pair on top of each other: implausible.
    """
    design = load_design(resolve_design("fenestrated"))
    solver = Instantiator(design, load_carm(REPRO / "carm_1150_780.yaml"))
    uv, _ = read_markers_file(REPRO / "solve_singular_markers.json", design)
    # Refused by the shape stage's checks, or earlier: segments found on this frame have a
    # calibrated P(right) ~0 and are failed (ClassifierConfig.fail_probability).
    refused = r"after the shape stage: implausible pose: centre|< 0\.01: almost surely wrong"
    with pytest.raises(ShapeError, match=refused):
        solver.solve(uv)
    # Checked before the shape stage only, and without the P(right) floor, the pairs would
    # be published ambiguous.
    lax = InstantiatorConfig(
        classifier=ClassifierConfig(fail_probability=0.0),
        plausibility=PlausibilityConfig(neighbours_after_shape=False),
    )
    result = Instantiator(design, solver.carm, lax).solve(uv)
    assert [s.status for s in result.segments].count(SegmentStatus.AMBIGUOUS) == 4


def test_uniform_centres_give_no_graft(solvers) -> None:
    """56 uniform centres: "error: Singular matrix" before.

    Fewer than 2.5 x the design's 25 markers, so not a noise frame by count; the
    classifier poses two segments, 0 and 4, far apart: no two adjacent segments confirm
    each other (``PlausibilityConfig.require_adjacent_pair``). Without that rule the
    shape stage puts two segments found on the same detections on top of each other.
    """
    solver = solvers["fenestrated"]
    uv, _ = read_markers_file(REPRO / "fenestrated_singular_uniform.json", solver.design)
    with pytest.raises(
        ShapeError,
        match=r"no two adjacent stent segments .* \(only segment|< 0\.01: almost surely wrong",
    ):
        solver.solve(uv)
    lax = Instantiator(
        solver.design,
        solver.carm,
        InstantiatorConfig(plausibility=PlausibilityConfig(require_adjacent_pair=False)),
    )
    # Refused all the same: by the shape stage's neighbour check, or before it because
    # the calibrated P(right) of the segments found on noise is ~0 (failed).
    with pytest.raises(
        ShapeError,
        match=r"implausible pose: centre \d+\.\d mm away|P\(right\) 0\.0\d\d < 0\.01: almost",
    ):
        lax.solve(uv)
    noisy = np.vstack([uv, uv[:10] + [[37.0, -53.0]]])  # 66 detections: tested
    with pytest.raises(NoiseFrameError, match="detections look like noise: 66 detections"):
        solver.solve(noisy)
    # Every centre labelled: the caller vouches for them, no noise test.
    known = np.column_stack([np.arange(56) // 5 % 5, np.arange(56) % 5])[:25]
    with pytest.raises(ShapeError):
        solver.solve(uv[:25], known=known)


def test_no_pure_noise_frame_gives_a_segment(solvers) -> None:
    """100 uniform marker sets of 100-200 centres per shipped design, with/without scores."""
    rng = np.random.default_rng(19)
    for name, solver in solvers.items():
        published = noise = 0
        for k in range(100):
            n = int(rng.integers(100, 201))
            uv = rng.uniform(-0.5, 511.5, (n, 2))
            scores = rng.random(n) if k % 2 else None
            try:
                result = solver.solve(uv, scores=scores)
            except NoiseFrameError:
                noise += 1
                continue
            except ShapeError:
                continue
            published += sum(s.status in POSED for s in result.segments)
        assert published == 0, name
        assert noise >= 95, name


def _frames(design, carm, seed):
    rng = np.random.default_rng(seed)
    scene = make_scene(design, rng, SceneOptions(deployment_preset="paper", distractors=True))
    extra = scene.distractor_positions if design.name == "fenestrated" else None
    for angle in PAPER_PRIMARY_ANGLES_DEG[::3]:
        view = carm.with_angles(angle, 0.0)
        det = synthetic_detections(scene.deployment.marker_positions, view, rng, 0.5, extra)
        yield view, det, rng.uniform(-0.5, 511.5, (10, 2))


def _right(result, det) -> int:
    failed = [s.status not in POSED for s in result.segments]
    return int(
        segments_correct([s.detections for s in result.classification.segments], failed, det).sum()
    )


@pytest.mark.parametrize("name", ["iliac", "thoracic"])
def test_ten_uniform_false_positives_still_solve(solvers, carm, name) -> None:
    solver = solvers[name]
    right = right_fp = frames = 0
    for view, det, fp in _frames(solver.design, carm, 5):
        frames += 1
        solver.carm = view
        right += _right(solver.solve(det.uv), det)
        result = solver.solve(np.vstack([det.uv, fp]))  # raises if the frame is lost
        right_fp += _right(result, det)
        # The far false positives are left out of the classification, labelled -1.
        assert (result.classification.labels[len(det.uv) :, 0] == -1).sum() >= 5
    solver.carm = carm
    total = frames * len(solver.design.segments)
    assert right > 0.6 * total
    assert right_fp >= right - 0.1 * total, (right, right_fp, total)


def test_classify_frame_reindexes_what_it_leaves_out(carm) -> None:
    design = load_design(resolve_design("fenestrated"))
    view, det, _ = next(_frames(design, carm, 6))
    corners = np.array([[0.0, 0.0], [511.0, 0.0], [0.0, 511.0]])  # far from the graft
    uv = np.vstack([corners, det.uv])  # isolated ones first: every index moves
    res = classify_frame(design, view, uv)
    plain = classify_frame(design, view, det.uv)
    for a, b in zip(res.segments, plain.segments, strict=True):
        np.testing.assert_array_equal(
            a.detections, np.where(b.detections >= 0, b.detections + 3, -1)
        )
    np.testing.assert_array_equal(res.labels[3:], plain.labels)
    assert (res.labels[:3] == -1).all()
    # A labelled detection is never left out.
    known = np.full((len(uv), 2), -1)
    known[0] = (0, 0)
    config = InstantiatorConfig().isolated
    assert not _kept_detections(design, view, uv, None, config)[0]
    assert _kept_detections(design, view, uv, known, config)[0]


def test_reasons_reach_the_segment_results(solvers, carm) -> None:
    solver = solvers["thoracic"]
    view, det, _ = next(_frames(solver.design, carm, 7))
    solver.carm = view
    result = solver.solve(det.uv)
    solver.carm = carm
    for s, c in zip(result.segments, result.classification.segments, strict=True):
        assert (s.reason == "") == (s.status == SegmentStatus.OK)
        if s.status != SegmentStatus.OK:
            assert s.confidence <= 0.49 and c.reason in s.reason
    assert {"classify_and_pose", "refine_poses", "shape", "total"} <= set(result.timings_ms)
