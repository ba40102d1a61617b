"""The detector's fast path (issue #17) gives what the earlier code gave.

- ``MarkerDetector.detect`` on simulated held-out frames (plain model and the shapes network)
  against outputs recorded from the code before the fast path
  (``data/heldout_detections.npz``, written by :func:`record`): same number of markers,
  same areas and masks, centres within 1e-3 px, scores and shape probabilities within
  1e-6 (they were identical when recorded on this project's machines).
- The normalisation and the network input against the earlier formulas, written out
  here (``np.percentile``, ``np.median``, ``np.stack``), for every polarity: within 1e-6
  (training reads :func:`network_input` too).
- The labelling and the density count against the earlier full-frame computations
  (``cv2.connectedComponentsWithStats`` and a relabelling of the whole label image; a
  float32 dilation of it), on random masks: identical.
- Reused buffers never leak between frames or calls.

Regenerate the recording only when the detector is meant to change:
``.venv/bin/python test/detect/test_fast_path.py``.
"""

from __future__ import annotations

import sys
from itertools import islice
from pathlib import Path

import cv2
import numpy as np
import pytest

from stent_instantiation.detect import (
    SHAPES_MODEL_PATH,
    MarkerDetector,
    network_input,
    normalize_image,
)
from stent_instantiation.detect.components import (
    ExtractOptions,
    _batched_kmeans,
    _grown_sums,
    _label_components,
    box_margin,
    extract_marker_pixels,
    seed_box,
)
from stent_instantiation.detect.preprocessing import (
    CONTRAST_SCALE,
    local_background,
    normalize_with_range,
    sample_percentiles,
)
from stent_instantiation.detect.workspace import Workspace
from stent_instantiation.evaluation.detection import CODED_TEST_GRAFTS, heldout_frames
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm

RECORDING = Path(__file__).parent / "data" / "heldout_detections.npz"
CARM = load_carm(resolve_carm(DEFAULT_CARM))


def recorded_frames() -> dict[str, list[np.ndarray]]:
    """The recorded frames: every 3rd plain held-out frame, every 5th shape-coded one."""
    plain = islice(heldout_frames(3, n_scenes=1, n_motion=1), 0, 40, 3)
    coded = islice(heldout_frames(3, n_scenes=1, n_motion=0, grafts=CODED_TEST_GRAFTS), 0, 39, 5)
    return {
        "plain": [hf.frame.image for hf in plain],
        "shapes": [hf.frame.image for hf in coded],
    }


def detectors() -> dict[str, MarkerDetector]:
    return {
        "plain": MarkerDetector.load(fallback=False),
        # the shapes network (its own shape head), as recorded
        "shapes": MarkerDetector.load(SHAPES_MODEL_PATH, fallback=False),
    }


def record(path: Path = RECORDING) -> None:
    """Write the detections of :func:`recorded_frames` to ``path`` (see the docstring)."""
    out = {}
    dets = detectors()
    for tag, images in recorded_frames().items():
        for i, image in enumerate(images):
            d = dets[tag].detect(image, CARM)
            key = f"{tag}{i}"
            out[f"{key}_uv"], out[f"{key}_score"], out[f"{key}_area"] = d.uv, d.score, d.area
            out[f"{key}_mask"] = np.packbits(d.mask)
            if d.shape_probs is not None:
                out[f"{key}_shape"] = d.shape_probs
    np.savez_compressed(path, **out)


@pytest.fixture(scope="module")
def frames() -> dict[str, list[np.ndarray]]:
    return recorded_frames()


def test_detections_match_the_recording_of_the_earlier_code(frames):
    ref = np.load(RECORDING)
    dets = detectors()
    n_markers = 0
    for tag, images in frames.items():
        for i, image in enumerate(images):
            key = f"{tag}{i}"
            # twice: the second call runs on the reused buffers of the first
            for _ in range(2):
                d = dets[tag].detect(image, CARM)
                assert len(d) == len(ref[f"{key}_uv"]), key
                np.testing.assert_array_equal(d.area, ref[f"{key}_area"])
                np.testing.assert_allclose(d.uv, ref[f"{key}_uv"], rtol=0, atol=1e-3)
                np.testing.assert_allclose(d.score, ref[f"{key}_score"], rtol=0, atol=1e-6)
                mask = np.unpackbits(ref[f"{key}_mask"])[: d.mask.size].reshape(d.mask.shape)
                np.testing.assert_array_equal(d.mask, mask.astype(bool))
                if tag == "shapes":
                    np.testing.assert_allclose(
                        d.shape_probs, ref[f"{key}_shape"], rtol=0, atol=1e-6
                    )
                else:
                    assert d.shape_probs is None
            n_markers += len(d)
    assert n_markers > 400  # the frames hold markers: the comparison is not empty


