"""Shape-coded markers in the simulator, their synthetic detections and shape evidence."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stent_instantiation.geometry.carm import load_carm, project_points
from stent_instantiation.geometry.design import load_design
from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.sim.deployment import DeploymentParams
from stent_instantiation.sim.detections import match_detections, synthetic_detections
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.shape_evidence import (
    DEFAULT_SHAPE_CONFUSION,
    synthetic_shape_probs,
)
from stent_instantiation.sim.simulator import RenderOptions, Simulator


@pytest.fixture(scope="module")
def coded_frames():
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    design = load_design(resolve_design("thoracic_coded"))
    sim = Simulator(design, carm, render_options=RenderOptions(background="none", noise=False))
    rng = np.random.default_rng(4)
    scene = sim.scene(rng, params=DeploymentParams.rigid(roll_deg=5.0, tilt_deg=3.0))
    views = [carm.with_angles(a, 0.0) for a in (-90.0, -60.0, -30.0, 0.0, 30.0, 60.0, 90.0)]
    return design, scene, [(v, sim.render(scene, v, None)) for v in views]


@pytest.fixture(scope="module")
def coded_frame(coded_frames):
    design, scene, frames = coded_frames
    view, frame = frames[3]
    return design, scene, view, frame


def test_coded_label_regions_match_the_projected_shapes(coded_frame) -> None:
    design, scene, view, frame = coded_frame
    R_ci, t_ci = view.camera_from_isocenter()
    h, w = frame.label_mask.shape
    checked = {s: 0 for s in MARKER_SHAPES}
    for k, solid in enumerate(scene.mesh.markers):
        region = frame.label_mask == k + 1
        uv = project_points(solid.vertices @ R_ci.T + t_ci, view)
        if not region.any() or np.any(uv < 2) or np.any(uv > [w - 3, h - 3]):
            continue
        rows, cols = np.nonzero(region)
        # The region is the pixels the projected solid touches: its extent is the
        # projected extent of the box corners plus at most one partial pixel each side.
        span_uv = np.ptp(uv, axis=0)
        for extent, span in ((np.ptp(cols) + 1, span_uv[0]), (np.ptp(rows) + 1, span_uv[1])):
            assert span - 0.05 <= extent <= span + 2.0
        checked[design.markers[solid.type].shape] += 1
    assert all(n >= 3 for n in checked.values()), checked


def test_face_on_ring_has_a_hole_and_dot_is_smallest(coded_frames) -> None:
    design, scene, frames = coded_frames
    areas: dict[str, list[int]] = {s: [] for s in MARKER_SHAPES}
    holes = 0
    for view, frame in frames:
        holes += _face_on_checks(design, scene, view, frame, areas)
    assert holes >= 1
    assert max(areas["dot"]) < min(min(areas[s]) for s in ("bar", "ring", "l", "cross"))


def _face_on_checks(design, scene, view, frame, areas) -> int:
    """Collect face-on marker areas; assert face-on rings have holes; count them."""
    R_ci, _ = view.camera_from_isocenter()
    axes = np.einsum("ij,mkj->mki", R_ci, scene.deployment.marker_axes().reshape(-1, 3, 3))
    holes = 0
    for k, solid in enumerate(scene.mesh.markers):
        region = (frame.label_mask == k + 1).astype(np.uint8)
        if not region.any():
            continue
        shape = design.markers[solid.type].shape
        face_on = abs(axes[k, 0, 2]) > 0.9  # radial axis along the view direction
        if face_on:
            areas[shape].append(int(region.sum()))
        if shape == "ring" and face_on:
            filled = region.copy()
            contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(filled, contours, -1, 1, thickness=-1)
            assert filled.sum() > region.sum()  # the ring's hole is background
            holes += 1
    return holes


def test_plain_design_has_plain_markers() -> None:
    plain = load_design(resolve_design("thoracic"))
    assert plain.plain_markers and plain.marker_shapes == ("bar",) * 5


def test_synthetic_detections_carry_the_true_shape() -> None:
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    design = load_design(resolve_design("fenestrated_coded"))
    sim = Simulator(design, carm, SceneOptions("paper", distractors=True))
    rng = np.random.default_rng(0)
    scene = sim.scene(rng)
    markers = scene.deployment.marker_positions
    a = synthetic_detections(
        markers, carm, np.random.default_rng(1), 0.3, scene.distractor_positions, merge_px=3.0
    )
    b = synthetic_detections(
        markers,
        carm,
        np.random.default_rng(1),
        0.3,
        scene.distractor_positions,
        merge_px=3.0,
        marker_shapes=design.marker_shape_ids,
    )
    np.testing.assert_array_equal(a.uv, b.uv)  # no extra random numbers
    assert np.all(a.shape_index[a.labels[:, 0] >= 0] == 0)  # default: every type a bar
    ids = np.asarray(design.marker_shape_ids)
    for det in range(len(b.uv)):
        types = np.argwhere(b.gt == det)[:, 1]
        expected = ids[types.min()] if len(types) else -1
        assert b.shape_index[det] == expected
    assert np.array_equal(b.shape_index == -1, b.labels[:, 0] == -1)
    assert np.count_nonzero(b.shape_index == -1) > 0  # the distractors
    with pytest.raises(ValueError, match="one shape per marker type"):
        synthetic_detections(markers, carm, rng, 0.3, marker_shapes=(0, 1))


def test_match_detections_shape_index() -> None:
    markers_uv = np.array([[[10.0, 10.0], [50.0, 50.0], [10.5, 10.0]]])
    uv = np.array([[10.2, 10.0], [50.0, 50.2], [200.0, 200.0]])
    m = match_detections(uv, markers_uv, 2.0, marker_shapes=(4, 2, 1))
    # det 0 explains types 0 and 2: the lower type's shape (4); det 2 none.
    assert m.shape_index.tolist() == [4, 2, -1]


def test_synthetic_shape_probs_sum_to_one_and_favour_the_truth() -> None:
    rng = np.random.default_rng(7)
    truth = np.repeat(np.arange(-1, 5), 3000)
    diagonal = np.full((5, 5), 0.05) + 0.75 * np.eye(5)  # each shape read right 80 %
    p = synthetic_shape_probs(truth, rng, diagonal)
    assert p.shape == (len(truth), len(MARKER_SHAPES)) and p.dtype == np.float64
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(p >= 0)
    for s in range(5):
        mean = p[truth == s].mean(axis=0)
        assert mean.argmax() == s and mean[s] > 2 * np.delete(mean, s).max()
    flat = p[truth == -1].mean(axis=0)
    assert flat.max() - flat.min() < 0.03  # no shape favoured for a non-marker
    again = synthetic_shape_probs(truth, np.random.default_rng(7), diagonal)
    np.testing.assert_array_equal(p, again)


def test_default_shape_evidence_reproduces_the_measured_confusion() -> None:
    rng = np.random.default_rng(8)
    truth = np.repeat(np.arange(5), 4000)
    p = synthetic_shape_probs(truth, rng)
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-12)
    read = p.argmax(axis=1)
    conf = np.array([np.bincount(read[truth == s], minlength=5) / 4000 for s in range(5)])
    rows = DEFAULT_SHAPE_CONFUSION / DEFAULT_SHAPE_CONFUSION.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(conf, rows, atol=0.025)
    # The detector's mean probability of its top shape (0.919 on held-out frames).
    assert p.max(axis=1).mean() == pytest.approx(0.919, abs=0.03)


def test_synthetic_shape_probs_custom_confusion_and_errors() -> None:
    rng = np.random.default_rng(0)
    always_ring = np.zeros((5, 5))
    always_ring[:, 2] = 1.0
    p = synthetic_shape_probs(np.zeros(500, int), rng, always_ring)
    assert np.all(p.argmax(axis=1) == 2) or np.mean(p.argmax(axis=1) == 2) > 0.95
    with pytest.raises(ValueError, match="confusion"):
        synthetic_shape_probs(np.zeros(3, int), rng, np.ones((2, 3)))
    with pytest.raises(ValueError, match="shape_index"):
        synthetic_shape_probs(np.array([5]), rng)
    assert synthetic_shape_probs(np.zeros(0, int), rng).shape == (0, 5)
