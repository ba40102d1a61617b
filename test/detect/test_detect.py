"""Marker detection: centres, splitting, the classical and ONNX detectors, evaluation, training.

Fast tests (a few simulated frames each); the one training test trains a tiny network
for a few steps and is skipped only when torch is absent.
"""

from __future__ import annotations

import json
import math
import warnings
from itertools import islice

import numpy as np
import pytest

from stent_instantiation.detect import (
    DEFAULT_MODEL_PATH,
    ClassicalDetector,
    DetectionError,
    Detections,
    ExtractOptions,
    MarkerDetector,
    extract_markers,
    mm_per_px_at_isocenter,
    normalize_image,
    validate_image,
)
from stent_instantiation.detect.resampling import resample, resize
from stent_instantiation.evaluation.detection import evaluate_detector, heldout_frames
from stent_instantiation.evaluation.detection_metrics import (
    mask_iou,
    match_markers,
    stent_marker_mask,
)
from stent_instantiation.geometry.carm import CArm, load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import resolve_carm, resolve_design
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import RenderOptions, Simulator

CARM = load_carm(resolve_carm("flat_panel_512"))
GATE_PX = 1.0 / mm_per_px_at_isocenter(CARM)


def box_coverage(
    shape: tuple[int, int],
    centre_uv: tuple[float, float],
    size_px: tuple[float, float],
    angle: float,
) -> np.ndarray:
    """Fraction of each pixel covered by a rotated rectangle (16 x 16 supersampling)."""
    h, w = shape
    ss = 16
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    vv, uu = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    cov = np.zeros(shape)
    c, s = math.cos(angle), math.sin(angle)
    for dv in offs:
        for du in offs:
            x = uu + du - centre_uv[0]
            y = vv + dv - centre_uv[1]
            a = c * x + s * y
            b = -s * x + c * y
            cov += (np.abs(a) <= size_px[0] / 2) & (np.abs(b) <= size_px[1] / 2)
    return cov / ss**2


def sim_frame(seed: int, design: str = "fenestrated", primary: float = 30.0, distractors=False):
    sim = Simulator(
        load_design(resolve_design(design)),
        CARM,
        SceneOptions("paper", distractors=distractors),
        RenderOptions(quanta_behind_patient=400.0),
    )
    rng = np.random.default_rng(seed)
    return sim.render(sim.scene(rng), CARM.with_angles(primary, 0.0), rng)


def recall(det: Detections, true_uv: np.ndarray) -> float:
    pi, _, _ = match_markers(det.uv, true_uv, GATE_PX)
    return len(pi) / len(true_uv)


# ---------------------------------------------------------------------- centres


def test_centroid_is_subpixel_accurate_on_synthetic_markers():
    rng = np.random.default_rng(1)
    shape = (64, 96)
    errors = []
    for _ in range(20):
        centre = (rng.uniform(20, 76), rng.uniform(20, 44))
        cov = box_coverage(shape, centre, (6.0, 2.0), rng.uniform(0, math.pi))
        weights = (5000.0 * cov).astype(np.float32)
        uv, score, area, labels = extract_markers(cov > 0, weights)
        assert uv.shape == (1, 2) and area[0] == np.count_nonzero(cov > 0)
        assert score[0] == 1.0 and labels.max() == 1
        errors.append(np.hypot(*(uv[0] - centre)))
    # Pixel convention: (0, 0) is the centre of the top-left pixel; exact coverage weights.
    assert max(errors) < 0.02


def noisy_marker(
    rng: np.random.Generator, noise: float
) -> tuple[tuple[float, float], np.ndarray, np.ndarray]:
    """A 6 x 2 px marker at a random centre and angle in a 48 x 48 frame: ``(centre,
    coverage, weights)``, the weights 5000 x coverage plus Gaussian noise, on the mask."""
    centre = (rng.uniform(18, 30), rng.uniform(18, 30))
    cov = box_coverage((48, 48), centre, (6.0, 2.0), rng.uniform(0, math.pi))
    noisy = 5000.0 * cov + rng.normal(0.0, noise, cov.shape)
    return centre, cov, np.maximum(noisy, 0).astype(np.float32) * (cov > 0)


def test_centroid_with_noise_is_within_a_tenth_of_a_pixel():
    rng = np.random.default_rng(2)
    errs = []
    for _ in range(20):
        centre, cov, weights = noisy_marker(rng, 150.0)
        uv, *_ = extract_markers(cov > 0, weights)
        errs.append(np.hypot(*(uv[0] - centre)))
    assert np.median(errs) < 0.1