# ---------------------------------------------------------------------- normalisation


def earlier_normalize(image: np.ndarray, polarity: str) -> np.ndarray:
    """The normalisation as written before the fast path (np.percentile, new arrays)."""
    x = np.asarray(image, dtype=np.float32)
    if polarity == "transmission":
        sample = x[::4, ::4]
        x = np.log(np.maximum(x, np.float32(0.5 * float(sample[sample > 0].min()))))
        np.negative(x, out=x)
    lo, mid, hi = np.percentile(x[::4, ::4], [0.5, 50.0, 99.5])
    scale = float(hi - lo) if hi > lo else 1.0
    out = x - np.float32(mid)
    out *= np.float32((-1.0 if polarity == "dark" else 1.0) / scale)
    return out


def earlier_network_input(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two-channel input as written before (np.median, np.stack)."""
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (11, 11))
    background = cv2.blur(cv2.morphologyEx(x, cv2.MORPH_OPEN, kernel), (5, 5))
    contrast = x - background
    sample = contrast[::4, ::4]
    med = float(np.median(sample))
    sigma = 1.4826 * float(np.median(np.abs(sample - med)))
    snr = contrast - np.float32(med)
    snr *= np.float32(CONTRAST_SCALE / (sigma if sigma > 0 else 1.0))
    return np.stack([x, snr]), background


def polarity_cases(image: np.ndarray) -> list[tuple[str, np.ndarray]]:
    transmission = 4000.0 * np.exp(-image.astype(np.float64) / 5000.0)
    return [
        ("bright", image),
        ("dark", image),
        ("transmission", transmission),
        ("bright", image.astype(np.float32) * 0.01),
        ("bright", image[3:, 5:]),  # odd sizes: odd sample lengths
    ]


def test_normalisation_and_network_input_equal_the_earlier_formulas(frames):
    buf = np.full((2, *frames["plain"][0].shape), np.nan, np.float32)
    bg = np.full(frames["plain"][0].shape, np.nan, np.float32)
    for image in frames["plain"][::4]:
        for polarity, img in polarity_cases(image):
            ref = earlier_normalize(img, polarity)
            ref_in, ref_bg = earlier_network_input(ref)
            x = normalize_image(img, polarity)
            np.testing.assert_allclose(x, ref, rtol=0, atol=1e-6)
            inp, back = network_input(x, 2)
            np.testing.assert_allclose(inp, ref_in, rtol=0, atol=1e-6)
            np.testing.assert_allclose(back, ref_bg, rtol=0, atol=1e-6)
            np.testing.assert_allclose(local_background(x), ref_bg, rtol=0, atol=1e-6)
            if img.shape == buf.shape[1:]:
                # the detector's way: normalised into channel 0, the rest in place
                x2, _ = normalize_with_range(img, polarity, out=buf[0])
                inp2, back2 = network_input(x2, 2, out=buf, background=bg)
                assert inp2 is buf and back2 is bg
                np.testing.assert_allclose(buf, ref_in, rtol=0, atol=1e-6)
                np.testing.assert_allclose(bg, ref_bg, rtol=0, atol=1e-6)


def test_the_ingest_range_is_the_earlier_percentile_range(frames):
    image = frames["plain"][0]
    for polarity, img in polarity_cases(image):
        _, (lo, hi) = normalize_with_range(img, polarity)
        ref_lo, ref_hi = np.percentile(np.asarray(img, np.float32)[::4, ::4], [0.5, 99.5])
        assert (lo, hi) == (ref_lo, ref_hi)
        assert hi - lo > 0


@pytest.mark.parametrize("n", [1, 2, 3, 8, 129, 16384, 16385])
def test_sample_percentiles_equal_numpys(n):
    rng = np.random.default_rng(n)
    for trial in range(20):
        a = (rng.normal(size=n) * rng.uniform(0.01, 1e4)).astype(np.float32)
        if trial % 2:
            a = np.round(a)  # ties
        for q in ((0.5, 50.0, 99.5), (0.0, 100.0), (25.0, 75.3)):
            got = sample_percentiles(a, q)
            want = np.percentile(a, list(q))
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)


# ---------------------------------------------------------------------- components


def random_masks(rng: np.random.Generator) -> list[np.ndarray]:
    masks = []
    for density in (0.0, 0.002, 0.02, 0.2, 0.6):
        noise = rng.random((97, 131)) < density
        blobs = cv2.dilate(noise.astype(np.uint8), np.ones((2, 3), np.uint8)) > 0
        masks += [noise, blobs]
    edge = np.zeros((40, 40), bool)
    edge[0, :5] = edge[:, -1] = edge[-3:, 10:14] = True  # components on the border
    return [*masks, edge]


def earlier_labels(mask: np.ndarray, min_area: int) -> tuple[np.ndarray, np.ndarray]:
    """Labels and areas as computed before: OpenCV's statistics, a full relabelling."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        mask.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S
    )
    areas = stats[:, cv2.CC_STAT_AREA]
    keep = np.zeros(n, dtype=bool)
    keep[1:] = areas[1:] >= min_area
    remap = np.zeros(n, dtype=np.int32)
    remap[keep] = np.arange(1, keep.sum() + 1, dtype=np.int32)
    return remap[labels], areas[keep].astype(np.float64)


