"""The confidence model (classify.calibration), the calibrated status and the
per-detection evidence (shape probabilities, scores) of classify_markers."""

from __future__ import annotations

import numpy as np
import pytest

from stent_instantiation.classify import ClassificationError, ClassifierConfig, classify_markers
from stent_instantiation.classify.calibration import (
    FEATURES,
    MODEL_KINDS,
    choose_threshold,
    fit_logistic,
    load_model,
)
from stent_instantiation.geometry.carm import PAPER_PRIMARY_ANGLES_DEG, load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES
from stent_instantiation.io.resources import config_dir
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import segments_correct, synthetic_detections
from stent_instantiation.sim.scene import SceneOptions, make_scene


def test_fit_logistic_recovers_known_weights():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(100000, 3)) * [1.0, 2.0, 0.5] + [0.0, 1.0, -1.0]
    w_true = np.array([1.5, -0.5, 2.0])
    z = x @ w_true + 0.3
    y = (rng.random(len(z)) < 1.0 / (1.0 + np.exp(-z))).astype(float)
    mean, scale, w, b = fit_logistic(x, y, l2=0.0)
    # Back to the raw features: w_raw = w / scale, b_raw = b - sum(w_raw * mean).
    w_raw = w / scale
    np.testing.assert_allclose(w_raw, w_true, rtol=0.06)
    assert b - float(w_raw @ mean) == pytest.approx(0.3, abs=0.08)
    with pytest.raises(ValueError, match="both"):
        fit_logistic(x, np.ones(len(x)))


def test_choose_threshold_allows_the_share_of_wrong_ok():
    p = np.linspace(0.5, 1.0, 3001)
    y = np.ones_like(p)
    y[[100, 1500, 2000, 2500, 2600, 2990]] = 0.0
    tau = choose_threshold(p, y, 0.001)
    ok = p >= tau
    assert 0.5 < tau < 1.0
    assert (ok & (y == 0)).sum() <= np.floor(0.001 * ok.sum())
    # One more segment below would break it: the threshold is the smallest such.
    ok2 = p >= p[p < tau].max()
    assert (ok2 & (y == 0)).sum() > np.floor(0.001 * ok2.sum())
    assert choose_threshold(p, np.ones_like(p)) == 0.5


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_shipped_models_are_fitted_for_these_features(kind):
    model = load_model(kind)
    assert model is not None, "run python -m stent_instantiation.evaluation.calibration_fit --write"
    assert model.features == FEATURES
    assert 0.5 <= model.ok_probability < 1.0
    assert "calibration_fit --seed" in model.source
    with pytest.raises(ValueError, match="kind"):
        load_model("round")


@pytest.fixture(scope="module")
def carm():
    return load_carm(config_dir() / "carm" / "flat_panel_512.yaml")


def _cases(design, carm, seed, n_dep=1, views=PAPER_PRIMARY_ANGLES_DEG):
    rng = np.random.default_rng(seed)
    for _ in range(n_dep):
        scene = make_scene(design, rng, SceneOptions(deployment_preset="paper"))
        for a in views:
            view = carm.with_angles(a, 0.0)
            det = synthetic_detections(
                scene.deployment.marker_positions,
                view,
                rng,
                0.5,
                merge_px=1.5,
                marker_shapes=design.marker_shape_ids,
            )
            yield view, det


def test_calibrated_status_follows_the_probability(carm):
    design = load_design(config_dir() / "designs" / "thoracic.yaml")
    model = load_model()
    tau = model.ok_probability
    n_ok = 0
    for view, det in _cases(design, carm, 21, views=(-60.0, 0.0, 45.0)):
        res = classify_markers(design, view, det.uv)
        assert res.features is not None and res.features.shape == (8, len(FEATURES))
        for s in res.segments:
            if s.status == SegmentStatus.FAILED:
                assert np.isnan(res.features[s.index]).all() or s.confidence == 0.0
                continue
            assert 0.0 <= s.p_right <= 1.0
            if s.status == SegmentStatus.OK:
                n_ok += 1
                assert s.p_right >= tau and s.confidence == pytest.approx(s.p_right)
            else:
                assert s.p_right < tau and s.confidence < 0.5
        # The old margin rule is still there.
        old = classify_markers(design, view, det.uv, config=ClassifierConfig(calibrated=False))
        assert all(np.isnan(s.p_right) for s in old.segments)
    assert n_ok > 0


