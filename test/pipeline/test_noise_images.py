"""Pure-noise images through the detector and the instantiation: nothing gets published.

Issue #19: 50 of 56 noise frames in a soak once produced 120-170 "markers" and 1-3
published segments. Here 100 noise images of four kinds (Gaussian, uniform, salt and
pepper, smooth blobs on a flat field), seeded, go through what the graph does per frame:
the shipped ONNX detector, the segmentation node's ``max_markers`` refusal (its default,
200) and ``Instantiator.solve``. A frame may end in a documented error or with segments
none of which is ``ok`` or ``ambiguous`` (only those are published).
"""

from __future__ import annotations

import numpy as np
import pytest

from stent_instantiation import Instantiator, MarkerDetector
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.pose.status import SegmentStatus

#: The segmentation node's default refusal threshold (nodes/marker_segmentation.py).
MAX_MARKERS = 200
PUBLISHED = (SegmentStatus.OK, SegmentStatus.AMBIGUOUS)


def _noise_image(kind: int, rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    h, w = shape
    if kind == 0:
        return rng.normal(30000, 3000, shape).clip(0, 65535).astype(np.uint16)
    if kind == 1:
        return rng.integers(0, 65536, shape, dtype=np.uint16)
    if kind == 2:
        img = np.full(shape, 20000, np.uint16)
        flips = rng.random(shape)
        img[flips < 0.02] = 0
        img[flips > 0.98] = 65535
        return img
    img = rng.normal(20000, 500, shape)
    for u, v in rng.integers(2, [w - 3, h - 3], (int(rng.integers(40, 160)), 2)):
        img[v - 2 : v + 3, u - 2 : u + 3] += rng.uniform(2000, 9000)
    return img.clip(0, 65535).astype(np.uint16)


@pytest.mark.slow
def test_no_noise_image_publishes_a_segment(carm, design) -> None:
    detector = MarkerDetector.load()
    solver = Instantiator(design, carm)
    rng = np.random.default_rng(19)
    shape = (carm.image_size_px[1], carm.image_size_px[0])
    published, outcomes = 0, {"too many markers": 0, "error": 0, "nothing published": 0}
    for k in range(100):
        det = detector.detect(_noise_image(k % 4, rng, shape), carm)
        if len(det.uv) > MAX_MARKERS:
            outcomes["too many markers"] += 1
            continue
        try:
            result = solver.solve(det.uv, scores=det.score)
        except StentInstantiationError:
            outcomes["error"] += 1
            continue
        n = sum(s.status in PUBLISHED for s in result.segments)
        published += n
        outcomes["nothing published"] += n == 0
    assert published == 0, outcomes
    assert sum(outcomes.values()) == 100
