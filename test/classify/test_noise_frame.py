"""Noise frames (count, Clark-Evans clustering, scores) and isolated detections."""

from __future__ import annotations

import numpy as np
import pytest

from stent_instantiation.classify.isolated_detections import (
    IsolatedDetectionsConfig,
    IsolatedDetectionsError,
    isolated_detections,
    pattern_reach_px,
)
from stent_instantiation.classify.noise_frame import (
    NoiseFrameConfig,
    NoiseFrameError,
    assess_noise_frame,
    clark_evans_z,
)
from stent_instantiation.geometry.carm import PAPER_PRIMARY_ANGLES_DEG
from stent_instantiation.sim.detections import synthetic_detections
from stent_instantiation.sim.scene import SceneOptions, make_scene

SIZE = (512, 512)


def _uniform(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(-0.5, 511.5, (n, 2))


def test_clark_evans_z_is_standard_normal_for_uniform_points() -> None:
    rng = np.random.default_rng(0)
    z = np.array([clark_evans_z(_uniform(rng, 150), SIZE) for _ in range(300)])
    assert abs(z.mean()) < 0.2 and 0.8 < z.std() < 1.2
    assert clark_evans_z(np.repeat([[10.0, 10.0], [400.0, 300.0]], 5, axis=0), SIZE) < -5
    grid = np.stack(np.meshgrid(np.arange(16, 512, 32), np.arange(16, 512, 32)), -1)
    assert clark_evans_z(grid.reshape(-1, 2).astype(float), SIZE) > 5  # regular


def test_graft_frames_are_clustered_and_noise_frames_are_not(design, carm) -> None:
    rng = np.random.default_rng(1)
    scene = make_scene(design, rng, SceneOptions(deployment_preset="paper", distractors=True))
    n_markers = len(design.segments) * len(design.markers)
    for angle in PAPER_PRIMARY_ANGLES_DEG:
        det = synthetic_detections(
            scene.deployment.marker_positions,
            carm.with_angles(angle, 0.0),
            rng,
            1.0,
            scene.distractor_positions,
        )
        assert clark_evans_z(det.uv, SIZE) < -5
        with_fp = np.vstack([det.uv, _uniform(rng, 10)])  # too few to be tested
        assert not assess_noise_frame(with_fp, n_markers, SIZE).is_noise
        tested = np.vstack([det.uv, det.uv + 30.0, det.uv - 30.0])  # 3 x: tested, clustered
        verdict = assess_noise_frame(tested, n_markers, SIZE)
        assert verdict.z_all < -4 and not verdict.is_noise
    for n in (63, 120, 200):
        verdict = assess_noise_frame(_uniform(rng, n), n_markers, SIZE)
        assert verdict.is_noise and "no clustering" in verdict.reason
        assert f"{n} detections" in verdict.reason


def test_counts_decide_alone_at_both_ends() -> None:
    rng = np.random.default_rng(2)
    many = assess_noise_frame(np.repeat([[100.0, 100.0]], 201, axis=0), 25, SIZE)
    assert many.is_noise and "more than 8 x the design's 25 markers" in many.reason
    few = assess_noise_frame(_uniform(rng, 62), 25, SIZE)  # < 2.5 x 25: not tested
    assert not few.is_noise and np.isnan(few.z_all)
    assert not assess_noise_frame(
        _uniform(rng, 120), 25, SIZE, config=NoiseFrameConfig(enabled=False)
    ).is_noise


def test_a_graft_among_weak_false_positives_is_kept_by_its_scores(design, carm) -> None:
    rng = np.random.default_rng(3)
    scene = make_scene(design, rng, SceneOptions(deployment_preset="paper"))
    det = synthetic_detections(scene.deployment.marker_positions, carm, rng, 0.5)
    uv = np.vstack([det.uv, _uniform(rng, 120)])
    scores = np.concatenate([rng.uniform(0.8, 1.0, len(det.uv)), rng.uniform(0.3, 0.7, 120)])
    assert assess_noise_frame(uv, 25, SIZE).is_noise  # the markers drown in the noise
    kept = assess_noise_frame(uv, 25, SIZE, scores)
    assert not kept.is_noise and kept.z_best < -4
    # Random scores on noise do not rescue it.
    noise = _uniform(rng, 150)
    verdict = assess_noise_frame(noise, 25, SIZE, rng.random(150))
    assert verdict.is_noise and "for the 25 best-scoring" in verdict.reason


def test_noise_test_input_errors_name_the_argument() -> None:
    with pytest.raises(NoiseFrameError, match="uv_px"):
        assess_noise_frame(np.full((3, 2), np.nan), 25, SIZE)
    with pytest.raises(NoiseFrameError, match=r"scores must be an \(3,\)"):
        assess_noise_frame(np.zeros((3, 2)), 25, SIZE, np.zeros(2))
    with pytest.raises(NoiseFrameError, match="n_markers"):
        assess_noise_frame(np.zeros((3, 2)), 0, SIZE)
    with pytest.raises(NoiseFrameError, match="clustering_z must be > 0, got 0"):
        NoiseFrameConfig(clustering_z=0)
    with pytest.raises(NoiseFrameError, match="min_detections"):
        NoiseFrameConfig(min_detections=2)


def test_isolated_detections_are_the_far_false_positives(design, carm) -> None:
    reach = pattern_reach_px(design, carm)
    # The largest marker distance of a fenestrated segment (~32 mm) at 1.25 x 1.52 mm/mm.
    assert 70 < reach < 90
    rng = np.random.default_rng(4)
    scene = make_scene(design, rng, SceneOptions(deployment_preset="paper", distractors=True))
    lost = far = 0
    for angle in PAPER_PRIMARY_ANGLES_DEG:
        det = synthetic_detections(
            scene.deployment.marker_positions,
            carm.with_angles(angle, 0.0),
            rng,
            1.0,
            scene.distractor_positions,
            drop_share=0.3,
        )
        fp = _uniform(rng, 10)
        iso = isolated_detections(np.vstack([det.uv, fp]), reach)
        lost += int(iso[: len(det.uv)].sum())
        far += int(iso[len(det.uv) :].sum())
    assert lost == 0  # no marker (nor distractor on the graft) is ever isolated
    assert far > 0.6 * 10 * len(PAPER_PRIMARY_ANGLES_DEG)
    assert isolated_detections(np.zeros((0, 2)), reach).shape == (0,)
    with pytest.raises(IsolatedDetectionsError, match="reach_px must be > 0"):
        isolated_detections(np.zeros((3, 2)), 0.0)
    with pytest.raises(IsolatedDetectionsError, match="min_neighbours"):
        IsolatedDetectionsConfig(min_neighbours=0)
