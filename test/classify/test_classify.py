"""Automatic marker classification (stent_instantiation.classify).

Cases are built without rendering: a design is deployed (sim.deployment), its 3D
markers projected with the C-arm, Gaussian centre noise added, the detections shuffled,
distractors added (the scene's commercial gold markers, projected), markers dropped and
detections closer than 2 px merged into their mean; the ground truth labels are kept.
Fixed seeds throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from stent_instantiation.classify import (
    Classification,
    ClassificationError,
    ClassifierConfig,
    classify_markers,
)
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import PAPER_PRIMARY_ANGLES_DEG
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import config_dir
from stent_instantiation.pose import rotation_error_rad
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.deployment import DeploymentParams, deploy
from stent_instantiation.sim.detections import (
    SyntheticDetections,
    segments_correct,
    synthetic_detections,
)
from stent_instantiation.sim.scene import SceneOptions, make_scene

GRAFTS = ("iliac", "fenestrated", "thoracic")
MERGE_PX = 2.0


@pytest.fixture(scope="module")
def designs():
    return {g: load_design(config_dir() / "designs" / f"{g}.yaml") for g in GRAFTS}


@dataclass
class Case:
    uv: np.ndarray  # (N, 2) detections, shuffled
    gt: np.ndarray  # (n, m) detection index per (segment, type), -1 absent
    merged: np.ndarray  # (N,) bool, the detection explains two or more markers
    R: np.ndarray  # (n, 3, 3) ground-truth segment poses in the camera frame
    t: np.ndarray  # (n, 3)
    detections: SyntheticDetections


def make_case(
    markers_iso: np.ndarray,
    pose_iso: tuple[np.ndarray, np.ndarray],
    view,
    rng: np.random.Generator,
    noise_px: float,
    distractors_iso: np.ndarray | None = None,
    drop_segments: tuple[int, ...] = (),
) -> Case:
    """Detections of a deployment in one view (see the module docstring)."""
    det = synthetic_detections(
        markers_iso, view, rng, noise_px, distractors_iso, drop_segments, merge_px=MERGE_PX
    )
    R_ci, t_ci = view.camera_from_isocenter()
    R, t = pose_iso
    R_c = np.einsum("ij,njk->nik", R_ci, R)
    t_c = t @ R_ci.T + t_ci
    return Case(det.uv, det.gt, det.merged, R_c, t_c, det)


def correct(res: Classification, case: Case) -> np.ndarray:
    """``(n,)`` bool: the segment's detections are exactly the ground truth's (a type of
    a merged detection may be left missing: the segment then uses 4 markers)."""
    return segments_correct(
        [s.detections for s in res.segments],
        [s.status == SegmentStatus.FAILED for s in res.segments],
        case.detections,
    )


def paper_cases(design, carm, preset, n_dep, noise_px, seed, distractors, views=None):
    rng = np.random.default_rng(seed)
    for _ in range(n_dep):
        scene = make_scene(design, rng, SceneOptions(deployment_preset=preset, distractors=True))
        dep = scene.deployment
        extra = scene.distractor_positions if distractors else None
        for a in views if views is not None else PAPER_PRIMARY_ANGLES_DEG:
            view = carm.with_angles(a, 0.0)
            yield (
                view,
                make_case(
                    dep.marker_positions, (dep.segment_R, dep.segment_t), view, rng, noise_px, extra
                ),
            )


# ------------------------------------------------------------------------- accuracy


def test_noise_free_rigid_is_all_correct(designs, carm) -> None:
    for g, design in designs.items():
        for view, case in paper_cases(design, carm, "rigid", 2, 0.0, 11, g == "fenestrated"):
            res = classify_markers(design, view, case.uv)
            ok = correct(res, case)
            assert ok.all(), (g, view.primary_angle_deg, np.flatnonzero(~ok))


def _paper_run(designs, carm):
    rows = []
    for g, design in designs.items():
        seed = 100 + GRAFTS.index(g)
        for view, case in paper_cases(design, carm, "paper", 3, 0.5, seed, g == "fenestrated"):
            res = classify_markers(design, view, case.uv)
            ok = correct(res, case)
            for s, k in zip(res.segments, ok, strict=True):
                rows.append((g, bool(k), s.status, s, case))
    return rows


@pytest.fixture(scope="module")
def paper_rows(designs, carm):
    return _paper_run(designs, carm)


def test_paper_conditions_every_wrong_segment_is_flagged(paper_rows) -> None:
    """Paper conditions (preset "paper", 0.5 px, distractors on the fenestrated graft,
    the 13 views, 3 deployments per graft): no wrong segment is ``ok``."""
    silent = [(g, s.index) for g, ok, st, s, _ in paper_rows if not ok and st == SegmentStatus.OK]
    assert not silent, silent


def test_paper_conditions_accuracy_floor(paper_rows) -> None:
    """Regression floor of the share of correctly classified segments per graft (the
    measured values are in docs/classification.md)."""
    floors = {"iliac": 0.95, "fenestrated": 0.85, "thoracic": 0.95}
    for g, floor in floors.items():
        ok = np.array([k for gg, k, *_ in paper_rows if gg == g])
        assert ok.mean() >= floor, (g, ok.mean())


def test_paper_conditions_accuracy_target(paper_rows) -> None:
    """The issue's 98 % per graft under the calibrated drift, where it is met: the iliac
    and thoracic grafts (the geometric oracle allows ~99-100 % there,
    docs/classification.md). The fenestrated graft's commercial distractors keep it below
    (measured 88 %; its floor is the regression floor above)."""
    for g in ("iliac", "thoracic"):
        ok = np.array([k for gg, k, *_ in paper_rows if gg == g])
        assert ok.mean() >= 0.98, (g, ok.mean())


def test_paper_conditions_calibrated_status(paper_rows) -> None:
    """``ok`` means right (no wrong ``ok`` above) and is not rare: a regression floor of
    the share of right segments reported ``ok`` per graft (measured 68 / 65 / 84 %;
    the issue's 90 % is not reached, docs/classification.md)."""
    floors = {"iliac": 0.6, "fenestrated": 0.55, "thoracic": 0.75}
    for g, floor in floors.items():
        rows = [(k, st) for gg, k, st, *_ in paper_rows if gg == g]
        right_ok = sum(k and st == SegmentStatus.OK for k, st in rows)
        assert right_ok / max(sum(k for k, _ in rows), 1) >= floor, g


def test_ok_segments_have_accurate_poses(paper_rows) -> None:
    """An ``ok`` segment's pose is close to the ground truth (its markers drift, so only
    to within a few degrees)."""
    errs = []
    for _, ok, st, s, case in paper_rows:
        if st == SegmentStatus.OK:
            assert ok
            errs.append(np.degrees(rotation_error_rad(s.R, case.R[s.index])))
            assert np.isfinite(s.t).all() and s.t[2] > 0
            assert 0.0 < s.confidence <= 1.0
    assert errs and np.median(errs) < 10.0


def test_statuses_and_confidences_are_consistent(paper_rows) -> None:
    for _, _, st, s, _ in paper_rows:
        assert 0.0 <= s.confidence <= 1.0
        if st == SegmentStatus.FAILED:
            assert s.confidence == 0.0 and np.isnan(s.R).all() and np.isnan(s.t).all()
        else:
            assert s.n_markers >= 4 and np.isfinite(s.reprojection_rms_px)
        if st == SegmentStatus.AMBIGUOUS:
            assert s.reason and s.confidence < 0.5


def test_labels_agree_with_segments(designs, carm) -> None:
    design = designs["fenestrated"]
    view, case = next(paper_cases(design, carm, "paper", 1, 0.5, 5, True, views=[30.0]))
    res = classify_markers(design, view, case.uv)
    assert res.labels.shape == (len(case.uv), 2)
    for s in res.segments:
        if s.status == SegmentStatus.FAILED:
            continue
        for d in s.detections:
            if d >= 0:
                assert res.labels[d, 0] == s.index
                assert s.detections[res.labels[d, 1]] == d
    n_labelled = int((res.labels[:, 0] >= 0).sum())
    assert n_labelled <= len(case.uv)


# ------------------------------------------------------------------------- hard cases


def test_missing_marker_and_merged_detections(designs, carm) -> None:
    """One marker dropped in a segment: that segment is solved with 4 markers (or
    flagged); merged detections explain two markers or leave one missing."""
    design = designs["thoracic"]
    rng = np.random.default_rng(3)
    dep = deploy(design, DeploymentParams.random(rng, "mild"), rng)
    n_checked = 0
    for a in (-60.0, 0.0, 45.0):
        view = carm.with_angles(a, 0.0)
        case = make_case(
            dep.marker_positions, (dep.segment_R, dep.segment_t), view, rng, 0.5, None, (3,)
        )
        res = classify_markers(design, view, case.uv)
        ok = correct(res, case)
        for s, k in zip(res.segments, ok, strict=True):
            assert k or s.status != SegmentStatus.OK
        s3 = res.segments[3]
        if ok[3]:
            assert s3.n_markers == 4 and (s3.detections == -1).sum() == 1
            n_checked += 1
    assert n_checked >= 2


def test_distractors_are_left_unlabelled(designs, carm) -> None:
    design = designs["fenestrated"]
    for view, case in paper_cases(design, carm, "mild", 1, 0.3, 21, True, views=[-30.0, 15.0]):
        res = classify_markers(design, view, case.uv)
        is_marker = np.zeros(len(case.uv), bool)
        is_marker[case.gt[case.gt >= 0]] = True
        ok = correct(res, case)
        for s, k in zip(res.segments, ok, strict=True):
            if k:
                assert is_marker[s.detections[s.detections >= 0]].all()


# ------------------------------------------------------------------------- warm start


def test_warm_start_gives_the_same_answer(designs, carm) -> None:
    # (Its speed-up is measured by bench/classify.py, not here: tests do not time.)
    design = designs["fenestrated"]
    agree, total = 0, 0
    for view, case in paper_cases(design, carm, "paper", 1, 0.5, 31, True):
        first = classify_markers(design, view, case.uv)
        # The next frame: the same markers, new centre noise.
        uv2 = case.uv + np.random.default_rng(7).normal(0.0, 0.2, case.uv.shape)
        cold = classify_markers(design, view, uv2)
        warm = classify_markers(design, view, uv2, previous=first)
        assert warm.warm_started
        case2 = Case(uv2, case.gt, case.merged, case.R, case.t, case.detections)
        ok = correct(warm, case2)
        for s, k in zip(warm.segments, ok, strict=True):
            assert k or s.status != SegmentStatus.OK
        for a, b in zip(cold.segments, warm.segments, strict=True):
            if a.status == SegmentStatus.OK:
                total += 1
                agree += bool(np.array_equal(a.detections, b.detections))
    assert agree >= 0.9 * total


def test_warm_start_falls_back_to_cold(designs, carm) -> None:
    design = designs["thoracic"]
    view, case = next(paper_cases(design, carm, "mild", 1, 0.3, 41, False, views=[0.0]))
    stale = classify_markers(design, view, case.uv + [60.0, 0.0])  # far off
    res = classify_markers(design, view, case.uv, previous=stale)
    assert correct(res, case).mean() >= 0.75


# ------------------------------------------------------------------------- known labels


def _known_from_gt(case: Case) -> np.ndarray:
    known = np.full((len(case.uv), 2), -1, dtype=np.int64)
    for i, row in enumerate(case.gt):
        for k, d in enumerate(row):
            if d >= 0 and not case.merged[d]:
                known[d] = (i, k)
    return known


def test_all_known_labels_just_solve_poses(designs, carm) -> None:
    design = designs["fenestrated"]
    view, case = next(paper_cases(design, carm, "paper", 1, 0.5, 51, False, views=[45.0]))
    known = _known_from_gt(case)
    sel = known[:, 0] >= 0
    res = classify_markers(design, view, case.uv[sel], known=known[sel])
    for s in res.segments:
        assert s.status in (SegmentStatus.OK, SegmentStatus.AMBIGUOUS)
        assert np.degrees(rotation_error_rad(s.R, case.R[s.index])) < 15.0
        np.testing.assert_array_equal(res.labels[s.detections[s.detections >= 0], 0], s.index)


def test_partial_known_labels_are_respected(designs, carm) -> None:
    design = designs["fenestrated"]
    view, case = next(paper_cases(design, carm, "paper", 1, 0.5, 61, True, views=[-15.0]))
    known = _known_from_gt(case)
    hide = np.random.default_rng(2).random(len(known)) < 0.6
    known[hide] = -1
    res = classify_markers(design, view, case.uv, known=known)
    for d in np.flatnonzero(known[:, 0] >= 0):
        i, k = known[d]
        s = res.segments[i]
        if s.status != SegmentStatus.FAILED:
            assert s.detections[k] == d


# ------------------------------------------------------------------------- edge cases


def test_fewer_than_four_detections_fail_every_segment(designs, carm) -> None:
    design = designs["iliac"]
    for n in (0, 1, 3):
        res = classify_markers(design, carm, np.zeros((n, 2)) + 200.0)
        assert all(s.status == SegmentStatus.FAILED for s in res.segments)
        assert len(res.segments) == len(design.segments)
        assert res.labels.shape == (n, 2)


@pytest.mark.parametrize(
    ("uv", "kwargs", "match"),
    [
        (np.zeros((5, 3)), {}, "shape"),
        (np.zeros(10), {}, "shape"),
        (np.array([[1.0, np.nan]] * 5), {}, "non-finite"),
        ([["a", "b"]] * 5, {}, "uv_px"),
        (np.zeros((5, 2)), {"scores": np.zeros(4)}, "scores"),
        (np.zeros((5, 2)), {"scores": np.array([np.inf] * 5)}, "scores"),
        (np.zeros((5, 2)), {"known": np.zeros((5, 3), int)}, "known"),
        (np.zeros((5, 2)), {"known": np.array([[99, 0]] + [[-1, -1]] * 4)}, "segment"),
        (np.zeros((5, 2)), {"known": np.array([[0, 1]] * 2 + [[-1, -1]] * 3)}, "more than one"),
        (np.zeros((5, 2)), {"config": "fast"}, "ClassifierConfig"),
        (np.zeros((5, 2)), {"previous": "last frame"}, "previous"),
    ],
)
def test_bad_input_raises(designs, carm, uv, kwargs, match) -> None:
    with pytest.raises(ClassificationError, match=match) as info:
        classify_markers(designs["iliac"], carm, uv, **kwargs)
    assert isinstance(info.value, StentInstantiationError)
    assert isinstance(info.value, ValueError)


def test_bad_config_raises() -> None:
    with pytest.raises(ClassificationError, match="gate_px"):
        ClassifierConfig(gate_px=0.0)
    with pytest.raises(ClassificationError, match="pose_solver"):
        ClassifierConfig(pose_solver="opencv")
    with pytest.raises(ClassificationError, match="beam_width"):
        ClassifierConfig(beam_width=0)
    with pytest.raises(ClassificationError, match="enum_nearest"):
        ClassifierConfig(enum_nearest=0)
    with pytest.raises(ClassificationError, match="enum_keep"):
        ClassifierConfig(enum_keep=0)
    with pytest.raises(ClassificationError, match="shift_agree_fraction"):
        ClassifierConfig(shift_agree_fraction=0.0)
    with pytest.raises(ClassificationError, match="similarity_max_rotation_rad"):
        ClassifierConfig(similarity_max_rotation_rad=float("nan"))
    with pytest.raises(ClassificationError, match="similarity_min_scale"):
        ClassifierConfig(similarity_min_scale=1.3)


def test_matching_gates_are_config_fields() -> None:
    """The matching gates that were literals in the code: their defaults are the old
    values (results unchanged), and they are used (a tighter gate changes the matches)."""
    cfg = ClassifierConfig()
    assert cfg.shift_agree_fraction == 0.4
    assert cfg.similarity_nearest_ratio**2 == 4.0  # the old squared-distance ratio
    assert (cfg.similarity_min_scale, cfg.similarity_max_scale) == (0.8, 1.25)
    assert cfg.similarity_max_rotation_rad == 0.5


def test_matching_gates_reach_the_matcher(designs, carm) -> None:
    """A segment predicted 15 px off (beyond ``gate_px``, within ``shift_gate_px``) is
    matched thanks to the common-shift step; with ``shift_agree_fraction`` too small
    for any two markers to agree, and no similarity allowed, it is not."""
    from stent_instantiation.classify.frame import _Frame
    from stent_instantiation.classify.matching import _match
    from stent_instantiation.classify.pattern import _model

    design = designs["fenestrated"]
    view, case = next(paper_cases(design, carm, "rigid", 1, 0.0, 95, False, views=[0.0]))
    cfg = ClassifierConfig()
    frame = _Frame(_model(design), view, case.uv, cfg, None)
    i = 0
    R, t = case.R[i : i + 1], case.t[i : i + 1].copy()
    t[0, 1] += 15.0 * t[0, 2] / frame.fx  # the segment's image moves 15 px along v
    seg = np.array([i])
    found = _match(frame.model, frame.q, frame.fx, seg, R, t, None, cfg)
    np.testing.assert_array_equal(found.det[0], case.gt[i])
    off = ClassifierConfig(shift_agree_fraction=1e-6, similarity_max_rotation_rad=1e-12)
    lost = _match(frame.model, frame.q, frame.fx, seg, R, t, None, off)
    assert not np.isfinite(lost.cost[0])


def test_ok_segments_sit_in_runs_of_three_ok(designs, carm) -> None:
    """The neighbour rule of the margin statuses (``calibrated=False``): a segment is
    ``ok`` exactly when, judged on its own (margin, RMS), it and the other segments of
    the window of three centred on it (moved inward at the graft's ends) would be
    ``ok``; the assignments are not changed by it."""
    design = designs["thoracic"]
    n = len(design.segments)
    on = ClassifierConfig(calibrated=False)
    off = ClassifierConfig(calibrated=False, ok_needs_neighbours=False)
    isolated = 0
    for view, case in paper_cases(design, carm, "paper", 1, 0.5, 91, False):
        res = classify_markers(design, view, case.uv, config=on)
        raw = classify_markers(design, view, case.uv, config=off)
        ok = np.array([s.status == SegmentStatus.OK for s in res.segments])
        ok_raw = np.array([s.status == SegmentStatus.OK for s in raw.segments])
        for i in range(n):
            lo = min(max(i - 1, 0), n - 3)
            assert ok[i] == (ok_raw[i] and ok_raw[lo : lo + 3].all()), (view.primary_angle_deg, i)
            isolated += ok_raw[i] and not ok[i]
        for a, b in zip(res.segments, raw.segments, strict=True):
            np.testing.assert_array_equal(a.detections, b.detections)
            if a.status != b.status:
                assert a.status == SegmentStatus.AMBIGUOUS and a.confidence < 0.5
    assert isolated > 0


def test_exhaustive_search_does_not_lose_right_segments(designs, carm) -> None:
    """The exhaustive local search only adds candidates to the chain DP: over one
    set-up with distractors, it gets at least as many segments right as without it."""
    design = designs["fenestrated"]
    no_enum = ClassifierConfig(enum_passes=0)
    right_with, right_without = 0, 0
    for view, case in paper_cases(design, carm, "paper", 1, 0.5, 93, True):
        right_with += int(correct(classify_markers(design, view, case.uv), case).sum())
        res = classify_markers(design, view, case.uv, config=no_enum)
        right_without += int(correct(res, case).sum())
    assert right_with >= right_without


def test_gauss_newton_poses_match_rpnp(designs, carm) -> None:
    """Both pose solvers reach the same minimum of the reprojection error."""
    design = designs["thoracic"]
    view, case = next(paper_cases(design, carm, "paper", 1, 0.5, 71, False, views=[30.0]))
    a = classify_markers(design, view, case.uv, config=ClassifierConfig(pose_solver="rpnp"))
    b = classify_markers(design, view, case.uv, config=ClassifierConfig(pose_solver="gauss_newton"))
    for sa, sb in zip(a.segments, b.segments, strict=True):
        if sa.status != SegmentStatus.FAILED and sb.status != SegmentStatus.FAILED:
            np.testing.assert_array_equal(sa.detections, sb.detections)
            assert np.degrees(rotation_error_rad(sa.R, sb.R)) < 0.5
            assert abs(sa.reprojection_rms_px - sb.reprojection_rms_px) < 0.05


def test_timings_are_reported(designs, carm) -> None:
    design = designs["iliac"]
    view, case = next(paper_cases(design, carm, "paper", 1, 0.5, 81, False, views=[0.0]))
    res = classify_markers(design, view, case.uv)
    for key in ("seeds", "growth", "verify", "pose", "total"):
        assert res.timings_ms[key] >= 0.0


def test_weak_perspective_fit_never_raises_on_degenerate_hypotheses() -> None:
    """Issue #19: a hypothesis of the 164-detection repro frame raised LinAlgError.

    Two assigned markers (the others' table columns are those of another pattern) give a
    degenerate affine camera; its Gauss-Newton system was exactly singular.
    """
    from stent_instantiation.classify.weak_perspective import _wp_fit

    far = [-239.26475349430206, -219.05479202870873]
    q = np.array(
        [
            [-170.47209643490106, -58.72615201795034],
            far,
            far,
            [-167.8504408367018, -59.39313460239387],
            far,
        ]
    )
    mask = np.array([True, False, False, True, False])
    W = np.array(
        [
            [
                0.027542564418569768,
                0.0,
                -0.05186498605856003,
                0.012949111434575658,
                0.01137331020541457,
            ],
            [0.12758822109126464, 0.0, -0.11161296790788641, 0.1371733730012915, -0.15314862618467],
            [
                0.15448515603549365,
                0.0,
                -0.2437634036069816,
                0.30091820749260073,
                -0.21163995992111315,
            ],
            [
                0.5318403226214345,
                0.0,
                0.045644795401899335,
                0.4783313934354349,
                -0.055816511458768946,
            ],
        ]
    )
    P = np.array(
        [
            [10.364428106511149, 8.696787801536939, -6.0],
            [-6.952999999999998, 12.042949265026405, 5.0],
            [-13.700800000000001, 1.6778640865758057e-15, -1.0],
            [-8.982571172803576, -10.705011465921844, 7.0],
            [10.574017866148498, -8.87265449154718, 2.0],
        ]
    )
    fx = 1474.3589743589744
    fit = _wp_fit(q[None], mask[None], W[None], P[None], fx)
    assert not fit.ok[0]  # every caller discards it
    # A well-posed fit in the same batch gets what it gets alone.
    rng = np.random.default_rng(3)
    q2 = np.stack([q, q + rng.normal(0, 5, q.shape)])
    full = np.ones(5, bool)
    W2 = np.stack([W, np.linalg.pinv(np.column_stack([P, np.ones(5)]))])
    both = _wp_fit(q2, np.stack([mask, full]), W2, np.stack([P, P]), fx)
    alone = _wp_fit(q2[1:], full[None], W2[1:], P[None], fx)
    np.testing.assert_array_equal(both.R[1], alone.R[0])
    np.testing.assert_array_equal(both.scale[1], alone.scale[0])
    assert both.ok[1]


def test_singular_normal_equations_take_no_step() -> None:
    from stent_instantiation.classify.weak_perspective import _solve_steps

    H = np.stack([np.eye(4) * 2.0, np.zeros((4, 4)), np.diag([1.0, 1.0, 1.0, 0.0])])
    g = np.ones((3, 4))
    delta = _solve_steps(H, g, None)  # LAPACK finds the singular pivots: one by one
    np.testing.assert_array_equal(delta, [[-0.5] * 4, [0.0] * 4, [0.0] * 4])
    delta = _solve_steps(H, g, np.array([True, False, False]))
    np.testing.assert_array_equal(delta, [[-0.5] * 4, [0.0] * 4, [0.0] * 4])


def test_the_singular_repro_frame_classifies(carm) -> None:
    """The 164-detection real-background frame of issue #19 (LinAlgError before)."""
    from pathlib import Path

    from stent_instantiation.geometry.carm import load_carm
    from stent_instantiation.io.markers_json import read_markers_file

    data = Path(__file__).resolve().parents[1] / "data" / "fuzz" / "solve"
    design = load_design(config_dir() / "designs" / "fenestrated.yaml")
    uv, _ = read_markers_file(data / "solve_singular_markers.json", design)
    res = classify_markers(design, load_carm(data / "carm_1150_780.yaml"), uv)
    assert len(res.segments) == 5 and res.labels.shape == (164, 2)