def test_two_touching_markers_are_split_by_density():
    shape = (40, 60)
    a, b = (27.3, 20.2), (32.1, 21.0)
    cov = box_coverage(shape, a, (6.0, 2.0), 0.15) + box_coverage(shape, b, (6.0, 2.0), 0.3)
    mask = cov > 0
    from scipy import ndimage

    assert ndimage.label(mask, structure=np.ones((3, 3)))[1] == 1  # one component
    density = np.zeros(shape, np.float32)
    density[round(a[1]), round(a[0])] = 1.0
    density[round(b[1]), round(b[0])] = 1.0
    uv, _, area, _ = extract_markers(mask, (1000.0 * cov).astype(np.float32), density=density)
    assert len(uv) == 2 and area.sum() == mask.sum()
    pi, _, d = match_markers(uv, np.array([a, b]), 1.0)
    assert len(pi) == 2 and d.max() < 1.0
    unsplit, *_ = extract_markers(mask, cov.astype(np.float32), options=ExtractOptions(split=False))
    assert len(unsplit) == 1


def test_two_touching_markers_are_split_by_integral_ratio():
    # Four isolated markers set the frame's typical integral and area; the pair doubles both.
    shape = (80, 120)
    singles = [(15.2, 15.7), (60.4, 14.9), (100.1, 16.3), (20.6, 60.2)]
    pair = [(70.3, 60.1), (74.8, 61.2)]
    cov = sum(box_coverage(shape, c, (6.0, 2.0), 0.3) for c in singles + pair)
    uv, *_ = extract_markers(cov > 0, (1000.0 * cov).astype(np.float32))
    assert len(uv) == 6
    pi, _, _ = match_markers(uv, np.array(singles + pair), 1.5)
    assert len(pi) == 6


def test_two_markers_with_a_single_markers_integral_are_split_by_their_peaks():
    # A fainter pair side by side (3.5 px apart across their long axes): integral and area
    # together look like one marker, so only the two maxima of the weights give it away.
    shape = (80, 120)
    singles = [(15.2, 15.7), (60.4, 14.9), (100.1, 16.3), (20.6, 60.2), (100.3, 62.0)]
    n = np.array([-math.sin(0.3), math.cos(0.3)])
    mid = np.array([60.3, 60.1])
    pair = [tuple(mid - 1.75 * n), tuple(mid + 1.75 * n)]
    cov = sum(box_coverage(shape, c, (6.0, 2.0), 0.3) for c in singles)
    cov = cov + sum(0.6 * box_coverage(shape, c, (6.0, 2.0), 0.3) for c in pair)
    weights = (1000.0 * cov).astype(np.float32)
    no_peaks, *_ = extract_markers(cov > 0, weights, options=ExtractOptions(peak_split=False))
    assert len(no_peaks) == 6
    uv, *_ = extract_markers(cov > 0, weights)
    assert len(uv) == 7
    pi, _, d = match_markers(uv, np.array(singles + pair), 1.0)
    assert len(pi) == 7 and d.max() < 0.6


def test_single_noisy_markers_are_not_split_by_the_peak_rule():
    rng = np.random.default_rng(5)
    counts = []
    for _ in range(40):
        _, cov, weights = noisy_marker(rng, 600.0)
        uv, *_ = extract_markers(cov > 0, weights)
        counts.append(len(uv))
    assert counts == [1] * 40


def test_tiny_components_are_dropped_and_empty_masks_give_nothing():
    mask = np.zeros((32, 32), bool)
    mask[5, 5] = True
    uv, score, area, labels = extract_markers(mask, mask.astype(np.float32))
    assert uv.shape == (0, 2) and score.shape == (0,) and area.shape == (0,)
    assert labels.max() == 0


# ---------------------------------------------------------------------- input checks


@pytest.mark.parametrize(
    "bad, words",
    [
        (np.zeros((16, 16, 3)), "2-D"),
        (np.zeros(64), "2-D"),
        (np.zeros((0, 0)), "empty"),
        (np.zeros((4, 4)), "too small"),
        (np.full((16, 16), np.nan), "non-finite"),
        (np.zeros((16, 16), bool), "dtype"),
        (np.array([["a"] * 16] * 16), "dtype"),
    ],
)
def test_bad_images_raise_detection_errors(bad, words):
    with pytest.raises(DetectionError, match=words):
        validate_image(bad)
    with pytest.raises(ValueError, match=words):
        ClassicalDetector().detect(bad)


def test_image_must_match_the_carm_size():
    with pytest.raises(DetectionError, match="image_size_px"):
        ClassicalDetector().detect(np.zeros((100, 120), np.uint16), carm=CARM)


def test_normalization_is_scale_and_offset_invariant():
    img = np.random.default_rng(0).integers(1000, 30000, (64, 64)).astype(np.uint16)
    a = normalize_image(img)
    b = normalize_image(img.astype(np.float64) * 0.01 + 7.0)
    assert a.dtype == np.float32 and np.allclose(a, b, atol=1e-4)
    assert np.all(normalize_image(np.full((16, 16), 5, np.uint8)) == 0)


