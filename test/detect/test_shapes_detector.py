"""The shapes network (its own shape head) in the detector: per-detection shape probabilities."""

from __future__ import annotations

import numpy as np
import pytest

from stent_instantiation.detect import (
    DEFAULT_MODEL_PATH,
    SHAPES_MODEL_PATH,
    MarkerDetector,
    component_shape_probs,
)
from stent_instantiation.errors import DetectionError
from stent_instantiation.evaluation.detection_metrics import match_markers
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES
from stent_instantiation.io.onnx_model import model_metadata
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import RenderOptions, Simulator


def test_component_shape_probs_are_mean_softmax_per_marker() -> None:
    labels = np.zeros((4, 6), np.int32)
    labels[0, 0:2] = 1
    labels[2:4, 4] = 3  # label 2 has no pixels (dropped, as extract_markers does)
    maps = np.zeros((3, 4, 6), np.float32)
    maps[0, 0, 0], maps[1, 0, 0] = 0.8, 0.2
    maps[0, 0, 1], maps[1, 0, 1] = 0.4, 0.6
    maps[2, 2:4, 4] = 1.0
    p = component_shape_probs(labels, maps, 2)
    np.testing.assert_allclose(p, [[0.6, 0.4, 0.0], [0.0, 0.0, 1.0]])
    with pytest.raises(DetectionError, match="labelled markers"):
        component_shape_probs(labels, maps, 3)
    assert component_shape_probs(np.zeros((2, 2), np.int32), maps[:, :2, :2], 0).shape == (0, 3)
    # From logits: the softmax over the shapes per pixel, then the mean per marker.
    logit = np.log(np.clip(maps, 1e-12, None)) + 3.0
    np.testing.assert_allclose(component_shape_probs(labels, logit, 2, logits=True), p, atol=1e-9)


@pytest.fixture(scope="module")
def coded_frame():
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    design = load_design(resolve_design("thoracic_coded"))
    sim = Simulator(design, carm, SceneOptions("paper"), RenderOptions(quanta_behind_patient=400))
    rng = np.random.default_rng(11)
    return design, carm, sim.render(sim.scene(rng), carm.with_angles(20.0, 0.0), rng)


def test_shipped_shapes_model_and_its_metadata() -> None:
    assert SHAPES_MODEL_PATH.is_file()
    meta = model_metadata(SHAPES_MODEL_PATH)
    assert meta["shape_names"] == list(MARKER_SHAPES)  # decoded from its JSON
    assert SHAPES_MODEL_PATH.with_suffix(".md").is_file()  # its model card


def test_shapes_model_gives_shape_probs_and_plain_gives_none(coded_frame) -> None:
    design, carm, frame = coded_frame
    shapes = MarkerDetector.load(SHAPES_MODEL_PATH, fallback=False)
    assert shapes.model_path == SHAPES_MODEL_PATH and shapes.has_shapes
    det = shapes.detect(frame.image, carm)
    k = len(MARKER_SHAPES)
    assert det.shape_names == MARKER_SHAPES
    assert det.shape_probs is not None and det.shape_probs.shape == (len(det), k)
    assert det.shape_probs.dtype == np.float64
    np.testing.assert_allclose(det.shape_probs.sum(axis=1), 1.0, atol=1e-9)
    doc = det.to_json()
    assert doc["shape_names"] == list(MARKER_SHAPES)
    assert all(set(m["shape_probs"]) == set(MARKER_SHAPES) for m in doc["markers"])
    # The true shape is favoured: most matched markers are read as their own shape.
    pi, ti, _ = match_markers(det.uv, frame.marker_uv, 1.968)
    true_shape = np.asarray(design.marker_shape_ids)[frame.marker_type[ti]]
    read = det.shape_probs[pi].argmax(axis=1)
    assert len(pi) >= 0.9 * len(frame.marker_uv)
    assert np.mean(read == true_shape) > 1.0 / k + 0.3
    plain = MarkerDetector.load(fallback=False)
    assert plain.model_path == DEFAULT_MODEL_PATH and not plain.has_shapes
    pd = plain.detect(frame.image, carm)
    assert pd.shape_probs is None and pd.shape_names == ()
    assert "shape_probs" not in pd.to_json()["markers"][0]
    assert "shape_names" not in pd.to_json()


def test_for_design_gives_coded_designs_shape_probabilities() -> None:
    from stent_instantiation.detect.shape_classifier import SHAPE_CLASSIFIER_PATH

    coded = MarkerDetector.for_design(load_design(resolve_design("iliac_coded")), fallback=False)
    plain = MarkerDetector.for_design(load_design(resolve_design("iliac")), fallback=False)
    assert coded.has_shapes and coded.shape_names == MARKER_SHAPES
    if SHAPE_CLASSIFIER_PATH.is_file():  # the plain network and the shipped classifier
        assert coded.model_path == DEFAULT_MODEL_PATH and coded.shape_classifier is not None
    else:  # without it, the shapes network
        assert coded.model_path == SHAPES_MODEL_PATH
    assert plain.model_path == DEFAULT_MODEL_PATH and not plain.has_shapes


def test_pixel_shape_logits_undo_the_pixel_shuffle() -> None:
    from stent_instantiation.detect import pixel_shape_logits

    rng = np.random.default_rng(0)
    k, h2, w2 = 3, 4, 5
    s2d = rng.normal(size=(4 * k, h2, w2)).astype(np.float32)
    full = np.zeros((k, 2 * h2, 2 * w2), np.float32)  # the pixel shuffle, written out
    for c in range(k):
        for i in range(2):
            for j in range(2):
                full[c, i::2, j::2] = s2d[4 * c + 2 * i + j]
    pixels = np.arange(2 * h2 * 2 * w2)
    got = pixel_shape_logits(s2d, pixels, 2 * w2)
    np.testing.assert_array_equal(got, full.reshape(k, -1))
