"""The graft views (evaluation.graft_views): PNG size, colour mapping, projection, bad input."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.image import imread

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.evaluation.graft_views import (
    AP_VIEW,
    LATERAL_VIEW,
    DistanceScale,
    GraftViewError,
    TargetPath,
    View,
    face_distances,
    nice_vmax,
    painter_order,
    project,
    render_graft_views,
)


def tube(radius: float = 12.0, height: float = 100.0, rings: int = 26, sectors: int = 36):
    """An open-ended tube along z (mm): vertices (rings * sectors, 3) and faces."""
    a = np.linspace(0, 2 * np.pi, sectors, endpoint=False)
    z = np.linspace(0, height, rings)
    zz, aa = np.meshgrid(z, a, indexing="ij")
    v = np.stack([radius * np.cos(aa), radius * np.sin(aa), zz], axis=-1).reshape(-1, 3)
    faces = []
    for r in range(rings - 1):
        for s in range(sectors):
            i, j = r * sectors + s, r * sectors + (s + 1) % sectors
            faces += [[i, j, j + sectors], [i, j + sectors, i + sectors]]
    return v, np.array(faces)


def test_renders_a_png_of_the_requested_size_with_the_mesh_in_colour(tmp_path: Path) -> None:
    v, f = tube()
    rng = np.random.default_rng(0)
    d = rng.uniform(0, 3, len(v))
    path = np.array([[0.0, 0.0, 80.0], [0.0, -6.0, 90.0], [0.0, -12.0, 95.0]])
    out = render_graft_views(
        tmp_path / "sub" / "views.png",
        v,
        f,
        d,
        targets=[TargetPath("sma", path)],
        centerline_mm=np.stack([np.zeros(81), np.zeros(81), np.arange(81.0)], axis=1),
        title="test",
        size_px=(900, 500),
    )
    assert out == tmp_path / "sub" / "views.png"
    assert out.stat().st_size > 10_000
    img = imread(out)
    assert img.shape[:2] == (500, 900)
    # Something was drawn: plenty of non-white, non-grey (coloured) pixels.
    rgb = img[..., :3]
    coloured = np.ptp(rgb, axis=-1) > 0.15
    assert coloured.mean() > 0.02
    default = imread(render_graft_views(tmp_path / "default.png", v, f, d))
    assert default.shape[:2] == (760, 1100)


def test_a_distance_gets_its_colour_on_the_colour_bar() -> None:
    scale = DistanceScale(2.0)
    bar = scale.mappable()
    d = np.array([0.0, 0.25, 0.5, 1.0, 1.7, 2.0])
    np.testing.assert_allclose(scale.rgba(d), bar.to_rgba(d), atol=1e-12)
    np.testing.assert_allclose(scale.rgba(d), colormaps["viridis"](d / 2.0), atol=1e-12)
    # The ends of viridis: dark purple at 0, yellow at the top; beyond the top: clipped.
    np.testing.assert_allclose(scale.rgba(0.0)[:3], [0.267004, 0.004874, 0.329415], atol=1e-5)
    np.testing.assert_allclose(scale.rgba(2.0)[:3], [0.993248, 0.906157, 0.143936], atol=1e-5)
    np.testing.assert_allclose(scale.rgba(7.5), scale.rgba(2.0))
    np.testing.assert_allclose(scale.rgba(-1.0), scale.rgba(0.0))
    # Distinct distances get distinct colours (the map is not flat).
    assert len({tuple(c) for c in scale.rgba(d)}) == len(d)


def test_a_face_is_coloured_by_the_mean_of_its_vertices() -> None:
    faces = np.array([[0, 1, 2], [1, 2, 3]])
    d = np.array([0.0, 0.3, 0.6, 1.5])
    np.testing.assert_allclose(face_distances(faces, d), [0.3, 0.8])
    scale = DistanceScale(1.0)
    # A face whose vertices are all at distance x is drawn in x's colour on the bar.
    same = face_distances(np.array([[0, 1, 2]]), np.full(3, 0.42))
    np.testing.assert_allclose(scale.rgba(same)[0], scale.mappable().to_rgba(0.42))


def test_the_picture_carries_the_colour_of_the_distance(tmp_path: Path) -> None:
    # A flat square facing the AP viewer, every vertex 0.8 mm from the truth.
    v = np.array([[-10.0, 0, -10], [10, 0, -10], [10, 0, 10], [-10, 0, 10]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    out = render_graft_views(
        tmp_path / "flat.png", v, f, np.full(4, 0.8), views=[AP_VIEW], vmax_mm=2.0
    )
    px = (imread(out)[..., :3] * 255).round().astype(int).reshape(-1, 3)
    colours, counts = np.unique(px[np.ptp(px, axis=1) > 10], axis=0, return_counts=True)
    expected = np.round(DistanceScale(2.0).rgba(0.8)[:3] * 255)
    np.testing.assert_allclose(colours[np.argmax(counts)], expected, atol=2)


def test_nice_vmax_rounds_a_high_percentile_up() -> None:
    assert nice_vmax(np.array([0.2, 1.2]), percentile=100) == 1.5
    assert nice_vmax(np.array([0.2, 1.5]), percentile=100) == 1.5
    assert nice_vmax(np.zeros(3)) == 0.5
    d = np.r_[np.full(99, 1.0), 40.0]  # one far vertex does not set the scale
    assert nice_vmax(d) == 1.0


def test_views_are_the_clinical_ones_in_the_patient_frame() -> None:
    left, posterior, head = np.eye(3)  # LPS axes
    for view in (AP_VIEW, LATERAL_VIEW):
        assert np.isclose(np.linalg.det(view.rotation), 1.0)
        np.testing.assert_allclose(project(head[None], view)[0], [0, 1, 0])
    # AP as displayed: patient's left on the viewer's right, the viewer anterior.
    np.testing.assert_allclose(project(left[None], AP_VIEW)[0], [1, 0, 0])
    np.testing.assert_allclose(project(-posterior[None], AP_VIEW)[0], [0, 0, 1])
    # Left lateral: the viewer on the patient's left, posterior on the right.
    np.testing.assert_allclose(project(left[None], LATERAL_VIEW)[0], [0, 0, 1])
    np.testing.assert_allclose(project(posterior[None], LATERAL_VIEW)[0], [1, 0, 0])


def test_faces_are_drawn_far_to_near() -> None:
    # Three triangles at y = +5 (posterior: far in AP), 0 and -5 (anterior: near).
    tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 1]])
    v = np.vstack([tri + [0, 0, 0], tri + [0, -5, 0], tri + [0, 5, 0]])
    f = np.arange(9).reshape(3, 3)
    np.testing.assert_array_equal(painter_order(v, f, AP_VIEW), [2, 0, 1])


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"distance_mm": np.zeros(5)}, "distance_mm"),
        ({"distance_mm": -np.ones(4)}, "distance_mm"),
        ({"faces": np.array([[0, 1, 4]])}, "faces"),
        ({"faces": np.array([[0.0, 1.0, 2.0]])}, "faces"),
        ({"vertices_mm": np.zeros((4, 2))}, "vertices_mm"),
        ({"vertices_mm": np.full((4, 3), np.nan)}, "vertices_mm"),
        ({"targets": [TargetPath("renal", np.zeros((3, 2)))]}, "targets['renal'].path_mm"),
        ({"centerline_mm": np.zeros((0, 3))}, "centerline_mm"),
        ({"views": [View("skew", np.ones((3, 3)))]}, "views['skew'].rotation"),
        ({"vmax_mm": 0.0}, "vmax_mm"),
    ],
)
def test_bad_input_names_the_field(tmp_path: Path, change: dict, field: str) -> None:
    args = {
        "vertices_mm": np.eye(4, 3),
        "faces": np.array([[0, 1, 2], [1, 2, 3]]),
        "distance_mm": np.zeros(4),
    }
    args.update(change)
    kwargs = {
        k: args.pop(k) for k in list(args) if k not in ("vertices_mm", "faces", "distance_mm")
    }
    with pytest.raises(GraftViewError, match=re.escape(field)) as err:
        render_graft_views(
            tmp_path / "x.png", args["vertices_mm"], args["faces"], args["distance_mm"], **kwargs
        )
    assert isinstance(err.value, StentInstantiationError)
    assert not (tmp_path / "x.png").exists()