# ---------------------------------------------------------------------- detectors


@pytest.fixture(scope="module")
def frames():
    # Format tests use frames[0]; its markers are all found by both detectors. (Seed 11's
    # fenestrated frame, used before the drift was calibrated, now has two markers the
    # classical baseline misses: see the recall test below, which averages frames.)
    return [sim_frame(13, "fenestrated", 30.0), sim_frame(12, "thoracic", -45.0)]


def test_classical_detector_finds_simulated_markers(frames):
    det = ClassicalDetector()
    recalls = []
    for f in [*frames, sim_frame(11, "fenestrated", 30.0), sim_frame(14, "thoracic", -45.0)]:
        d = det.detect(f.image, carm=f.carm)
        recalls.append(recall(d, f.marker_uv))
        assert d.uv.dtype == np.float64 and d.mask.shape == f.image.shape
        assert np.all((d.score > 0) & (d.score <= 1))
        assert set(d.timings_ms) >= {"normalize", "filter", "extract", "total"}
    # Measured 1.0 / 0.95 / 0.92 / 1.0: the classical baseline loses a marker now and then.
    assert np.mean(recalls) >= 0.95 and min(recalls) >= 0.9


def test_classical_detector_keeps_low_dose_markers_and_rejects_anatomy():
    """At 50 quanta per pixel a marker's SNR is a third of that at 400: a noise multiple
    alone (the former 14 sigma peak test) loses most markers; the contrast floor keeps the
    low 7 sigma test from passing anatomy at high dose."""
    sim = Simulator(
        load_design(resolve_design("thoracic")),
        CARM,
        SceneOptions("paper"),
        RenderOptions(quanta_behind_patient=50.0, background="bank"),
    )
    rng = np.random.default_rng(31)
    f = sim.render(sim.scene(rng), CARM.with_angles(15.0, 0.0), rng)
    assert recall(ClassicalDetector().detect(f.image, CARM), f.marker_uv) >= 0.85
    assert (
        recall(
            ClassicalDetector(high_snr=14.0, min_contrast=0.0).detect(f.image, CARM), f.marker_uv
        )
        < 0.7
    )
    bright = sim_frame(31, "thoracic", 15.0)
    no_floor = ClassicalDetector(min_contrast=0.0).detect(bright.image, CARM)
    floor = ClassicalDetector().detect(bright.image, CARM)
    assert len(floor) < len(no_floor) and recall(floor, bright.marker_uv) >= 0.95


def test_onnx_model_is_shipped_small_and_finds_markers(frames):
    assert DEFAULT_MODEL_PATH.is_file(), "the shipped model is missing"
    assert DEFAULT_MODEL_PATH.stat().st_size <= 10 * 1024 * 1024
    det = MarkerDetector.load()
    assert isinstance(det, MarkerDetector) and 0.0 < det.threshold < 1.0
    for f in frames:
        d = det.detect(f.image, carm=f.carm)
        assert recall(d, f.marker_uv) >= 0.97
        assert d.probability.dtype == np.float32 and d.probability.shape == f.image.shape
        assert mask_iou(d.mask, stent_marker_mask(f.label_mask)) > 0.5
        doc = json.loads(json.dumps(d.to_json()))
        assert len(doc["markers"]) == len(d) and {"u", "v", "score", "area"} <= set(
            doc["markers"][0]
        )


@pytest.mark.parametrize("kind", ["onnx", "classical"])
def test_dark_marker_frames_need_and_get_the_dark_polarity(frames, kind):
    # A transmission display (markers dark on grey) is the log image inverted.
    det = MarkerDetector.load() if kind == "onnx" else ClassicalDetector()
    f = frames[0]
    inverted = (65535 - f.image.astype(np.int64)).astype(np.uint16)
    bright = det.detect(f.image, carm=f.carm)
    dark = det.detect(inverted, carm=f.carm, polarity="dark")
    assert len(dark) == len(bright)
    np.testing.assert_allclose(dark.uv, bright.uv, atol=1e-3)
    assert recall(det.detect(inverted, carm=f.carm), f.marker_uv) < 0.5  # wrong polarity
    with pytest.raises(DetectionError, match="polarity"):
        det.detect(f.image, polarity="negative")