def test_labelling_equals_the_earlier_full_frame_relabelling():
    rng = np.random.default_rng(7)
    for mask in random_masks(rng):
        for min_area in (1, 3, 6):
            want, want_area = earlier_labels(mask, min_area)
            labels, area, idx, lab = _label_components(mask, min_area)
            np.testing.assert_array_equal(labels, want)
            np.testing.assert_array_equal(area, want_area)
            np.testing.assert_array_equal(idx, np.flatnonzero(want))
            np.testing.assert_array_equal(lab, want.ravel()[idx])


def test_grown_sums_equal_the_earlier_float_dilation():
    rng = np.random.default_rng(8)
    for mask in random_masks(rng):
        labels, area, idx, lab = _label_components(mask, 1)
        m = len(area)
        values = rng.random(mask.shape).astype(np.float32)
        for margin in (1, 2, 3):
            size = 2 * margin + 1
            grown = cv2.dilate(labels.astype(np.float32), np.ones((size, size), np.uint8))
            region = np.where(labels > 0, labels, grown.astype(np.int32)).ravel()
            sel = np.flatnonzero(region)
            want = np.bincount(
                region[sel], weights=values.ravel()[sel].astype(np.float64), minlength=m + 1
            )
            np.testing.assert_array_equal(_grown_sums(labels, idx, lab, m, values, margin), want)


