"""Training the patch classifier of marker shapes: data, calibration, export (tiny run)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stent_instantiation.detect import DEFAULT_MODEL_PATH, MarkerDetector
from stent_instantiation.detect.shape_classifier import ShapeClassifier, softmax
from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES
from stent_instantiation.io.file_hash import sha256_of
from stent_instantiation.train.data import CODED_GRAFTS, FrameSource
from stent_instantiation.train.shape_classifier import (
    PatchRecorder,
    ShapeTrainConfig,
    collect_patches,
    fit_temperature,
    shape_conditions,
    train_shape_classifier,
)


def test_fit_temperature_recovers_the_temperature_of_the_labels() -> None:
    rng = np.random.default_rng(3)
    z = rng.normal(scale=3.0, size=(6000, 5))
    p = softmax(z, 2.5)
    labels = np.array([rng.choice(5, p=row) for row in p])
    assert fit_temperature(z, labels) == pytest.approx(2.5, rel=0.1)


def test_shape_conditions_are_the_coded_grafts() -> None:
    c = shape_conditions()
    assert c.grafts == CODED_GRAFTS and c.quanta == (50.0, 800.0) and c.p_motion >= 0.3


def test_collected_patches_are_the_matched_markers_with_their_shapes() -> None:
    rec = PatchRecorder(16)
    det = MarkerDetector.load(fallback=False, candidates=None, shape_classifier=rec)
    source = FrameSource(shape_conditions(), contrast_noise=det.contrast_noise)
    data = collect_patches(det, source, np.random.default_rng(0), 3, log=None)
    k = len(MARKER_SHAPES)
    assert data.n_frames == 3 and len(data.label) >= 0.9 * data.n_markers
    assert data.patches.shape == (len(data.label), 3, 16, 16)
    assert len(data.frame) == len(data.piece) == len(data.label)
    assert set(range(k)) <= set(np.unique(data.label)) <= set(range(k + 1))
    # Unsplit components hold one marker or are "pair"; pieces are always one marker.
    assert not np.any(data.label[data.piece] == k)
    assert np.sum(data.label == k) <= 0.2 * len(data.label)
    # Each patch is centred on a detected marker: the probability peaks at the centre.
    centre = data.patches[:, 2, 7:10, 7:10].max(axis=(1, 2))
    assert np.mean(centre > det.detection_threshold) > 0.9
    with pytest.raises(TypeError, match="PatchRecorder"):
        collect_patches(MarkerDetector.load(fallback=False), source, np.random.default_rng(0), 1)


def test_a_tiny_training_run_exports_a_classifier_the_detector_loads(tmp_path) -> None:
    pytest.importorskip("torch")
    pytest.importorskip("onnx")
    cfg = ShapeTrainConfig(
        seed=0, train_frames=4, val_frames=2, width=4, hidden=8, epochs=1, batch=32
    )
    result = train_shape_classifier(cfg, tmp_path, log=None, command="test")
    path = tmp_path / "marker_shape_classifier.onnx"
    clf = ShapeClassifier.load(path)
    assert clf.shape_names == MARKER_SHAPES and clf.patch_px == 16
    assert clf.pair_class and clf.n_outputs == len(MARKER_SHAPES) + 1
    assert clf.network_sha256 == sha256_of(DEFAULT_MODEL_PATH)
    assert clf.temperature == pytest.approx(result["temperature"], rel=1e-5)
    assert np.asarray(result["confusion"]).sum() == result["val_patches"] > 0
    assert json.loads((tmp_path / "result.json").read_text())["config"]["seed"] == 0
    det = MarkerDetector.load(fallback=False, shape_classifier=path)
    assert det.has_shapes and det.shape_names == MARKER_SHAPES
    p = clf.probabilities(np.zeros((2, 3, 16, 16), np.float32))
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