@pytest.mark.parametrize("kind", ["onnx", "classical"])
def test_transmission_frames_are_detected_through_their_log(frames, kind):
    """A raw transmission frame (``c * exp(-k * a)`` of the log image ``a``, 16 bit, the
    markers dark and the contrast compressed where the body is thick) with
    ``polarity="transmission"`` gives the log frame's markers; read as a ``"dark"``
    display, the exponential leaves the thick parts' markers faint."""
    det = MarkerDetector.load() if kind == "onnx" else ClassicalDetector()
    f = frames[0]
    a = f.image.astype(np.float64)
    lo, hi = np.percentile(a, [0.5, 99.9])
    t = np.exp(-4.0 * (a - lo) / (hi - lo))
    raw = np.round(60000.0 * t / t.max()).astype(np.uint16)
    ref = det.detect(f.image, carm=f.carm)
    got = det.detect(raw, carm=f.carm, polarity="transmission")
    pi, _, dist = match_markers(got.uv, ref.uv, 0.5)
    assert len(pi) >= 0.97 * len(ref) and len(got) <= len(ref) + 2
    assert np.median(dist) < 0.05
    dark = det.detect(raw, carm=f.carm, polarity="dark")
    found = len(match_markers(got.uv, f.marker_uv, GATE_PX)[0])
    found_dark = len(match_markers(dark.uv, f.marker_uv, GATE_PX)[0])
    precision, precision_dark = found / max(len(got), 1), found_dark / max(len(dark), 1)
    assert found_dark < found or precision_dark < precision - 0.05
    with pytest.raises(DetectionError, match="positive"):
        det.detect(np.zeros_like(raw), polarity="transmission")


@pytest.mark.xfail(
    reason="known limitation: the shipped model segments most distractor markers as stent "
    "markers (docs/detection.md); the --distractor-weight 30 variant rejects them",
    strict=False,
)
def test_onnx_model_rejects_distractors():
    f = sim_frame(13, "fenestrated", 0.0, distractors=True)
    d = MarkerDetector.load().detect(f.image)
    pi, _, _ = match_markers(d.uv, f.distractor_uv, GATE_PX)
    assert len(f.distractor_uv) > 0
    assert len(pi) <= 0.2 * len(f.distractor_uv)