def test_shape_probs_are_checked(carm):
    design = load_design(config_dir() / "designs" / "iliac_coded.yaml")
    view, det = next(_cases(design, carm, 3, views=(0.0,)))
    n, k = len(det.uv), len(MARKER_SHAPES)
    with pytest.raises(ClassificationError, match="shape_probs must have shape"):
        classify_markers(design, view, det.uv, shape_probs=np.ones((n, k + 1)))
    with pytest.raises(ClassificationError, match="finite"):
        classify_markers(design, view, det.uv, shape_probs=np.full((n, k), np.nan))
    bad = np.ones((n, k))
    bad[2] = 0.0
    with pytest.raises(ClassificationError, match="row 2"):
        classify_markers(design, view, det.uv, shape_probs=bad)


def _shape_probs(shape_index: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Noisy shape probabilities: 85 % on the true shape on average, the rest spread
    (a uniform row for a detection that is no stent marker)."""
    k = len(MARKER_SHAPES)
    p = rng.dirichlet(np.ones(k) * 0.5, size=len(shape_index)) * 0.3
    rows = np.flatnonzero(shape_index >= 0)
    p[rows, shape_index[rows]] += 1.7
    p[shape_index < 0] = 1.0
    return p / p.sum(1, keepdims=True)


def test_shape_evidence_names_the_types_on_the_coded_iliac_graft(carm):
    """The iliac pattern's near-coincident pairs are what limits the plain classifier;
    with shape evidence the coded variant is classified at least as well, >= 99 %."""
    plain = load_design(config_dir() / "designs" / "iliac.yaml")
    coded = load_design(config_dir() / "designs" / "iliac_coded.yaml")
    rng = np.random.default_rng(9)
    right = {"plain": [], "coded": []}
    for (view, det), (_, det_c) in zip(
        _cases(plain, carm, 31, n_dep=2), _cases(coded, carm, 31, n_dep=2), strict=True
    ):
        for key, design, d, probs in (
            ("plain", plain, det, None),
            ("coded", coded, det_c, _shape_probs(det_c.shape_index, rng)),
        ):
            res = classify_markers(design, view, d.uv, shape_probs=probs)
            ok = segments_correct(
                [s.detections for s in res.segments],
                [s.status == SegmentStatus.FAILED for s in res.segments],
                d,
            )
            right[key].extend(ok)
            for s, k in zip(res.segments, ok, strict=True):
                assert k or s.status != SegmentStatus.OK
    assert np.mean(right["coded"]) >= max(np.mean(right["plain"]), 0.99), {
        k: np.mean(v) for k, v in right.items()
    }


def test_scores_are_evidence_not_a_filter(carm):
    """A true marker with a low score is still used when the geometry needs it."""
    design = load_design(config_dir() / "designs" / "thoracic.yaml")
    view, det = next(_cases(design, carm, 5, views=(30.0,)))
    scores = np.full(len(det.uv), 0.9)
    scores[det.gt[3, 2]] = 0.2
    res = classify_markers(design, view, det.uv, scores)
    assert res.segments[3].detections[2] == det.gt[3, 2]
    with pytest.raises(ClassificationError, match="scores"):
        classify_markers(design, view, det.uv, scores[:-1])


def test_fail_probability_is_validated() -> None:
    from stent_instantiation.classify import ClassificationError, ClassifierConfig

    assert ClassifierConfig().fail_probability == 0.01
    ClassifierConfig(fail_probability=0.0)  # off
    for bad in (-0.1, 0.995, float("nan"), "0.1"):
        with pytest.raises(ClassificationError, match="fail_probability"):
            ClassifierConfig(fail_probability=bad, ok_probability=0.99)
