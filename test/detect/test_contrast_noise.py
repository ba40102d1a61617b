"""The contrast channel's noise level: ``"mad"`` (shipped) and ``"diff"`` (texture-proof)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stent_instantiation.detect import MarkerDetector, network_input
from stent_instantiation.errors import DetectionError
from stent_instantiation.io.resources import DEFAULT_MODEL_PATH


def _frames() -> tuple[np.ndarray, np.ndarray]:
    """A noisy flat frame with one bright marker, and the same with texture added."""
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.02, (256, 256)).astype(np.float32)
    plain = noise.copy()
    plain[128:131, 128:131] += 0.4  # the marker
    texture = np.zeros_like(plain)
    for _ in range(2000):  # 3-6 px soft blobs, a busy anatomy-like texture
        u, v = rng.integers(0, 256, 2)
        cv2.circle(texture, (int(u), int(v)), int(rng.integers(2, 4)), 0.1, -1)
    texture = cv2.GaussianBlur(texture, (0, 0), 2.0)
    texture[120:140, 120:140] = 0.0  # none near the marker
    return plain, plain + texture


@pytest.mark.parametrize("bad", ["MAD", "", "wavelet"])
def test_an_unknown_noise_mode_is_refused(bad) -> None:
    with pytest.raises(DetectionError, match="noise"):
        network_input(np.zeros((32, 32), np.float32), 2, noise=bad)


def test_texture_inflates_the_mad_noise_level_but_not_the_diff_one() -> None:
    plain, textured = _frames()
    peak = {}
    for mode in ("mad", "diff"):
        a = network_input(plain, 2, noise=mode)[0][1, 129, 129]
        b = network_input(textured, 2, noise=mode)[0][1, 129, 129]
        peak[mode] = b / a
    assert peak["mad"] < 0.8  # the marker sinks in the channel when texture is added
    assert 0.9 < peak["diff"] < 1.1  # it keeps its height


def test_diff_mode_is_the_documented_estimate_on_white_noise() -> None:
    """On white noise the differences' MAD / sqrt 2 is the noise sigma itself."""
    from stent_instantiation.detect.preprocessing import CONTRAST_SCALE, DIFF_NOISE_SCALE

    rng = np.random.default_rng(1)
    x = rng.normal(0.0, 0.02, (512, 512)).astype(np.float32)
    inp, bg = network_input(x, 2, noise="diff")
    c = x - bg
    med = np.median(c[::4, ::4])
    # channel 1 = (c - med) / sigma * CONTRAST_SCALE, sigma = DIFF_NOISE_SCALE * 0.02
    ratio = (c - med) * CONTRAST_SCALE / inp[1]
    sigma = float(np.median(ratio[np.abs(inp[1]) > 0.05]))
    assert sigma == pytest.approx(DIFF_NOISE_SCALE * 0.02, rel=0.05)


def test_the_detector_takes_the_mode_from_the_model_metadata(tmp_path) -> None:
    onnx = pytest.importorskip("onnx")
    from stent_instantiation.train.onnx_metadata import set_metadata

    assert MarkerDetector.load(fallback=False).contrast_noise == "mad"  # shipped: absent
    for value, ok in (("diff", True), ("bogus", False)):
        proto = onnx.load(str(DEFAULT_MODEL_PATH))
        set_metadata(proto, {"contrast_noise": value})
        path = tmp_path / f"{value}.onnx"
        path.write_bytes(proto.SerializeToString())
        if ok:
            assert MarkerDetector.load(path, fallback=False).contrast_noise == "diff"
        else:
            with pytest.raises(DetectionError, match="contrast_noise"):
                MarkerDetector.load(path, fallback=False)