@pytest.mark.parametrize("kind", ["onnx", "classical"])
def test_other_image_sizes_and_dtypes_work(frames, kind):
    f = frames[0]
    rows, cols = 360, 400
    r0, c0 = 80, 50
    crop = f.image[r0 : r0 + rows, c0 : c0 + cols]
    inside = (
        (f.marker_uv[:, 0] > c0 + 3)
        & (f.marker_uv[:, 0] < c0 + cols - 4)
        & (f.marker_uv[:, 1] > r0 + 3)
        & (f.marker_uv[:, 1] < r0 + rows - 4)
    )
    true_uv = f.marker_uv[inside] - [c0, r0]
    det = MarkerDetector.load() if kind == "onnx" else ClassicalDetector()
    for img in (crop, crop.astype(np.float32) / 65535.0, (crop // 256).astype(np.uint8)):
        d = det.detect(img)
        assert d.probability.shape == (rows, cols) and d.mask.shape == (rows, cols)
        assert recall(d, true_uv) >= (0.9 if img.dtype == np.uint8 else 0.95)


def carm_at(width: int, height: int | None = None, aspect: float = 1.0) -> CArm:
    """The shipped C-arm's detector with pixels ``512 / width`` times the shipped ones
    (``aspect`` x as high), ``width x height`` of them."""
    height = width if height is None else height
    d = CARM.to_dict()
    d.update(
        name=f"flat_panel_{width}x{height}",
        pixel_spacing_mm=[396.0 / width, aspect * 396.0 / width],
        image_size_px=[width, height],
        principal_point_px=[(width - 1) / 2, (height - 1) / 2],
    )
    return CArm.from_dict(d)


def test_detection_size_is_the_models_pixel_size_outside_the_tolerance():
    det = MarkerDetector.load(fallback=False)
    assert det.mm_per_px == pytest.approx(mm_per_px_at_isocenter(CARM))
    assert det.detection_size((512, 512), CARM) == (512, 512)
    assert det.detection_size((1024, 1024), carm_at(1024)) == (512, 512)
    shipped_1024 = load_carm(resolve_carm("flat_panel_1024"))
    assert shipped_1024.K == pytest.approx(carm_at(1024).K)
    assert det.detection_size((1024, 1024), shipped_1024) == (512, 512)
    assert det.detection_size((768, 1024), carm_at(1024, 768)) == (384, 512)
    assert det.detection_size((384, 1024), carm_at(1024, 384, aspect=2.0)) == (384, 512)
    assert det.detection_size((512, 512), carm_at(512, aspect=1.5)) == (768, 512)
    assert det.detection_size((384, 384), carm_at(384)) == (512, 512)  # enlarged
    assert det.detection_size((600, 600), carm_at(600)) == (600, 600)  # within 1.2 x
    assert det.detection_size((1024, 1024), None) == (1024, 1024)  # no C-arm, no scale
    native = MarkerDetector.load(fallback=False, resample=False)
    assert native.detection_size((1024, 1024), carm_at(1024)) == (1024, 1024)


@pytest.mark.parametrize("value", ["0", "-0.5", "nan", "abc"])
def test_a_model_with_a_bad_pixel_size_is_refused(tmp_path, value):
    onnx = pytest.importorskip("onnx")
    from stent_instantiation.train.onnx_metadata import set_metadata

    proto = onnx.load(str(DEFAULT_MODEL_PATH))
    set_metadata(proto, {"mm_per_px_at_isocenter": value})
    path = tmp_path / "bad.onnx"
    path.write_bytes(proto.SerializeToString())
    with pytest.raises(DetectionError, match="mm_per_px_at_isocenter"):
        MarkerDetector.load(path, fallback=False)


def test_non_square_pixels_are_detected_square_and_mapped_back():
    """Pixels twice as tall as wide (a 512 x 256 frame of the shipped field of view): the
    network runs on the 512 x 512 square-pixel frame, whose pixel size is the model's; the
    centres come back in the frame's pixels, within 0.15 mm."""
    carm = carm_at(512, 256, aspect=2.0)
    sim = Simulator(
        load_design(resolve_design("fenestrated")),
        carm,
        SceneOptions("paper"),
        RenderOptions(quanta_behind_patient=800.0),
    )
    rng = np.random.default_rng(4)
    f = sim.render(sim.scene(rng), carm.with_angles(20.0, 0.0), rng)
    det = MarkerDetector.load(fallback=False)
    assert det.detection_size(f.image.shape, carm) == (512, 512)
    square, mm_per_px = resample(f.image.astype(np.float32), (512, 512), carm, 0.0)
    assert square.shape == (512, 512) and mm_per_px == pytest.approx(det.mm_per_px)
    d = det.detect(f.image, carm)
    assert d.mask.shape == f.image.shape == (256, 512)
    # In units of the shipped (square) pixels: v counts twice.
    pi, _, dist = match_markers(d.uv * [1, 2], f.marker_uv * [1, 2], GATE_PX)
    assert len(pi) >= 0.95 * len(f.marker_uv)
    assert np.median(dist) * mm_per_px_at_isocenter(CARM) < 0.15  # mm


@pytest.mark.parametrize("size", [(600, 300), (768, 512), (150, 450), (200, 200)])
def test_resize_keeps_a_blob_centred_on_either_axis(size):
    """A Gaussian blob at a known position stays there (in the ``(u + ½)·s − ½`` convention)
    whether each axis shrinks or grows, one of each included."""
    h, w = 300, 900
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    u0, v0 = 401.3, 137.8
    blob = np.exp(-((uu - u0) ** 2 + (vv - v0) ** 2) / (2 * 12.0**2)).astype(np.float32)
    out = resize(blob, size).astype(np.float64)
    assert out.shape == size
    hv, wu = np.mgrid[0 : size[0], 0 : size[1]]
    cu = (out * wu).sum() / out.sum()
    cv_ = (out * hv).sum() / out.sum()
    sx, sy = w / size[1], h / size[0]
    assert (cu + 0.5) * sx - 0.5 == pytest.approx(u0, abs=0.05 * sx)
    assert (cv_ + 0.5) * sy - 0.5 == pytest.approx(v0, abs=0.05 * sy)


@pytest.mark.parametrize("pitch", [0.0007734375, 773.4375])  # metres, micrometres
def test_a_mis_scaled_carm_is_refused(pitch):
    d = CARM.to_dict()
    d["pixel_spacing_mm"] = pitch
    with pytest.raises(DetectionError, match="pixel_spacing_mm"):
        frame = np.random.default_rng(0).integers(0, 4000, (512, 512)).astype(np.uint16)
        MarkerDetector.load(fallback=False).detect(frame, CArm.from_dict(d))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["onnx", "classical"])
def test_a_fine_pixel_frame_is_detected_at_the_detectors_pixel_size(kind):
    """A 1536 x 1536 read-out of the same detector (pixels 3 x smaller, the same dose per
    mm²): resampled to 512 x 512 it is detected as well as a native frame; at its own
    size the network, trained on 512 x 512 frames, misses many markers (the classical
    detector, its filters scaled, copes there too, 3 x slower)."""
    carm = carm_at(1536)
    sim = Simulator(
        load_design(resolve_design("thoracic")),
        carm,
        SceneOptions("paper"),
        RenderOptions(quanta_behind_patient=400.0 / 9),
    )
    rng = np.random.default_rng(21)
    f = sim.render(sim.scene(rng), carm.with_angles(-30.0, 0.0), rng)
    gate = 1.0 / mm_per_px_at_isocenter(carm)

    def found(d: Detections) -> float:
        return len(match_markers(d.uv, f.marker_uv, gate)[0]) / len(f.marker_uv)

    def make(resample: bool) -> MarkerDetector | ClassicalDetector:
        if kind == "classical":
            return ClassicalDetector(resample=resample)
        return MarkerDetector.load(fallback=False, resample=resample)

    d = make(True).detect(f.image, carm)
    assert found(d) >= (0.97 if kind == "onnx" else 0.93) and "resample" in d.timings_ms
    assert d.probability.shape == d.mask.shape == f.image.shape
    dist = match_markers(d.uv, f.marker_uv, gate)[2]
    assert np.median(dist) * mm_per_px_at_isocenter(carm) < 0.15  # mm
    # Areas are in the frame's pixels: about 9 x those of the same markers at 512 px.
    ref = make(True).detect(sim_frame(21, "thoracic", -30.0).image, CARM)
    assert 5 < np.median(d.area) / np.median(ref.area) < 13
    native = make(False).detect(f.image, carm)
    assert "resample" not in native.timings_ms
    if kind == "onnx":
        assert found(native) < found(d) - 0.1


def test_missing_model_falls_back_to_classical_with_a_warning(tmp_path):
    with pytest.warns(RuntimeWarning, match="classical"):
        det = MarkerDetector.load(tmp_path / "absent.onnx")
    assert isinstance(det, ClassicalDetector)
    with pytest.raises(FileNotFoundError):
        MarkerDetector.load(tmp_path / "absent.onnx", fallback=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert isinstance(MarkerDetector.load(), MarkerDetector)  # shipped: no warning


# ---------------------------------------------------------------------- evaluation


def test_match_markers_is_one_to_one_within_the_gate():
    pred = np.array([[10.0, 10.0], [10.5, 10.0], [50.0, 50.0]])
    true = np.array([[10.2, 10.0], [30.0, 30.0]])
    pi, ti, d = match_markers(pred, true, 2.0)
    assert list(ti) == [0] and len(pi) == 1 and d[0] < 0.31
    assert len(match_markers(np.zeros((0, 2)), true, 2.0)[0]) == 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["--model", "/nonexistent.onnx"], "--model"),
        (["--carm", "no_such_carm"], "--carm"),
        (["--quanta", "-5"], "--quanta"),
    ],
)
def test_detection_eval_refuses_bad_options(tmp_path, capsys, args, message):
    from stent_instantiation.evaluation.detection import main

    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), *args])
    assert message in capsys.readouterr().err