def earlier_kmeans(rc, wt, k, iterations, init):
    """One component's weighted k-means as written before the batching (a loop per cluster)."""
    w = np.maximum(wt, 1e-12)
    if init is not None and len(init) == k:
        centres = np.array(init, dtype=np.float64)
    else:
        mean = (rc * w[:, None]).sum(0) / w.sum()
        d = rc - mean
        evals, evecs = np.linalg.eigh((d * w[:, None]).T @ d / w.sum())
        axis = evecs[:, -1] * np.sqrt(max(evals[-1], 1e-6))
        centres = mean + np.linspace(-1.0, 1.0, k)[:, None] * axis[None, :]
    owner = np.zeros(len(rc), dtype=np.int64)
    for iteration in range(iterations):
        new = np.argmin(((rc[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
        if np.array_equal(new, owner) and iteration > 0:
            break
        owner = new
        for j in range(k):
            if (owner == j).any():
                sel = owner == j
                centres[j] = (rc[sel] * w[sel, None]).sum(0) / w[sel].sum()
    return owner


def test_batched_kmeans_gives_each_components_own_kmeans():
    rng = np.random.default_rng(10)
    pts, wts, groups, ks, inits = [], [], [], [], []
    for g in range(40):
        k = int(rng.integers(2, 5))
        centre = rng.uniform(0, 500, 2)
        rc = np.round(centre + rng.normal(0, rng.uniform(1, 4), (int(rng.integers(k, 60)), 2)))
        pts.append(rc)
        wts.append(rng.uniform(0, 1, len(rc)) * (g % 7 != 0))  # some all-zero weights
        groups.append(np.full(len(rc), g))
        ks.append(k)
        inits.append(rc[rng.choice(len(rc), k, replace=False)] if g % 2 else None)
    rc, wt, group = np.concatenate(pts), np.concatenate(wts), np.concatenate(groups)
    for iterations in (1, 3, 10):
        owner = _batched_kmeans(rc, wt, group, np.array(ks), iterations, inits)
        for g in range(40):
            want = earlier_kmeans(pts[g], wts[g], ks[g], iterations, inits[g])
            np.testing.assert_array_equal(owner[group == g], want)


def test_extraction_on_the_seed_box_equals_the_whole_frames():
    rng = np.random.default_rng(9)
    n_markers = n_split = 0
    for trial in range(12):
        h, w = 180 + trial, 200 + 3 * trial
        weights = np.zeros((h, w), np.float32)
        for _ in range(rng.integers(0, 25)):  # markers, some touching (split), some tiny
            r, c = rng.integers(0, h), rng.integers(0, w)
            rr, cc = np.ogrid[:h, :w]
            blob = np.exp(-((rr - r) ** 2 + ((cc - c) / rng.uniform(1, 3)) ** 2) / 4.0)
            weights += (rng.uniform(0.5, 2.0) * blob).astype(np.float32)
        weights += rng.uniform(0, 0.05, (h, w)).astype(np.float32)
        prob = np.clip(weights, 0, 1).astype(np.float32)
        density = (weights / max(float(weights.sum()), 1.0) * 10).astype(np.float32)
        mask = prob > 0.3
        for dens in (density, None):
            opts = ExtractOptions() if trial % 2 else ExtractOptions().scaled(1.4)
            want = extract_marker_pixels(mask, weights, prob, dens, opts)
            box = seed_box(mask, box_margin(opts))
            origin = (box[0].start, box[1].start)
            assert origin[0] % 2 == 0 and origin[1] % 2 == 0
            d = None if dens is None else dens[box]
            got = extract_marker_pixels(mask[box], weights[box], prob[box], d, opts, origin)
            np.testing.assert_array_equal(got[0], want[0])  # centres in the frame's pixels
            np.testing.assert_array_equal(got[1], want[1])
            np.testing.assert_array_equal(got[2], want[2])
            np.testing.assert_array_equal(got[3], want[3][box])  # labels in the same order
            inside = np.zeros_like(mask)
            inside[box] = True
            assert not (mask & ~inside).any()  # the box holds every seed
            n_markers += len(want[0])
            n_split += len(want[0]) - (cv2.connectedComponents(mask.view(np.uint8))[0] - 1)
    assert n_markers > 50 and n_split > 0  # markers found, and some components split


# ---------------------------------------------------------------------- buffers


def test_detections_never_alias_the_reused_buffers(frames):
    det = MarkerDetector.load(fallback=False)
    a, b = frames["plain"][0], frames["plain"][1]
    first = det.detect(a, CARM)
    uv, prob = first.uv.copy(), first.probability.copy()
    other = det.detect(b, CARM)
    assert len(other) != len(first) or not np.allclose(other.uv, first.uv)
    np.testing.assert_array_equal(first.uv, uv)  # untouched by the next frame
    np.testing.assert_array_equal(first.probability, prob)
    again = det.detect(a, CARM)
    np.testing.assert_array_equal(again.uv, uv)


def test_a_workspace_is_lent_to_one_call_at_a_time():
    ws = Workspace()
    with ws.borrow() as held:
        assert held is ws
        with ws.borrow() as second:
            assert second is None  # a concurrent call allocates its own arrays
        arr = held.get("x", (4, 5))
        assert held.get("x", (4, 5)) is arr
        assert held.get("x", (5, 5)) is not arr
        assert held.get("x", (5, 5), np.float64).dtype == np.float64
    with ws.borrow() as again:
        assert again is ws


if __name__ == "__main__":
    record(Path(sys.argv[1]) if len(sys.argv) > 1 else RECORDING)
