"""Shape-coded markers: the shapes' boxes, the design field ``shape``, the coded designs."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from stent_instantiation.errors import DesignError
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.geometry.marker_shapes import (
    MARKER_SHAPES,
    SHAPE_SIZES_MM,
    shape_boxes,
    shape_index,
    shape_parts,
)
from stent_instantiation.geometry.mesh import build_mesh, marker_boxes
from stent_instantiation.io.resources import resolve_design
from stent_instantiation.io.yaml_file import read_yaml

CODED = ("iliac_coded", "fenestrated_coded", "thoracic_coded")


def _box_volume(corners: np.ndarray) -> float:
    return float(np.prod(np.ptp(corners, axis=0)))


def test_shape_names_and_ids() -> None:
    assert MARKER_SHAPES == ("bar", "dot", "ring", "l", "cross")
    assert [shape_index(s) for s in MARKER_SHAPES] == [0, 1, 2, 3, 4]
    for size in SHAPE_SIZES_MM.values():
        assert 1.0 <= max(size[:2]) <= 3.0  # real radiopaque markers are 1-3 mm


@pytest.mark.parametrize("size", [(3.0, 1.0, 0.5), (2.0, 1.0, 0.4), (1.7, 0.9, 0.3)])
def test_bar_is_todays_box_exactly(size) -> None:
    centers = np.array([[3.0, 4.0, 10.0], [-15.0, 0.5, 77.0]])
    today = marker_boxes(centers, size)
    theta = np.arctan2(centers[:, 1], centers[:, 0])
    axes = np.stack(
        [
            np.column_stack([np.cos(theta), np.sin(theta), np.zeros(2)]),
            np.column_stack([-np.sin(theta), np.cos(theta), np.zeros(2)]),
            np.tile([0.0, 0.0, 1.0], (2, 1)),
        ],
        axis=1,
    )
    local = shape_boxes("bar", size)  # (1, 8, 3) as (axial, circ, radial)
    assert local.shape == (1, 8, 3)
    rebuilt = centers[:, None, :] + np.einsum("vk,mkd->mvd", local[0][:, ::-1], axes)
    assert np.array_equal(rebuilt, today)  # bit-identical


@pytest.mark.parametrize("shape", MARKER_SHAPES)
def test_shapes_fill_their_size_without_overlap(shape) -> None:
    size = SHAPE_SIZES_MM[shape]
    boxes = shape_boxes(shape, size)
    expected_k = {"bar": 1, "dot": 1, "ring": 4, "l": 2, "cross": 3}[shape]
    assert boxes.shape == (expected_k, 8, 3)
    allc = boxes.reshape(-1, 3)
    np.testing.assert_allclose(np.ptp(allc, axis=0), size, atol=1e-12)
    # The boxes' common (volume) centroid is the marker centre.
    vols = np.array([_box_volume(b) for b in boxes])
    centroid = (vols[:, None] * boxes.mean(axis=1)).sum(axis=0) / vols.sum()
    np.testing.assert_allclose(centroid, 0.0, atol=1e-12)
    if shape != "l":  # symmetric shapes: the bounding box is centred too
        np.testing.assert_allclose(allc.min(axis=0) + allc.max(axis=0), 0.0, atol=1e-12)
    # Pairwise disjoint interiors: the overlap of any two boxes has zero volume.
    lo, hi = boxes.min(axis=1), boxes.max(axis=1)
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            overlap = np.clip(np.minimum(hi[i], hi[j]) - np.maximum(lo[i], lo[j]), 0, None)
            assert np.prod(overlap) < 1e-12
    # Volume against an independent count on a fine grid of the bounding box.
    lo_all = allc.min(axis=0)
    g = [lo_all[i] + np.linspace(0, s, 61)[:-1] + s / 120 for i, s in enumerate(size)]
    pts = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
    inside = np.zeros(len(pts), bool)
    for b in boxes:
        inside |= np.all((pts >= b.min(0)) & (pts <= b.max(0)), axis=1)
    vol = sum(_box_volume(b) for b in boxes)
    assert inside.mean() * np.prod(size) == pytest.approx(vol, rel=0.05)
    if shape == "ring":  # the centre is the hole
        assert not np.any(np.all((boxes.min(1) < 0) & (boxes.max(1) > 0), axis=1))
    if shape in ("bar", "dot", "cross"):
        assert np.any(np.all((boxes.min(1) <= 0) & (boxes.max(1) >= 0), axis=1))


def test_shape_parts_match_boxes() -> None:
    centers, halves = shape_parts("cross", (2.5, 2.5, 0.5))
    boxes = shape_boxes("cross", (2.5, 2.5, 0.5))
    np.testing.assert_allclose(boxes.mean(axis=1), centers, atol=1e-12)
    np.testing.assert_allclose(np.ptp(boxes, axis=1) / 2, halves, atol=1e-12)


def test_unknown_shape_names_field_and_value() -> None:
    with pytest.raises(DesignError, match=r"shape.*'star'.*bar, dot, ring, l, cross"):
        shape_boxes("star", (1.0, 1.0, 1.0))
    with pytest.raises(DesignError, match="size_mm"):
        shape_boxes("ring", (1.0, -1.0, 1.0))


def _doc(name: str = "fenestrated") -> dict:
    return copy.deepcopy(read_yaml(resolve_design(name), DesignError, "design"))


def test_design_parses_shape_and_size() -> None:
    doc = _doc()
    doc["markers"][1]["shape"] = "ring"
    doc["markers"][2]["shape"] = "dot"
    doc["markers"][2]["size_mm"] = [1.0, 1.5, 0.6]
    d = Design.from_dict(doc)
    assert d.marker_shapes == ("bar", "ring", "dot", "bar", "bar")
    assert d.marker_shape_ids == (0, 2, 1, 0, 0)
    assert not d.shape_coded  # two types share "bar"
    assert not d.plain_markers
    assert d.marker_shape_size(2) == (1.0, 1.5, 0.6)
    assert d.marker_shape_size(1) == SHAPE_SIZES_MM["ring"]
    assert d.marker_shape_size(0) == d.marker_size_mm
    summary = d.to_summary()
    assert [m["shape"] for m in summary["segments"][0]["markers"]] == list(d.marker_shapes)
    assert summary["shape_coded"] is False


@pytest.mark.parametrize(
    ("entry", "words"),
    [
        ({"shape": "star"}, ["markers[0].shape", "'star'", "bar, dot, ring, l, cross"]),
        ({"shape": 3}, ["markers[0].shape", "3"]),
        ({"size_mm": [1.0, 1.0]}, ["markers[0].size_mm", "[axial, circumferential, radial]"]),
        ({"size_mm": [1.0, 0.0, 1.0]}, ["markers[0].size_mm[1]", "> 0"]),
        ({"size_mm": [1.0, 1.0, 1e9]}, ["markers[0].size_mm[2]"]),
        ({"colour": "red"}, ["markers[0]", "unknown key 'colour'"]),
    ],
)
def test_design_shape_errors(entry, words) -> None:
    doc = _doc()
    doc["markers"][0].update(entry)
    with pytest.raises(DesignError) as err:
        Design.from_dict(doc, source="x.yaml")
    for w in words:
        assert w in str(err.value)


@pytest.mark.parametrize("name", CODED)
def test_coded_designs_load_and_match_their_plain_twin(name) -> None:
    coded = load_design(resolve_design(name))
    plain = load_design(resolve_design(name.removesuffix("_coded")))
    assert coded.name == name
    assert coded.shape_coded and not plain.shape_coded and plain.plain_markers
    assert sorted(coded.marker_shapes) == sorted(MARKER_SHAPES)
    np.testing.assert_array_equal(coded.all_markers(), plain.all_markers())
    assert [(m.type, m.angle_rad, m.height_mm) for m in coded.markers] == [
        (m.type, m.angle_rad, m.height_mm) for m in plain.markers
    ]
    assert coded.segments == plain.segments and coded.gaps_mm == plain.gaps_mm
    assert coded.holes == plain.holes and coded.marker_size_mm == plain.marker_size_mm
    mesh = build_mesh(coded)
    n_boxes = {"bar": 1, "dot": 1, "ring": 4, "l": 2, "cross": 3}
    for m in mesh.markers:
        k = n_boxes[coded.markers[m.type].shape]
        assert m.vertices.shape == (8 * k, 3) and m.faces.shape == (12 * k, 3)
        # Centred (volume centroid of its boxes) on the designed marker position.
        boxes = m.vertices.reshape(-1, 8, 3)
        vols = np.array([abs(np.linalg.det(b[[4, 2, 1]] - b[0])) for b in boxes])
        centroid = (vols[:, None] * boxes.mean(axis=1)).sum(axis=0) / vols.sum()
        np.testing.assert_allclose(centroid, m.center, atol=1e-9)