def test_evaluate_detector_writes_json_and_markdown(tmp_path):
    frames = list(islice(heldout_frames(5, n_scenes=1, n_motion=1), 3))
    res = evaluate_detector("classical", tmp_path, seed=5, frames=frames, log=None)
    assert res["overall"]["frames"] == 3
    assert 0.0 <= res["overall"]["iou_mean"] <= 1.0
    assert res["mm_per_px"] == pytest.approx(0.7734375 * 785 / 1195)
    doc = json.loads((tmp_path / "detection_classical.json").read_text())
    assert doc["overall"]["markers"] == sum(r["n_true"] for r in doc["frames"])
    assert "IoU mean" in (tmp_path / "detection_classical.md").read_text()


def test_heldout_set_follows_the_paper_views():
    tfs = list(islice(heldout_frames(0, n_scenes=1, n_motion=0), 13))
    assert [t.frame.carm.primary_angle_deg for t in tfs] == list(range(-90, 91, 15))
    assert all(t.design == "iliac" for t in tfs)


# ---------------------------------------------------------------------- training


def test_tiny_training_run_lowers_the_loss_and_exports(tmp_path):
    torch = pytest.importorskip("torch")
    from stent_instantiation.train.data import (
        AugmentOptions,
        FrameCache,
        FrameSource,
        render_frames,
    )
    from stent_instantiation.train.losses import focal_loss, weighted_ce
    from stent_instantiation.train.models import FastMarkerUNet, FastUNetConfig
    from stent_instantiation.train.train_unet import train_step

    torch.manual_seed(0)
    torch.set_num_threads(2)
    rng = np.random.default_rng(0)
    frames = render_frames(FrameSource(), rng, 3, log=None)
    cache = FrameCache(frames, AugmentOptions(crop_px=64, p_near_marker=1.0, near_jitter_px=10))
    x, lab, dens = cache.batch(rng, 8)
    xt, tt, dt = (
        torch.from_numpy(x),
        torch.from_numpy((lab == 1).astype(np.float32)),
        torch.from_numpy(dens),
    )
    net = FastMarkerUNet(FastUNetConfig(widths=(8, 12, 16), out_channels=2, in_channels=2))
    opt = torch.optim.AdamW(net.parameters(), lr=1e-2)
    losses = [train_step(net, opt, xt, tt, dt, weighted_ce, 1.0)[0] for _ in range(40)]
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])
    focal = [train_step(net, opt, xt, tt, dt, focal_loss, 1.0)[0] for _ in range(10)]
    assert np.all(np.isfinite(focal)) and focal[-1] < focal[0]
    pytest.importorskip("onnx")
    from stent_instantiation.train.export import export_onnx

    path = export_onnx(net, tmp_path / "tiny.onnx", stride=net.stride, threshold=0.6)
    det = MarkerDetector.load(path)
    assert det.threshold == pytest.approx(0.6) and det.stride == 8
    d = det.detect(frames[0].image[:100, :90])
    assert d.probability.shape == (100, 90)


