"""The patch classifier of marker shapes: patches, calibration, the detector's use of it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stent_instantiation.detect import DEFAULT_MODEL_PATH, SHAPES_MODEL_PATH, MarkerDetector
from stent_instantiation.detect.shape_classifier import (
    PATCH_CHANNELS,
    SHAPE_CLASSIFIER_PATH,
    ShapeClassifier,
    shape_patches,
    softmax,
)
from stent_instantiation.errors import DetectionError
from stent_instantiation.evaluation.detection_metrics import match_markers
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import RenderOptions, Simulator


def test_patches_are_cut_around_the_rounded_centre_with_edges_repeated() -> None:
    h, w, p = 12, 10, 4
    image = np.arange(h * w, dtype=np.float32).reshape(h, w)
    background = np.full((h, w), 5.0, np.float32)
    contrast = -image
    prob = image / 1000.0
    uv = np.array([[3.4, 6.6], [0.2, 0.0], [9.0, 11.0]])  # (col, row)
    out = shape_patches(image, background, contrast, prob, uv, p)
    assert out.shape == (3, len(PATCH_CHANNELS), p, p) and out.dtype == np.float32
    # Centre (col 3, row 7) at patch pixel (2, 2): rows 5..8, cols 1..4.
    np.testing.assert_array_equal(out[0, 0], image[5:9, 1:5] - 5.0)
    np.testing.assert_array_equal(out[0, 1], contrast[5:9, 1:5])
    np.testing.assert_allclose(out[0, 2], prob[5:9, 1:5])
    # Corner (0, 0): rows and columns -2, -1 repeat row / column 0.
    rows = np.clip(np.arange(-2, 2), 0, h - 1)
    cols = np.clip(np.arange(-2, 2), 0, w - 1)
    np.testing.assert_array_equal(out[1, 0], image[np.ix_(rows, cols)] - 5.0)
    rows = np.clip(np.arange(9, 13), 0, h - 1)
    cols = np.clip(np.arange(7, 11), 0, w - 1)
    np.testing.assert_array_equal(out[2, 1], contrast[np.ix_(rows, cols)])
    assert shape_patches(image, background, contrast, prob, np.zeros((0, 2)), p).shape == (
        0,
        3,
        p,
        p,
    )
    with pytest.raises(DetectionError, match="contrast"):
        shape_patches(image, background, contrast[:5], prob, uv, p)


def test_softmax_with_temperature() -> None:
    z = np.array([[0.0, np.log(3.0)], [1000.0, 1000.0]])
    np.testing.assert_allclose(softmax(z), [[0.25, 0.75], [0.5, 0.5]])
    np.testing.assert_allclose(softmax(z * 2.0, 2.0), softmax(z))


class _FakeSession:
    def __init__(self, meta: dict[str, str], logits: np.ndarray | None = None) -> None:
        self._meta = meta
        self._logits = logits
        self.calls = 0

    def get_modelmeta(self):
        class _M:
            custom_metadata_map = self._meta

        return _M()

    def run(self, names, feeds):
        self.calls += 1
        n = feeds["patches"].shape[0]
        return [np.tile(self._logits, (n, 1)).astype(np.float32)]

    def get_inputs(self):
        p = (
            int(self._meta.get("patch_px", "16"))
            if self._meta.get("patch_px", "").isdigit()
            else 16
        )
        return [_IO("patches", ["n", 3, p, p])]

    def get_outputs(self):
        if self._logits is not None:
            width = len(self._logits)
        else:
            width = len(MARKER_SHAPES) + (self._meta.get("pair_class") == "true")
        return [_IO("logits", ["n", width])]


class _IO:
    def __init__(self, name, shape):
        self.name, self.shape = name, shape


def _meta(**over: str) -> dict[str, str]:
    meta = {
        "shape_names": json.dumps(list(MARKER_SHAPES)),
        "patch_px": "16",
        "temperature": "2.0",
        "patch_channels": json.dumps(list(PATCH_CHANNELS)),
        "network_sha256": "",
    }
    meta.update(over)
    return meta


def test_classifier_reads_its_settings_and_applies_the_temperature() -> None:
    logits = np.log(np.array([1.0, 2.0, 4.0, 8.0, 16.0]))
    c = ShapeClassifier.from_session(_FakeSession(_meta(), logits))
    assert c.shape_names == MARKER_SHAPES and c.patch_px == 16 and c.temperature == 2.0
    p = c.probabilities(np.zeros((3, 3, 16, 16), np.float32))
    want = np.sqrt([1.0, 2.0, 4.0, 8.0, 16.0])
    np.testing.assert_allclose(p, np.tile(want / want.sum(), (3, 1)))
    assert c.probabilities(np.zeros((0, 3, 16, 16))).shape == (0, 5)
    with pytest.raises(DetectionError, match=r"\(n, 3, 16, 16\)"):
        c.probabilities(np.zeros((2, 3, 8, 8)))


def test_pair_class_counts_components_and_is_left_out_of_the_shapes() -> None:
    # Six logits: five shapes and "pair"; the fake session gives every patch the same.
    single = np.log(np.array([4.0, 1.0, 1.0, 1.0, 1.0, 2.0]))  # P(pair) = 0.2
    c = ShapeClassifier.from_session(
        _FakeSession(_meta(pair_class="true", temperature="1"), single)
    )
    assert c.pair_class and c.n_outputs == 6 and c.n_shapes == 5
    p = c.probabilities(np.zeros((2, 3, 16, 16), np.float32))
    np.testing.assert_allclose(p, np.tile([0.5, 0.125, 0.125, 0.125, 0.125], (2, 1)))
    maps = [np.zeros((20, 20), np.float32)] * 4
    uv = np.array([[5.0, 5.0], [12.0, 12.0]])
    # A single marker: one, whatever the rules said; a pair: at least two.
    np.testing.assert_array_equal(c.component_counts(*maps, uv, np.array([2, 1])), [1, 1])
    paired = np.log(np.array([1.0, 1.0, 1.0, 1.0, 1.0, 20.0]))
    c2 = ShapeClassifier.from_session(
        _FakeSession(_meta(pair_class="true", temperature="1"), paired)
    )
    np.testing.assert_array_equal(c2.component_counts(*maps, uv, np.array([1, 3])), [2, 3])
    # Without the class, the rules' counts stand.
    c3 = ShapeClassifier.from_session(_FakeSession(_meta(), single[:5]))
    np.testing.assert_array_equal(c3.component_counts(*maps, uv, np.array([2, 1])), [2, 1])
    with pytest.raises(DetectionError, match="pair_class"):
        ShapeClassifier.from_session(_FakeSession(_meta(pair_class="yes")))
    # A model whose output does not have the metadata's width is refused when loaded.
    with pytest.raises(DetectionError, match="'logits' of shape"):
        ShapeClassifier.from_session(_FakeSession(_meta(pair_class="true"), single[:5]))


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"shape_names": "bar"}, "shape_names"),
        ({"patch_px": "x"}, "patch_px"),
        ({"temperature": "0"}, "temperature"),
        ({"patch_channels": json.dumps(["image"])}, "patch_channels"),
        ({"patch_channels": "not json"}, "patch_channels"),
        ({"patch_channels": "5"}, "patch_channels"),
        ({"shape_names": json.dumps(["a", "a"])}, "distinct"),
        ({"pair_threshold_rule": "1.5"}, "pair_threshold_rule"),
    ],
)
def test_classifier_refuses_bad_metadata(over: dict[str, str], match: str) -> None:
    with pytest.raises(DetectionError, match=match):
        ShapeClassifier.from_session(_FakeSession(_meta(**over)))
    meta = _meta()
    del meta["temperature"]
    with pytest.raises(DetectionError, match="temperature is missing"):
        ShapeClassifier.from_session(_FakeSession(meta))


class _Recorder:
    """A classifier stand-in: records what the detector hands it."""

    shape_names = ("a", "b")
    network_sha256 = ""

    def classify(self, image, background, contrast, probability, uv):
        self.args = (image, background, contrast, probability, np.array(uv))
        out = np.zeros((len(uv), 2))
        out[:, 0] = 1.0
        return out


@pytest.fixture(scope="module")
def coded_frame():
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    design = load_design(resolve_design("fenestrated_coded"))
    sim = Simulator(design, carm, SceneOptions("paper"), RenderOptions(quanta_behind_patient=400))
    rng = np.random.default_rng(5)
    return design, carm, sim.render(sim.scene(rng), carm.with_angles(-30.0, 10.0), rng)


def test_detector_hands_the_classifier_its_maps_and_centres(coded_frame) -> None:
    _, carm, frame = coded_frame
    rec = _Recorder()
    det = MarkerDetector.load(fallback=False, candidates=None, shape_classifier=rec)
    assert det.has_shapes and det.shape_names == ("a", "b")
    d = det.detect(frame.image, carm)
    image, background, contrast, prob, uv = rec.args
    assert image.shape == background.shape == contrast.shape == prob.shape == frame.image.shape
    np.testing.assert_allclose(uv, d.uv)  # same pixel size: the frame's own centres
    np.testing.assert_allclose(prob, d.probability)
    assert d.shape_names == ("a", "b") and d.shape_probs.shape == (len(d), 2)
    # The plain detector's detections are the same, without shape probabilities.
    plain = MarkerDetector.load(fallback=False, candidates=None).detect(frame.image, carm)
    np.testing.assert_allclose(plain.uv, d.uv)
    assert plain.shape_probs is None


def test_detector_refuses_a_classifier_it_cannot_use() -> None:
    rec = _Recorder()
    with pytest.raises(DetectionError, match="own shape head"):
        MarkerDetector.load(SHAPES_MODEL_PATH, fallback=False, shape_classifier=rec)
    rec.network_sha256 = "0" * 64
    with pytest.raises(DetectionError, match="another network"):
        MarkerDetector.load(DEFAULT_MODEL_PATH, fallback=False, shape_classifier=rec)


@pytest.mark.skipif(not SHAPE_CLASSIFIER_PATH.is_file(), reason="no shipped shape classifier")
def test_shipped_classifier_reads_the_shapes_of_a_rendered_frame(coded_frame) -> None:
    design, carm, frame = coded_frame
    det = MarkerDetector.for_design(design, fallback=False)
    assert isinstance(det.shape_classifier, ShapeClassifier)
    assert det.model_path == DEFAULT_MODEL_PATH
    d = det.detect(frame.image, carm)
    assert d.shape_names == MARKER_SHAPES
    np.testing.assert_allclose(d.shape_probs.sum(axis=1), 1.0, atol=1e-9)
    pi, ti, _ = match_markers(d.uv, frame.marker_uv, 1.968)
    truth = np.asarray(design.marker_shape_ids)[frame.marker_type[ti]]
    assert len(pi) >= 0.9 * len(frame.marker_uv)
    assert np.mean(d.shape_probs[pi].argmax(axis=1) == truth) >= 0.8
    # Calibrated evidence: the true shape's mean probability is high, not only its rank.
    assert np.mean(d.shape_probs[pi, truth]) >= 0.6


def test_counts_hook_decides_how_many_markers_a_component_holds() -> None:
    from stent_instantiation.detect.components import ExtractOptions, extract_marker_pixels

    mask = np.zeros((20, 30), bool)
    mask[5:9, 4:16] = True  # one elongated component
    mask[14:17, 22:25] = True  # one small one
    weights = mask.astype(np.float32)
    seen = {}

    def hook(uv, counts):
        seen["uv"], seen["counts"] = uv.copy(), counts.copy()
        return np.array([2, 1])

    opts = ExtractOptions(split=False)  # the rules would split nothing
    uv, _, _, _, _ = extract_marker_pixels(mask, weights, None, None, opts, (0, 0), hook)
    np.testing.assert_allclose(seen["uv"], [[9.5, 6.5], [23.0, 15.0]])
    np.testing.assert_array_equal(seen["counts"], [1, 1])
    assert len(uv) == 3  # the first component split in two along its long axis
    # Labels: the first piece keeps the component's label, the second comes last.
    left, right = sorted(uv[[0, 2], 0])
    assert uv[1, 0] == pytest.approx(23.0) and left < 9.5 < right
    with pytest.raises(ValueError, match="counts_hook"):
        extract_marker_pixels(mask, weights, None, None, opts, (0, 0), lambda u, c: c[:1])


def test_a_model_with_other_inputs_is_refused() -> None:
    class _Other(_FakeSession):
        def get_inputs(self):
            return [_IO("x", ["n", 3, 8, 8])]

    with pytest.raises(DetectionError, match="'patches'"):
        ShapeClassifier.from_session(_Other(_meta()))


@pytest.mark.skipif(not SHAPE_CLASSIFIER_PATH.is_file(), reason="no shipped shape classifier")
def test_reused_component_logits_give_what_a_fresh_read_gives(coded_frame) -> None:
    # The components that stay whole reuse their first-pass logits: the result must be
    # the same as reading every detection again (rows in step with the detections).
    design, carm, frame = coded_frame
    det = MarkerDetector.for_design(design, fallback=False)
    cached = det.detect(frame.image, carm)
    clf = det.shape_classifier
    fresh = ShapeClassifier.from_session(clf.session, clf.path)
    fresh.pair_threshold_rule = clf.pair_threshold_rule

    class _NoCache:
        shape_names = clf.shape_names
        pair_class = True
        network_sha256 = clf.network_sha256

        def component_counts(self, *args):
            return fresh.component_counts(*args[:6])  # no cache

        def classify(self, *args, cache=None):
            return fresh.classify(*args)

    other = MarkerDetector(det.session, model_path=det.model_path, shape_classifier=_NoCache())
    again = other.detect(frame.image, carm)
    np.testing.assert_array_equal(cached.uv, again.uv)
    np.testing.assert_allclose(cached.shape_probs, again.shape_probs, rtol=0, atol=1e-7)


@pytest.mark.skipif(not SHAPE_CLASSIFIER_PATH.is_file(), reason="no shipped shape classifier")
def test_shape_reads_stay_with_their_detections_on_a_resampled_frame() -> None:
    # A 1024 x 1024 frame is detected at the network's 512 x 512 and mapped back: the
    # shape rows must follow the centres.
    carm = load_carm(resolve_carm("flat_panel_1024"))
    design = load_design(resolve_design("thoracic_coded"))
    sim = Simulator(design, carm, SceneOptions("paper"), RenderOptions(quanta_behind_patient=100))
    rng = np.random.default_rng(2)
    frame = sim.render(sim.scene(rng), carm.with_angles(10.0, 0.0), rng)
    d = MarkerDetector.for_design(design, fallback=False).detect(frame.image, carm)
    assert "resample" in d.timings_ms
    pi, ti, _ = match_markers(d.uv, frame.marker_uv, 2 * 1.968)
    truth = np.asarray(design.marker_shape_ids)[frame.marker_type[ti]]
    assert len(pi) >= 0.9 * len(frame.marker_uv)
    assert np.mean(d.shape_probs[pi].argmax(axis=1) == truth) >= 0.8
