"""The second-stage candidate check: features, model, detector integration, training."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from stent_instantiation.detect import MarkerDetector
from stent_instantiation.detect.candidates import (
    CANDIDATE_FEATURES,
    CandidateModel,
    candidate_features,
    load_candidate_model,
)
from stent_instantiation.train.candidates import (
    CandidateSet,
    _match,
    choose_threshold,
    fit_candidate_model,
)

F = len(CANDIDATE_FEATURES)


def _col(name: str) -> int:
    return CANDIDATE_FEATURES.index(name)


def test_features_of_a_hand_made_bar() -> None:
    """A 1 x 5 px bar of contrast 0.5 on a flat frame, probability 0.8 (max 0.9 at one end)."""
    H = W = 32
    contrast = np.zeros((H, W), np.float32)
    snr = np.zeros((H, W), np.float32)
    prob = np.zeros((H, W), np.float32)
    labels = np.zeros((H, W), np.int32)
    contrast[16, 10:15] = 0.5
    snr[16, 10:15] = 20.0
    prob[16, 10:15] = 0.8
    prob[16, 14] = 0.9
    labels[16, 10:15] = 1
    # a ring of busy texture 4-8 px around the bar's centre (12, 16)
    snr[10, 12] = 30.0
    pixels = np.flatnonzero(labels)
    f = candidate_features(contrast, snr, prob, labels, pixels, np.array([[12.0, 16.0]]))
    assert f.shape == (1, F)
    assert f[0, _col("score")] == pytest.approx((4 * 0.8 + 0.9) / 5)
    assert f[0, _col("max_prob")] == pytest.approx(0.9)
    assert f[0, _col("log_area")] == pytest.approx(np.log(6.0))
    assert f[0, _col("peak_contrast")] == pytest.approx(0.5)
    assert f[0, _col("log_integral")] == pytest.approx(np.log1p(100 * 2.5))
    assert f[0, _col("peak_snr")] == pytest.approx(20.0)
    # second moments of 5 pixels in a row: var_u = 2 + 1/12, var_v = 1/12
    assert f[0, _col("elongation")] == pytest.approx(
        0.5 * np.log((2 + 1 / 12) / (1 / 12)), rel=1e-6
    )
    assert f[0, _col("ring_snr_std")] > 0  # the one busy ring pixel
    assert f[0, _col("peak_over_ring")] == pytest.approx(
        20.0 / max(f[0, _col("ring_snr_p90")], 1.0)
    )


def test_features_of_no_candidates() -> None:
    z = np.zeros((8, 8), np.float32)
    out = candidate_features(
        z, z, z, np.zeros((8, 8), np.int32), np.zeros(0, np.int64), np.zeros((0, 2))
    )
    assert out.shape == (0, F)


def _model(threshold: float = 0.5, rng_seed: int = 0) -> CandidateModel:
    rng = np.random.default_rng(rng_seed)
    return CandidateModel(
        CANDIDATE_FEATURES,
        rng.normal(size=F),
        rng.uniform(0.5, 2.0, F),
        rng.normal(size=(F, 4)),
        rng.normal(size=4),
        rng.normal(size=4),
        0.3,
        threshold,
        {"note": "test"},
    )


def test_model_probability_is_the_written_formula_and_round_trips(tmp_path) -> None:
    m = _model()
    f = np.random.default_rng(1).normal(size=(7, F))
    z = (f - m.mean) / m.scale
    expected = 1 / (1 + np.exp(-(np.tanh(z @ m.W1 + m.b1) @ m.w2 + m.b2)))
    assert np.allclose(m.probability(f), expected, rtol=1e-12)
    m.save(tmp_path / "m.json")
    again = load_candidate_model(tmp_path / "m.json")
    assert np.allclose(again.probability(f), expected, rtol=1e-12)
    assert again.metadata == {"note": "test"} and again.threshold == m.threshold


def test_model_validation(tmp_path) -> None:
    m = _model()
    with pytest.raises(ValueError, match="feature_names"):
        replace(m, feature_names=("a",))
    with pytest.raises(ValueError, match="threshold"):
        replace(m, threshold=1.5)
    with pytest.raises(ValueError, match="features must be"):
        m.probability(np.zeros((3, F + 1)))
    bad = tmp_path / "bad.json"
    bad.write_text('{"format_version": 99}')
    with pytest.raises(ValueError, match="format_version"):
        load_candidate_model(bad)
    bad.write_text("not json")
    with pytest.raises(ValueError, match="not JSON"):
        load_candidate_model(bad)


@pytest.fixture(scope="module")
def frame():
    from stent_instantiation.geometry.carm import load_carm
    from stent_instantiation.geometry.design import load_design
    from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
    from stent_instantiation.sim.simulator import Simulator

    carm = load_carm(resolve_carm(DEFAULT_CARM))
    sim = Simulator(load_design(resolve_design("thoracic")), carm)
    rng = np.random.default_rng(11)
    return sim.render(sim.scene(rng), carm, rng)


def test_detector_check_keeps_everything_at_threshold_0_and_nothing_at_1(frame) -> None:
    plain = MarkerDetector.load(fallback=False, candidates=None)
    assert plain.detect(frame.image, frame.carm).candidate_features is None  # nothing spent
    plain.keep_candidate_features = True
    ref = plain.detect(frame.image, frame.carm)
    assert ref.candidate_features is not None and ref.candidate_features.shape == (len(ref), F)
    assert ref.marker_probability is None
    keep_all = MarkerDetector.load(fallback=False, candidates=_model(0.0))
    d = keep_all.detect(frame.image, frame.carm)
    assert np.array_equal(d.uv, ref.uv) and np.array_equal(d.mask, ref.mask)
    assert np.allclose(d.marker_probability, _model().probability(ref.candidate_features))
    assert "marker_probability" in d.to_json()["markers"][0]
    drop_all = MarkerDetector.load(fallback=False, candidates=_model(1.0))
    e = drop_all.detect(frame.image, frame.carm)
    assert len(e) == 0 and not e.mask.any()


def test_detector_check_removes_exactly_the_rejected_candidates(frame) -> None:
    det = MarkerDetector.load(fallback=False, candidates=None)
    det.keep_candidate_features = True
    ref = det.detect(frame.image, frame.carm)
    m = _model(0.5)
    p = m.probability(ref.candidate_features)
    assert 0 < (p >= 0.5).sum() < len(p)  # this model splits the candidates
    d = MarkerDetector.load(fallback=False, candidates=m).detect(frame.image, frame.carm)
    assert np.allclose(d.uv, ref.uv[p >= 0.5])
    assert np.allclose(d.candidate_features, ref.candidate_features[p >= 0.5])
    assert d.mask.sum() < ref.mask.sum() and not (d.mask & ~ref.mask).any()


def test_default_check_needs_the_model_trained_on_this_network(tmp_path, monkeypatch) -> None:
    from stent_instantiation.detect import candidates as cand
    from stent_instantiation.detect import onnx_backend

    path = tmp_path / "c.json"
    replace(_model(), metadata={"network_sha256": "0" * 64}).save(path)
    monkeypatch.setattr(onnx_backend, "CANDIDATE_MODEL_PATH", path)
    assert MarkerDetector.load(fallback=False).candidates is None  # another network's
    from stent_instantiation.io.file_hash import sha256_of
    from stent_instantiation.io.resources import DEFAULT_MODEL_PATH

    replace(_model(), metadata={"network_sha256": sha256_of(DEFAULT_MODEL_PATH)}).save(path)
    assert MarkerDetector.load(fallback=False).candidates is not None
    assert cand.CANDIDATE_MODEL_PATH.name == "marker_candidates.json"


def test_greedy_matching() -> None:
    uv = np.array([[0.0, 0.0], [0.5, 0.0], [10.0, 0.0]])
    truth = np.array([[0.4, 0.0], [30.0, 0.0]])
    assert _match(uv, truth, 2.0).tolist() == [False, True, False]
    assert _match(np.zeros((0, 2)), truth, 2.0).tolist() == []


def test_fit_separates_separable_candidates_and_threshold_keeps_recall() -> None:
    rng = np.random.default_rng(0)
    n = 600
    X = rng.normal(size=(n, F))
    y = X[:, 3] + 0.5 * X[:, 5] > 0.2
    data = CandidateSet(X, y, np.arange(n) // 10, n // 10, int(y.sum()))
    model = fit_candidate_model(data, hidden=8, l2=1e-4)
    acc = np.mean((model.probability(X) >= 0.5) == y)
    assert acc > 0.95
    t = choose_threshold(model, data, 0.01)
    kept = model.probability(X)[y] >= t
    assert kept.mean() >= 0.99
    with pytest.raises(ValueError, match="positive and negative"):
        fit_candidate_model(CandidateSet(X, np.ones(n, bool), np.zeros(n, int), 1, n))