def test_training_command_line_takes_a_dose_range(capsys):
    pytest.importorskip("torch")
    from stent_instantiation.train.train_cli import _parse

    cfg, _ = _parse(["--out", "x", "--quanta", "30,800"])
    assert cfg.conditions.quanta == (30.0, 800.0)
    assert _parse(["--out", "x"])[0].conditions.quanta == (150.0, 800.0)
    for bad in ("800,30", "0,100", "100", "a,b"):
        with pytest.raises(SystemExit):
            _parse(["--out", "x", "--quanta", bad])
        assert "--quanta" in capsys.readouterr().err


@pytest.mark.slow
def test_training_is_reproducible_from_its_seed(tmp_path):
    """Two runs of ``train()`` with one seed give the same losses, validation and weights
    (what lets the documented command reproduce the shipped model)."""
    pytest.importorskip("torch")
    onnx = pytest.importorskip("onnx")
    from onnx import numpy_helper

    from stent_instantiation.train.models import FastUNetConfig
    from stent_instantiation.train.train_unet import TrainConfig, train

    def run(name: str, seed: int) -> tuple[list[list[str]], dict[str, np.ndarray]]:
        cfg = TrainConfig(
            out=str(tmp_path / name),
            seed=seed,
            epochs_weighted=1,
            epochs_focal=1,
            frames_per_epoch=2,
            steps_per_epoch=3,
            batch=2,
            val_frames=1,
            network=FastUNetConfig(widths=(8, 12), in_channels=2),
        )
        result = train(cfg, log=None)
        rows = [r.split(",") for r in (tmp_path / name / "log.csv").read_text().splitlines()]
        wall = rows[0].index("wall_s")
        rows = [r[:wall] + r[wall + 1 :] for r in rows]
        model = onnx.load(result["focal"]["onnx"])
        weights = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
        return rows, weights

    rows_a, w_a = run("a", 0)
    rows_b, w_b = run("b", 0)
    assert len(rows_a) == 4 and rows_a == rows_b  # header + 1 weighted + 2 (focal, baseline)
    assert w_a.keys() == w_b.keys()
    assert all(np.array_equal(w_a[k], w_b[k]) for k in w_a)
    _, w_c = run("c", 1)
    assert any(not np.array_equal(w_a[k], w_c[k]) for k in w_a if w_a[k].size > 1)


def test_threshold_selection_prefers_the_oracle_network_and_counts_its_markers():
    from stent_instantiation.train.data import FrameSource, render_frames
    from stent_instantiation.train.thresholds import select_thresholds

    frames = render_frames(FrameSource(), np.random.default_rng(3), 2, log=None)
    truth = {id(f.inputs): (f.labels == 1).astype(np.float32) for f in frames}

    def oracle(inputs):  # probability 0.85 on the marker pixels, 0 elsewhere
        for f in frames:
            if np.array_equal(inputs, f.inputs.transpose(2, 0, 1)):
                return 0.85 * truth[id(f.inputs)], None
        raise AssertionError("unknown frame")

    out = select_thresholds(oracle, frames, (0.5, 0.8, 0.9))
    # Above 0.85 nothing is left; at 0.5 and 0.8 the mask is the truth (IoU 1).
    assert out["iou_by_threshold"][0.9] == 0.0
    assert out["iou_by_threshold"][0.5] == pytest.approx(1.0)
    assert out["mask_threshold"] in (0.5, 0.8) and out["count_by"] == "ratio"
    best = out["detection"][f"{out['detection_threshold']:g}/ratio"]
    assert best["recall"] > 0.9 and best["precision"] > 0.9
    assert out["detection"]["0.9/ratio"]["recall"] == 0.0


def test_calibrate_writes_the_chosen_thresholds_into_a_copy_of_the_model(tmp_path, capsys):
    pytest.importorskip("onnx")
    import shutil

    from stent_instantiation.io.onnx_model import model_metadata
    from stent_instantiation.train.calibrate import main

    model = tmp_path / "m.onnx"
    shutil.copy(DEFAULT_MODEL_PATH, model)
    report = tmp_path / "cal.json"
    assert main(["--model", str(model), "--val-frames", "2", "--write", "--json", str(report)]) == 0
    result = json.loads(report.read_text())
    meta = model_metadata(model)
    assert float(meta["threshold"]) == pytest.approx(result["mask_threshold"])
    assert float(meta["detection_threshold"]) == pytest.approx(result["detection_threshold"])
    assert meta["count_by"] == result["count_by"]
    assert (
        meta["calibration"]["val_frames"] == 2
        and "--val-frames 2" in meta["calibration"]["command"]
    )
    # Everything else is kept; the model still loads and detects.
    shipped = model_metadata()
    assert (
        meta["network"] == shipped["network"] and meta["normalization"] == shipped["normalization"]
    )
    assert isinstance(MarkerDetector.load(model, fallback=False), MarkerDetector)
    assert "detection threshold" in capsys.readouterr().out
    assert main(["--model", str(tmp_path / "missing.onnx")]) == 2


