"""The shapes network's training: shape targets, the shape loss, a tiny run, the export."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from stent_instantiation.detect import MarkerDetector  # noqa: E402
from stent_instantiation.geometry.design import load_design  # noqa: E402
from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES  # noqa: E402
from stent_instantiation.io.resources import resolve_design  # noqa: E402
from stent_instantiation.sim.simulator import DISTRACTOR_LABEL_BASE  # noqa: E402
from stent_instantiation.train.data import (  # noqa: E402
    CODED_GRAFTS,
    AugmentOptions,
    FrameCache,
    FrameConditions,
    FrameSource,
    marker_shape_maps,
    render_frames,
)
from stent_instantiation.train.losses import shape_loss, weighted_ce  # noqa: E402
from stent_instantiation.train.models import FastMarkerUNet, FastUNetConfig  # noqa: E402
from stent_instantiation.train.train_cli import _parse  # noqa: E402
from stent_instantiation.train.train_unet import train_step  # noqa: E402


def test_marker_shape_maps_follow_the_label_mask() -> None:
    design = load_design(resolve_design("fenestrated_coded"))
    lm = np.array([[0, 1, 2, 3], [4, 5, 6, 7], [DISTRACTOR_LABEL_BASE, 11, 0, 25]], np.uint16)
    shapes, per_marker = marker_shape_maps(design, lm, np.array([0, 1, 2, 3, 4, 0]))
    ids = np.array(design.marker_shape_ids)
    expected = np.zeros(lm.shape, np.uint8)
    for (r, c), v in np.ndenumerate(lm):
        if 0 < v < DISTRACTOR_LABEL_BASE:
            expected[r, c] = 1 + ids[(v - 1) % 5]
    np.testing.assert_array_equal(shapes, expected)
    assert per_marker.tolist() == [ids[t] for t in (0, 1, 2, 3, 4, 0)]


def test_shape_loss_is_the_marker_pixels_cross_entropy() -> None:
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 5, 4, 4, generator=g)
    shapes = torch.zeros(2, 4, 4, dtype=torch.int64)
    shapes[0, 1, 2] = 3  # class 2
    shapes[1, 0, 0] = 1  # class 0
    logp = torch.log_softmax(logits, dim=1)
    expected = -(logp[0, 2, 1, 2] + logp[1, 0, 0, 0]) / 2
    assert float(shape_loss(logits, shapes)) == pytest.approx(float(expected), rel=1e-6)
    assert float(shape_loss(logits, torch.zeros_like(shapes))) == 0.0


def test_shapes_command_line_selects_the_coded_grafts() -> None:
    cfg, _ = _parse(["--out", "x", "--shapes", "--shape-weight", "2"])
    assert cfg.shapes and cfg.shape_weight == 2.0
    assert cfg.conditions.grafts == CODED_GRAFTS
    plain, _ = _parse(["--out", "x"])
    assert not plain.shapes and plain.conditions.grafts == ("iliac", "fenestrated", "thoracic")


def test_tiny_shapes_training_lowers_the_shape_loss_and_exports(tmp_path) -> None:
    torch.manual_seed(0)
    torch.set_num_threads(2)
    rng = np.random.default_rng(0)
    source = FrameSource(FrameConditions(grafts=("thoracic_coded",), p_motion=0.0))
    frames = render_frames(source, rng, 2, log=None)
    assert frames[0].shapes is not None and frames[0].shapes.max() > 1
    cache = FrameCache(frames, AugmentOptions(crop_px=64, p_near_marker=1.0, near_jitter_px=8))
    # batch_with_shapes draws the same crops as batch.
    x0, lab0, _ = cache.batch(np.random.default_rng(3), 4)
    x1, lab1, _, sh1 = cache.batch_with_shapes(np.random.default_rng(3), 4)
    np.testing.assert_array_equal(x0, x1)
    np.testing.assert_array_equal(lab0, lab1)
    assert np.array_equal(sh1 > 0, lab1 == 1)  # shape targets exactly on marker pixels
    x, lab, dens, sh = cache.batch_with_shapes(rng, 8)
    xt, tt, dt = (
        torch.from_numpy(x),
        torch.from_numpy((lab == 1).astype(np.float32)),
        torch.from_numpy(dens),
    )
    st = torch.from_numpy(sh.astype(np.int64))
    k = len(MARKER_SHAPES)
    net = FastMarkerUNet(FastUNetConfig(widths=(8, 12, 16), out_channels=2 + k, in_channels=2))
    opt = torch.optim.AdamW(net.parameters(), lr=1e-2)
    losses = [train_step(net, opt, xt, tt, dt, weighted_ce, 1.0, None, st)[2] for _ in range(40)]
    assert np.mean(losses[-5:]) < 0.6 * np.mean(losses[:5])
    pytest.importorskip("onnx")
    from stent_instantiation.train.export import export_onnx

    path = export_onnx(
        net,
        tmp_path / "tiny_shapes.onnx",
        stride=net.stride,
        threshold=0.5,
        shape_names=MARKER_SHAPES,
    )
    det = MarkerDetector.load(path)
    assert det.has_shapes and det.shape_names == MARKER_SHAPES
    d = det.detect(frames[0].image)
    assert d.shape_probs is not None and d.shape_probs.shape == (len(d), k)
    np.testing.assert_allclose(d.shape_probs.sum(axis=1), 1.0, atol=1e-9)
    doc = json.loads(json.dumps(d.to_json()))
    assert doc["shape_names"] == list(MARKER_SHAPES)
    if len(d):
        assert set(doc["markers"][0]["shape_probs"]) == set(MARKER_SHAPES)
    with pytest.raises(ValueError, match="output channels"):
        export_onnx(net, tmp_path / "bad.onnx", stride=net.stride, shape_names=("a", "b"))


def test_warm_start_reproduces_the_shipped_model() -> None:
    import onnxruntime as ort

    from stent_instantiation.io.resources import DEFAULT_MODEL_PATH
    from stent_instantiation.train.warm_start import keep_frozen_batch_norm, warm_start

    k = len(MARKER_SHAPES)
    net = FastMarkerUNet(
        FastUNetConfig(widths=(16, 24, 32, 48, 64), in_channels=2, out_channels=2 + k)
    )
    warm_start(net, DEFAULT_MODEL_PATH)
    x = np.random.default_rng(0).normal(size=(1, 2, 96, 128)).astype(np.float32)
    prob, dens = ort.InferenceSession(str(DEFAULT_MODEL_PATH)).run(
        ["probability", "density"], {"image": x}
    )
    net.train()
    keep_frozen_batch_norm(net)  # as train_step does: batch norms stay frozen
    with torch.no_grad():
        y = net(torch.from_numpy(x))
    np.testing.assert_allclose(torch.sigmoid(y[:, :1]).numpy(), prob, atol=1e-5)
    np.testing.assert_allclose(torch.relu(y[:, 1:2]).numpy() / (2 * np.pi), dens, atol=1e-5)
    assert y.shape[1] == 2 + k
    with pytest.raises(ValueError, match="convolutions"):
        warm_start(
            FastMarkerUNet(FastUNetConfig(widths=(8, 12), in_channels=2)), DEFAULT_MODEL_PATH
        )
