"""Tests of the C-arm geometry model (stent_instantiation.geometry.carm)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from stent_instantiation.errors import CArmError, LimitError, PoseError
from stent_instantiation.geometry.carm import (
    PAPER_PRIMARY_ANGLES_DEG,
    CArm,
    load_carm,
    normalized_to_pixels,
    paper_views,
    pixels_to_normalized,
    project_points,
)

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "config" / "carm" / "flat_panel_512.yaml"

BASE = {
    "source_to_detector_mm": 1200.0,
    "source_to_isocenter_mm": 800.0,
    "pixel_spacing_mm": 0.5,
    "image_size_px": [640, 480],
}


def make(**changes: object) -> CArm:
    d = dict(BASE)
    d.update(changes)
    return CArm.from_dict(d, source="test.yaml")


# ----------------------------------------------------------------------------- file / intrinsics


def test_shipped_file_loads_with_documented_values() -> None:
    c = load_carm(SHIPPED)
    assert c.source_to_detector_mm == 1195.0
    assert c.source_to_isocenter_mm == 785.0
    assert c.pixel_spacing_mm == (396.0 / 512.0, 396.0 / 512.0)
    assert c.image_size_px == (512, 512)
    assert c.principal_point_px == (255.5, 255.5)
    assert (c.primary_angle_deg, c.secondary_angle_deg) == (0.0, 0.0)
    np.testing.assert_allclose(c.f_px, [1195.0 * 512 / 396] * 2)
    assert abs(c.f_px[0] - 1545.05) < 0.01
    assert c.source == str(SHIPPED)


def test_defaults_and_intrinsics() -> None:
    c = make()
    assert c.principal_point_px == (319.5, 239.5)
    assert c.primary_angle_deg == 0.0 and c.secondary_angle_deg == 0.0 and c.name is None
    assert c.pixel_spacing_mm == (0.5, 0.5)
    np.testing.assert_array_equal(c.K, [[2400.0, 0.0, 319.5], [0.0, 2400.0, 239.5], [0, 0, 1]])
    c2 = make(pixel_spacing_mm=[0.5, 0.25], principal_point_px=[300, 200.5], name="x")
    np.testing.assert_array_equal(c2.f_px, [2400.0, 4800.0])
    np.testing.assert_array_equal(c2.K, [[2400.0, 0.0, 300.0], [0.0, 4800.0, 200.5], [0, 0, 1]])
    assert c2.name == "x" and (c2.width, c2.height) == (640, 480)


def test_round_trip_dict_and_yaml(tmp_path: Path) -> None:
    c = make(pixel_spacing_mm=[0.5, 0.4], primary_angle_deg=-30, secondary_angle_deg=12.5)
    assert CArm.from_dict(c.to_dict()) == c
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(c.to_dict()))
    assert load_carm(p) == c
    shipped = load_carm(SHIPPED)
    assert CArm.from_dict(shipped.to_dict()) == shipped


BAD_CASES = [
    ({"focal_mm": 3}, "unknown key", "'focal_mm'"),
    ({"source_to_detector_mm": None}, "source_to_detector_mm", "None"),
    ({"source_to_detector_mm": -5}, "source_to_detector_mm", "-5"),
    ({"source_to_detector_mm": 0.0}, "source_to_detector_mm", "0.0"),
    ({"source_to_isocenter_mm": 1200.0}, "source_to_isocenter_mm", "1200.0"),
    ({"source_to_isocenter_mm": 1500}, "source_to_isocenter_mm", "1500"),
    ({"source_to_isocenter_mm": 0}, "source_to_isocenter_mm", "0"),
    ({"source_to_detector_mm": math.nan}, "source_to_detector_mm", "nan"),
    ({"source_to_isocenter_mm": math.inf}, "source_to_isocenter_mm", "inf"),
    ({"pixel_spacing_mm": [0.5, 0.5, 0.5]}, "pixel_spacing_mm", "[0.5, 0.5, 0.5]"),
    ({"pixel_spacing_mm": [0.5, -1]}, "pixel_spacing_mm[1]", "-1"),
    ({"pixel_spacing_mm": "0.5"}, "pixel_spacing_mm", "'0.5'"),
    ({"pixel_spacing_mm": True}, "pixel_spacing_mm", "True"),
    ({"image_size_px": [512]}, "image_size_px", "[512]"),
    ({"image_size_px": 512}, "image_size_px", "512"),
    ({"image_size_px": [512, 0]}, "image_size_px[1]", "0"),
    ({"image_size_px": [512.5, 512]}, "image_size_px[0]", "512.5"),
    ({"principal_point_px": [1, 2, 3]}, "principal_point_px", "[1, 2, 3]"),
    ({"principal_point_px": [700, 100]}, "principal_point_px[0]", "700"),
    ({"principal_point_px": [10, math.nan]}, "principal_point_px[1]", "nan"),
    ({"primary_angle_deg": 190}, "primary_angle_deg", "190"),
    ({"primary_angle_deg": "LAO 30"}, "primary_angle_deg", "'LAO 30'"),
    ({"secondary_angle_deg": -91}, "secondary_angle_deg", "-91"),
    ({"secondary_angle_deg": math.inf}, "secondary_angle_deg", "inf"),
    ({"name": 5}, "name", "5"),
]


@pytest.mark.parametrize(("changes", "key", "value"), BAD_CASES)
def test_validation_messages_name_file_key_and_value(changes: dict, key: str, value: str) -> None:
    with pytest.raises(CArmError) as exc:
        make(**changes)
    msg = str(exc.value)
    assert msg.startswith("test.yaml: ")
    assert key in msg
    assert value in msg


def test_missing_keys_and_non_mapping() -> None:
    d = dict(BASE)
    del d["pixel_spacing_mm"]
    del d["image_size_px"]
    with pytest.raises(CArmError, match=r"f\.yaml: missing required key\(s\) pixel_spacing_mm"):
        CArm.from_dict(d, source="f.yaml")
    with pytest.raises(CArmError, match=r"image_size_px"):
        CArm.from_dict(d, source="f.yaml")
    with pytest.raises(CArmError, match=r"f.yaml: a C-arm file must be a mapping"):
        CArm.from_dict([1, 2], source="f.yaml")  # type: ignore[arg-type]


def test_load_errors_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    with pytest.raises(CArmError, match=r"nope.yaml: cannot read"):
        load_carm(missing)
    bad = tmp_path / "bad.yaml"
    bad.write_text("source_to_detector_mm: [1, 2\n")
    with pytest.raises(CArmError, match=r"bad.yaml: not valid YAML"):
        load_carm(bad)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(CArmError, match=r"empty.yaml: the C-arm file is empty"):
        load_carm(empty)
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text(yaml.safe_dump({**BASE, "source_to_detector_mm": -1}))
    with pytest.raises(CArmError, match=r"wrong.yaml: source_to_detector_mm: must be > 0, got -1"):
        load_carm(wrong)


# ----------------------------------------------------------------------------- extrinsics


def test_ap_view_geometry_by_hand() -> None:
    c = make()  # f = 2400 px, principal point (319.5, 239.5), SOD 800
    R, t = c.camera_from_isocenter()
    np.testing.assert_array_equal(R, [[-1, 0, 0], [0, 0, -1], [0, -1, 0]])
    np.testing.assert_allclose(t, [0, 0, 800.0])
    np.testing.assert_allclose(c.source_position_mm, [0, 800.0, 0])  # posterior
    # The isocenter projects onto the principal point.
    uv = project_points(c.isocenter_to_camera(np.zeros((1, 3))), c)
    np.testing.assert_allclose(uv, [[319.5, 239.5]])
    # 10 mm to the patient's left: camera x = -10, z = 800 -> u = 319.5 - 2400 * 10 / 800.
    # 10 mm superior (head): camera y = -10 -> v = 239.5 - 30. 10 mm anterior (toward the
    # detector): z = 810, on the central ray.
    pts = np.array([[10.0, 0, 0], [0, 0, 10.0], [5.0, -10.0, 0]])
    uv = project_points(c.isocenter_to_camera(pts), c)
    np.testing.assert_allclose(uv[0], [319.5 - 30.0, 239.5])
    np.testing.assert_allclose(uv[1], [319.5, 239.5 - 30.0])
    np.testing.assert_allclose(uv[2], [319.5 - 2400 * 5 / 810, 239.5])
    assert uv[0, 0] < c.principal_point_px[0]  # patient-left at smaller u


def test_lao_rao_cran_directions() -> None:
    c = make()
    lao90 = c.with_angles(90, 0)
    np.testing.assert_allclose(lao90.detector_direction, [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(lao90.source_position_mm, [-800, 0, 0], atol=1e-12)
    np.testing.assert_allclose(lao90.camera_axes_in_isocenter()[:, 2], [1, 0, 0], atol=1e-15)
    rao90 = c.with_angles(-90, 0)
    np.testing.assert_allclose(rao90.detector_direction, [-1, 0, 0], atol=1e-15)
    cran30 = c.with_angles(0, 30)
    np.testing.assert_allclose(cran30.detector_direction, [0, -math.cos(0.5236), 0.5], atol=1e-4)
    caud = c.with_angles(0, -20)
    assert caud.detector_direction[2] < 0
    # General formula d = (sin a cos b, -cos a cos b, sin b), also = camera z axis.
    a, b = math.radians(37.0), math.radians(-14.0)
    g = c.with_angles(37.0, -14.0)
    d = [math.sin(a) * math.cos(b), -math.cos(a) * math.cos(b), math.sin(b)]
    np.testing.assert_allclose(g.detector_direction, d, atol=1e-15)
    np.testing.assert_allclose(g.camera_axes_in_isocenter()[:, 2], d, atol=1e-15)


@pytest.mark.parametrize(("a", "b"), [(0, 0), (90, 0), (-45, 20), (135, -60), (-180, 90)])
def test_extrinsics_are_rigid_and_invertible(a: float, b: float) -> None:
    c = make(primary_angle_deg=a, secondary_angle_deg=b)
    R, t = c.camera_from_isocenter()
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(t, [0, 0, 800.0], atol=1e-12)
    np.testing.assert_allclose(R @ c.source_position_mm + t, 0.0, atol=1e-12)  # focal spot
    Ri, ti = c.isocenter_from_camera()
    p = np.random.default_rng(1).normal(size=(6, 3)) * 50
    np.testing.assert_allclose((p @ R.T + t) @ Ri.T + ti, p, atol=1e-12)


def test_projection_matrix_equals_k_r_t() -> None:
    c = make(primary_angle_deg=25, secondary_angle_deg=-10, pixel_spacing_mm=[0.5, 0.45])
    rng = np.random.default_rng(2)
    pts = rng.uniform(-60, 60, size=(20, 3))
    M = c.projection_matrix()
    assert M.shape == (3, 4)
    h = np.hstack([pts, np.ones((20, 1))]) @ M.T
    uv_m = h[:, :2] / h[:, 2:]
    R, t = c.camera_from_isocenter()
    fx, fy = c.f_px
    cu, cv = c.principal_point_px
    manual = []
    for p in pts:
        X, Y, Z = R @ p + t
        manual.append([fx * X / Z + cu, fy * Y / Z + cv])
    np.testing.assert_allclose(uv_m, manual, rtol=0, atol=1e-9)
    np.testing.assert_allclose(project_points(c.isocenter_to_camera(pts), c), manual, atol=1e-9)


def test_pixels_normalized_round_trip_and_behind_points() -> None:
    c = make(pixel_spacing_mm=[0.5, 0.3], principal_point_px=[300.25, 250.75])
    uv = np.random.default_rng(3).uniform(0, 640, size=(50, 2))
    xy = pixels_to_normalized(uv, c)
    np.testing.assert_allclose(xy[:, 0], (uv[:, 0] - 300.25) / 2400.0)
    np.testing.assert_allclose(xy[:, 1], (uv[:, 1] - 250.75) / 4000.0)
    np.testing.assert_allclose(normalized_to_pixels(xy, c), uv, atol=1e-12)
    with pytest.raises(PoseError, match=r"points_camera_mm: 1 point\(s\) at or behind"):
        project_points(np.array([[0.0, 0, 100], [1.0, 2, -3]]), c)
    with pytest.raises(PoseError, match=r"shape"):
        project_points(np.zeros((3, 2)), c)
    with pytest.raises(PoseError, match=r"non-finite"):
        pixels_to_normalized(np.array([[np.nan, 1.0]]), c)


def test_paper_views() -> None:
    c = make(secondary_angle_deg=7.5, name="v")
    views = paper_views(c)
    assert len(views) == 13
    assert [v.primary_angle_deg for v in views] == list(range(-90, 91, 15))
    assert list(PAPER_PRIMARY_ANGLES_DEG) == [v.primary_angle_deg for v in views]
    for v in views:
        assert v.secondary_angle_deg == 7.5
        assert v.with_angles(0, 7.5) == c
    with pytest.raises(CArmError, match=r"primary_angle_deg"):
        c.with_angles(200, 0)


# ----------------------------------------------------------------------------- limits

LIMIT_CASES = [
    ({"pixel_spacing_mm": 1e-300}, "pixel_spacing_mm", "[0.0001, 1000] mm"),
    ({"pixel_spacing_mm": [0.5, 1e300]}, "pixel_spacing_mm[1]", "[0.0001, 1000] mm"),
    ({"image_size_px": [1e12, 1e12]}, "image_size_px[0]", "[1, 8192] px"),
    ({"image_size_px": [512, 8193]}, "image_size_px[1]", "[1, 8192] px"),
    ({"image_size_px": [2**63, 512]}, "image_size_px[0]", "[1, 8192] px"),
    (
        {"source_to_detector_mm": 1e12, "source_to_isocenter_mm": 800.0},
        "source_to_detector_mm",
        "[100, 5000] mm",
    ),
    (
        {"source_to_detector_mm": 1.2, "source_to_isocenter_mm": 0.8},
        "source_to_detector_mm",
        "[100",
    ),
    ({"source_to_detector_mm": 10**400}, "source_to_detector_mm", "digits"),
    ({"name": "x" * 257}, "name", "257 characters"),
]


@pytest.mark.parametrize(("changes", "key", "part"), LIMIT_CASES)
def test_magnitudes_are_bounded(changes: dict, key: str, part: str) -> None:
    with pytest.raises(CArmError) as exc:
        make(**changes)
    assert isinstance(exc.value, LimitError)
    msg = str(exc.value)
    assert msg.startswith(f"test.yaml: {key}: ") and part in msg and "\n" not in msg


def test_limits_keep_the_shipped_and_rescaled_carms() -> None:
    from stent_instantiation.sim.background import rescale_carm

    c = load_carm(SHIPPED)
    assert rescale_carm(c, (8192, 8192)).image_size_px == (8192, 8192)
    assert rescale_carm(c, (8, 8)).pixel_spacing_mm == (49.5, 49.5)
    # A pitch given in metres or micrometres passes here: the detector names that mistake.
    assert make(pixel_spacing_mm=0.0007734375).pixel_spacing_mm[0] == 0.0007734375
    assert make(pixel_spacing_mm=773.4375).pixel_spacing_mm[0] == 773.4375


def test_carm_yaml_duplicate_keys_and_alias_bomb(tmp_path: Path) -> None:
    dup = tmp_path / "dup.yaml"
    dup.write_text(
        "source_to_detector_mm: 1200\nsource_to_isocenter_mm: 800\npixel_spacing_mm: 0.5\n"
        "image_size_px: [640, 480]\npixel_spacing_mm: 0.3\n"
    )
    message = r"dup\.yaml: line 5: duplicate key 'pixel_spacing_mm' \(first given on line 3\)"
    with pytest.raises(CArmError, match=message):
        load_carm(dup)
    bomb = tmp_path / "bomb.yaml"
    lines = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 8)]
    bomb.write_text("\n".join(lines) + "\nname: *a7\n")
    with pytest.raises(LimitError, match=r"bomb\.yaml: .*limit of 20000 nodes"):
        load_carm(bomb)