def test_calibrate_draws_the_validation_frames_under_the_models_training_conditions():
    from dataclasses import asdict, replace

    from stent_instantiation.io.onnx_model import model_metadata
    from stent_instantiation.train.calibrate import model_conditions
    from stent_instantiation.train.data import FrameConditions

    changed = replace(FrameConditions(), p_motion=0.3, motion_px=(2.0, 5.0))
    assert model_conditions({"conditions": json.dumps(asdict(changed))}) == changed
    assert model_conditions({}) == FrameConditions()
    # The shipped model records its own (motion on 30 % of the frames).
    shipped = model_metadata()
    assert model_conditions({"conditions": json.dumps(shipped["conditions"])}).p_motion == 0.3


def test_detect_file_reads_16_bit_png_and_rejects_colour(tmp_path, frames):
    import cv2

    from stent_instantiation.detect import detect_file
    from stent_instantiation.io.images import read_image

    f = frames[0]
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), f.image)
    assert read_image(path).dtype == np.uint16
    d = detect_file(path, carm=f.carm, detector="classical")
    assert recall(d, f.marker_uv) >= 0.95
    colour = tmp_path / "colour.png"
    cv2.imwrite(str(colour), np.zeros((16, 16, 3), np.uint8))
    with pytest.raises(DetectionError, match="single-channel"):
        read_image(colour)
    with pytest.raises(DetectionError, match="cannot read"):
        read_image(tmp_path / "absent.png")


def test_detect_cli_json_contract_feeds_solve(tmp_path, frames, capsys):
    """`detect IMAGE --json` prints DESIGN.md's document, which `solve` takes as it is."""
    import cv2

    from stent_instantiation.cli.main import main

    f = frames[0]
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), f.image)
    capsys.readouterr()
    assert main(["detect", str(path), "--carm", "flat_panel_512", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"u", "v", "score", "area"} <= set(doc["markers"][0])
    uv = np.array([[m["u"], m["v"]] for m in doc["markers"]])
    assert (
        recall(Detections(uv, np.ones(len(uv)), np.ones(len(uv), int), None, None), f.marker_uv)
        >= 0.95
    )
    markers = tmp_path / "markers.json"
    markers.write_text(json.dumps(doc))
    out = tmp_path / "result.json"
    assert (
        main(["solve", "--design", "fenestrated", "--markers", str(markers), "--out", str(out)])
        == 0
    )
    assert len(json.loads(out.read_text())["segments"]) == 5
    # A file that is not an image: exit status 2 and the reason.
    bad = tmp_path / "bad.png"
    bad.write_text("not an image")
    assert main(["detect", str(bad)]) == 2
    assert "cannot read image" in capsys.readouterr().err
    # The same frame displayed with the markers dark: --polarity dark finds the same markers.
    dark = tmp_path / "dark.png"
    cv2.imwrite(str(dark), (65535 - f.image.astype(np.int64)).astype(np.uint16))
    assert main(["detect", str(dark), "--polarity", "dark", "--json"]) == 0
    dark_doc = json.loads(capsys.readouterr().out)
    dark_uv = np.array([[m["u"], m["v"]] for m in dark_doc["markers"]])
    np.testing.assert_allclose(dark_uv, uv, atol=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["marker_unet.onnx", "marker_unet_weighted.onnx"])
def test_shipped_thresholds_are_the_validation_choice_of_the_current_code(name):
    """The metadata thresholds of a shipped model are what its own validation frames choose
    with today's threshold grid and centre extraction (stale after either changes: run
    ``python -m stent_instantiation.train.calibrate --write``)."""
    from stent_instantiation.io.onnx_model import model_metadata
    from stent_instantiation.train.calibrate import calibrate

    path = DEFAULT_MODEL_PATH.with_name(name)
    result = calibrate(path, log=None)
    meta = model_metadata(path)
    assert float(meta["threshold"]) == pytest.approx(result["mask_threshold"])
    assert float(meta["detection_threshold"]) == pytest.approx(result["detection_threshold"])
    assert meta["count_by"] == result["count_by"]
    assert float(meta["mm_per_px_at_isocenter"]) == pytest.approx(
        result["mm_per_px_at_isocenter"], rel=1e-8
    )
