"""Patient backgrounds: the ray marcher against analytic path lengths, the shipped CT bank,
its sampling, and the procedural backgrounds. Offline: nothing here downloads the CT."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stent_instantiation.geometry.carm import PAPER_PRIMARY_ANGLES_DEG, CArm
from stent_instantiation.sim.background import (
    DEFAULT_BANK_PATH,
    Background,
    BackgroundBank,
    load_bank,
    rescale_carm,
)
from stent_instantiation.sim.ct_bank import (
    CORTICAL_BONE_HU,
    WHEEL_SHA256,
    aorta_centerline,
    extend_inferior,
    hu_to_water_bone,
    ras_to_lps,
    render_drr_views,
    render_line_integrals,
)
from stent_instantiation.sim.procedural import PROCEDURAL_KINDS, procedural_background

# ---------------------------------------------------------------------- synthetic CT

VOXEL_MM = 2.0
SHAPE = (72, 48, 48)  # x (patient left), y (posterior), z (superior)
SPHERE_R_MM = 30.0
CUBE = ((30.0, 50.0), (-10.0, 10.0), (-10.0, 10.0))  # on the patient's left, voxel-aligned


def _synthetic_ct() -> tuple[np.ndarray, np.ndarray]:
    """HU volume: a water sphere (anti-aliased) at the isocenter and a cortical-bone cube
    at x = +40 mm (patient's left), in air; LPS affine with voxel edges on even mm."""
    affine = np.diag([VOXEL_MM, VOXEL_MM, VOXEL_MM, 1.0])
    affine[:3, 3] = -VOXEL_MM * (np.array(SHAPE) - 1) / 2.0  # centres at odd mm
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in SHAPE], indexing="ij"), axis=-1)
    p = idx * VOXEL_MM + affine[:3, 3]
    r = np.linalg.norm(p, axis=-1)
    occupancy = np.clip((SPHERE_R_MM - r) / VOXEL_MM + 0.5, 0.0, 1.0)
    hu = -1000.0 + 1000.0 * occupancy
    in_cube = np.ones(SHAPE, bool)
    for axis, (lo, hi) in enumerate(CUBE):
        in_cube &= (p[..., axis] > lo) & (p[..., axis] < hi)
    hu[in_cube] = CORTICAL_BONE_HU
    return hu.astype(np.float32), affine


def _analytic_sphere_chord(view: CArm, radius_mm: float = SPHERE_R_MM) -> np.ndarray:
    """``(h, w)`` chord (mm) of each pixel's ray through the sphere, from the geometry."""
    R, _ = view.camera_from_isocenter()
    S = view.source_position_mm
    uu, vv = np.meshgrid(np.arange(view.width, dtype=float), np.arange(view.height, dtype=float))
    (fx, fy), (cu, cv) = view.f_px, view.principal_point_px
    d = np.stack([(uu - cu) / fx, (vv - cv) / fy, np.ones_like(uu)], axis=-1) @ R
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    closest = S - (d @ S)[..., None] * d
    dist2 = np.sum(closest**2, axis=-1)
    return 2.0 * np.sqrt(np.maximum(radius_mm**2 - dist2, 0.0))


OUT = (97, 97)  # principal point of the 512 px C-arm lands on pixel 48 exactly


@pytest.fixture(scope="module")
def rendered(carm: CArm):
    hu, affine = _synthetic_ct()
    views = [carm.with_angles(0, 0), carm.with_angles(90, 0), carm.with_angles(30, 20)]
    water, bone = render_drr_views(hu, affine, carm, views, OUT, step_mm=0.5, progress=False)
    return views, water, bone


def test_sphere_path_lengths_match_analytic_chords(carm: CArm, rendered) -> None:
    views, water, _ = rendered
    assert water.shape == (3, OUT[1], OUT[0]) and water.dtype == np.float32
    for i, view in enumerate(views):
        chord = _analytic_sphere_chord(rescale_carm(view, OUT))
        # the central ray passes through the sphere's centre: the diameter
        assert water[i, 48, 48] == pytest.approx(2 * SPHERE_R_MM, abs=0.5)
        # away from the rim (where the chord is steep in the ray's offset) within 1 mm
        inside = chord > SPHERE_R_MM
        away = _analytic_sphere_chord(rescale_carm(view, OUT), SPHERE_R_MM + 2 * VOXEL_MM) == 0.0
        err = water[i] - chord
        assert np.abs(err[inside]).max() < 1.0
        # and the whole image holds the sphere's volume (within 1 %)
        assert water[i].sum() == pytest.approx(chord.sum(), rel=0.01)
        assert np.abs(water[i][away]).max() < 1e-4  # air and the bone cube hold no water


def test_bone_cube_projects_where_the_projection_matrix_says(carm: CArm, rendered) -> None:
    views, water, bone = rendered
    centre = np.array([np.mean(CUBE[0]), np.mean(CUBE[1]), np.mean(CUBE[2]), 1.0])
    for i, view in enumerate(views):
        g = rescale_carm(view, OUT)
        h = g.projection_matrix() @ centre
        u_c, v_c = h[0] / h[2], h[1] / h[2]
        b = bone[i]
        total = b.sum()
        vv, uu = np.mgrid[0 : OUT[1], 0 : OUT[0]]
        assert (b * uu).sum() / total == pytest.approx(u_c, abs=0.6)
        assert (b * vv).sum() / total == pytest.approx(v_c, abs=0.6)
        # the bone-equivalent path through the cube is its side (20 mm) along the axes
        iu, iv = round(u_c), round(v_c)
        if i < 2:
            assert b[iv, iu] == pytest.approx(20.0, abs=1.0)
    # AP: the patient's left is at smaller u (carm.py: the raw image as seen from the source)
    u_ap = (bone[0] * np.arange(OUT[0])).sum() / bone[0].sum()
    assert u_ap < 48 - 5
    # LAO 90: the cube sits on the central ray, in front of the sphere
    assert bone[1, 48, 48] == pytest.approx(20.0, abs=1.0)
    assert water[1, 48, 48] == pytest.approx(2 * SPHERE_R_MM, abs=0.5)


def test_constant_volume_integrates_to_the_box_length(carm: CArm) -> None:
    vol = np.ones((10, 24, 10), np.float32)
    affine = np.diag([3.0, 2.5, 3.0, 1.0])
    affine[:3, 3] = -(np.array([10, 24, 10]) - 1) / 2.0 * np.array([3.0, 2.5, 3.0])
    out = render_line_integrals([vol], affine, carm, [carm], (97, 97), 0.7, progress=False)
    # AP central ray runs along y through the whole box: 24 voxels × 2.5 mm, voxels as cubes
    assert out[0, 0, 48, 48] == pytest.approx(60.0, abs=1e-3)
    assert out[0, 0, 0, 0] == 0.0


# ---------------------------------------------------------------------- CT processing


def test_hu_decomposition_is_continuous_and_bounded() -> None:
    hu = np.array([-2048, -1000, -500, 0, 100, 850, 1600, 3200], np.float32)
    w, b = hu_to_water_bone(hu)
    np.testing.assert_allclose(w, [0, 0, 0.5, 1.0, 1.1, 0.55, 0, 0], atol=1e-6)
    np.testing.assert_allclose(b, [0, 0, 0, 0, 0, 0.5, 1.0, 2.0], atol=1e-6)
    fine = np.linspace(-1100, 2000, 31001, dtype=np.float32)
    wf, bf = hu_to_water_bone(fine)
    assert np.abs(np.diff(wf)).max() < 1e-3 and np.abs(np.diff(bf)).max() < 1e-3
    assert (wf >= 0).all() and (bf >= 0).all()


def test_ras_to_lps_flips_x_and_y() -> None:
    ras = np.diag([-0.7, 0.7, 2.5, 1.0])  # an L, A, S voxel order as in the diffdrr CT
    ras[:3, 3] = [166.0, -187.6, -340.0]
    lps = ras_to_lps(ras)
    p = lps @ np.array([1.0, 1.0, 1.0, 1.0])
    q = ras @ np.array([1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(p[:3], [-q[0], -q[1], q[2]])
    assert lps[0, 0] > 0  # index i runs toward the patient's left: +x in LPS
    assert lps[1, 1] < 0  # index j runs anterior: -y in LPS


def test_inferior_extension_and_centerline_of_a_tilted_tube() -> None:
    shape = (40, 40, 30)
    affine = np.diag([1.0, 1.0, 2.0, 1.0])
    labels = np.zeros(shape, np.int16)
    hu = np.full(shape, -1000.0, np.float32)
    ii, jj = np.mgrid[0:40, 0:40]
    for k in range(shape[2]):
        ci, cj = 20.0 + 0.2 * k, 15.0 + 0.3 * k  # tube centre moves with z
        inside = (ii - ci) ** 2 + (jj - cj) ** 2 <= 6.0**2
        labels[:, :, k][inside] = 52
        hu[:, :, k][inside] = 40.0
    ids = {"aorta": 52}
    hu2, lab2, A2, edge = extend_inferior(
        hu, labels, affine, ids, extend_mm=20.0, mirror_slab_mm=10.0, follow_label=52
    )
    assert hu2.shape == (40, 40, 40) and edge == pytest.approx(-1.0)
    assert (A2 @ [0, 0, 10, 1])[2] == pytest.approx(0.0)  # original slice 0 keeps its z
    pts, radius = aorta_centerline(lab2, A2, 52, smooth_mm=2.0)
    assert pts.shape == (40, 3) and np.all(np.diff(pts[:, 2]) > 0)  # inferior -> superior
    np.testing.assert_allclose(radius[5:-5], 6.0, atol=0.6)
    # the reflected part continues the tube's trend (no kink back at the edge)
    below = pts[:10]
    assert np.all(np.diff(below[:, 1]) > 0)  # y still grows with z below the edge


# ---------------------------------------------------------------------- the shipped bank


@pytest.fixture(scope="module")
def bank() -> BackgroundBank:
    return load_bank()


def test_shipped_bank_file(bank: BackgroundBank) -> None:
    assert DEFAULT_BANK_PATH.stat().st_size <= 5_000_000
    V, h, w = bank.water_mm.shape
    assert V == bank.n_views >= 13 and (w, h) == bank.bank_carm.image_size_px
    assert bank.water_mm.dtype == np.float16
    paper = {(float(a), 0.0) for a in PAPER_PRIMARY_ANGLES_DEG}
    assert paper <= set(zip(bank.primary_deg.tolist(), bank.secondary_deg.tolist(), strict=True))
    for maps in (bank.water_mm, bank.bone_mm, bank.aorta_mm):
        m = maps.astype(np.float32)
        assert np.isfinite(m).all() and m.min() >= 0.0
    ap = int(np.flatnonzero((bank.primary_deg == 0) & (bank.secondary_deg == 0))[0])
    centre = bank.water_mm[ap, h // 2 - 2 : h // 2 + 2, w // 2 - 2 : w // 2 + 2].astype(float)
    assert 120.0 < centre.mean() < 320.0  # an abdomen's water-equivalent thickness
    assert float(bank.bone_mm[ap].max()) > 8.0  # the spine shows
    # the isocenter is in the aorta: its path length at the principal point is a diameter
    assert float(bank.aorta_mm[ap, h // 2, w // 2]) > 10.0
    assert bank.provenance["wheel_sha256"] == WHEEL_SHA256
    assert "MIT" in bank.provenance["licence"]


def test_bank_centerline(bank: BackgroundBank) -> None:
    c, r = bank.aorta_centerline_iso_mm, bank.aorta_radius_mm
    assert c.ndim == 2 and c.shape[1] == 3 and c.shape[0] == r.shape[0] >= 20
    assert np.all(np.diff(c[:, 2]) > 0)  # inferior to superior
    assert np.min(np.linalg.norm(c, axis=1)) < 2.0  # passes through the isocenter
    assert np.all((r > 4.0) & (r < 20.0))
    assert np.max(np.linalg.norm(np.diff(c, axis=0), axis=1)) < 5.0  # no jumps
    assert bank.ct_inferior_edge_z_mm < 0.0


def test_sample_shape_determinism_and_nearest_view(bank: BackgroundBank, carm: CArm) -> None:
    view = carm.with_angles(37.0, 0.0)
    a = bank.sample(view, np.random.default_rng(7))
    b = bank.sample(view, np.random.default_rng(7))
    c = bank.sample(view, np.random.default_rng(8))
    assert isinstance(a, Background) and a.shape == (carm.height, carm.width)
    for bg in (a, c):
        assert bg.water_mm.dtype == np.float32 and bg.bone_mm.dtype == np.float32
        assert np.isfinite(bg.water_mm).all() and bg.water_mm.min() >= 0.0
        assert bg.bone_mm.min() >= 0.0 and bg.aorta_mask is not None
    np.testing.assert_array_equal(a.water_mm, b.water_mm)
    assert not np.array_equal(a.water_mm, c.water_mm)
    i, off = bank.nearest_view(view)
    assert (bank.primary_deg[i], bank.secondary_deg[i]) == (30.0, 0.0) and off == pytest.approx(7)
    i, _ = bank.nearest_view(carm.with_angles(-3.0, -17.0))
    assert (bank.primary_deg[i], bank.secondary_deg[i]) == (0.0, -20.0)
    # no jitter: the bank's view, upsampled about the principal point (no randomness)
    plain = bank.sample(carm.with_angles(0.0, 0.0), np.random.default_rng(1), jitter=False)
    again = bank.sample(carm.with_angles(0.0, 0.0), np.random.default_rng(2), jitter=False)
    np.testing.assert_array_equal(plain.water_mm, again.water_mm)
    ap = int(np.flatnonzero((bank.primary_deg == 0) & (bank.secondary_deg == 0))[0])
    h, w = bank.water_mm.shape[1:]
    assert plain.water_mm[255:257, 255:257].mean() == pytest.approx(
        bank.water_mm[ap, h // 2 - 1 : h // 2 + 1, w // 2 - 1 : w // 2 + 1].astype(float).mean(),
        rel=0.02,
    )
    # the physics' line integral
    li = plain.line_integral(0.02, 0.05)
    np.testing.assert_allclose(li, 0.02 * plain.water_mm + 0.05 * plain.bone_mm, rtol=1e-6)


def test_sample_keeps_the_isocenter_scale_for_other_geometries() -> None:
    """A linear ramp bank: the resampling is exactly the documented affine map."""
    geom = {
        "source_to_detector_mm": 1000.0,
        "source_to_isocenter_mm": 750.0,
        "pixel_spacing_mm": 1.0,
        "image_size_px": [64, 48],
    }
    uu = np.tile(np.arange(64, dtype=np.float32), (48, 1))
    vv = np.tile(np.arange(48, dtype=np.float32)[:, None], (1, 64))
    bank = BackgroundBank(
        primary_deg=np.array([0.0]),
        secondary_deg=np.array([0.0]),
        water_mm=uu[None] + 100.0,
        bone_mm=vv[None] + 100.0,
        aorta_mm=np.zeros((1, 48, 64), np.float32),
        carm=geom,
        aorta_centerline_iso_mm=np.zeros((2, 3)),
        aorta_radius_mm=np.ones(2),
    )
    # target: twice the magnification at the isocenter (half the pixel pitch), other size
    target = CArm.from_dict(
        {**geom, "pixel_spacing_mm": 0.5, "image_size_px": [80, 60], "principal_point_px": [41, 29]}
    )
    bg = bank.sample(target, np.random.default_rng(0), jitter=False)
    assert bg.shape == (60, 80)
    cu_b, cv_b = 31.5, 23.5
    u_t, v_t = 50, 33  # an interior pixel
    assert bg.water_mm[v_t, u_t] == pytest.approx(100.0 + cu_b + (u_t - 41) / 2.0, abs=1e-3)
    assert bg.bone_mm[v_t, u_t] == pytest.approx(100.0 + cv_b + (v_t - 29) / 2.0, abs=1e-3)


def test_load_bank_missing_file_names_the_rebuild_command(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match=r"stent_instantiation\.sim\.ct_bank"):
        load_bank(tmp_path / "absent.npz")


def test_bank_save_load_round_trip(bank: BackgroundBank, tmp_path) -> None:
    path = bank.save(tmp_path / "b.npz")
    again = load_bank(path)
    np.testing.assert_array_equal(again.water_mm, bank.water_mm)
    assert again.carm == bank.carm and again.provenance == bank.provenance


# ---------------------------------------------------------------------- procedural


@pytest.mark.parametrize("kind", PROCEDURAL_KINDS)
def test_procedural_shapes_ranges_and_determinism(carm: CArm, kind: str) -> None:
    a = procedural_background(carm, np.random.default_rng(3), kind=kind)
    b = procedural_background(carm, np.random.default_rng(3), kind=kind)
    c = procedural_background(carm, np.random.default_rng(4), kind=kind)
    assert a.shape == (carm.height, carm.width)
    for bg in (a, c):
        assert bg.water_mm.dtype == np.float32 and bg.bone_mm.dtype == np.float32
        assert np.isfinite(bg.water_mm).all() and np.isfinite(bg.bone_mm).all()
        assert bg.water_mm.min() >= 0.0 and bg.bone_mm.min() >= 0.0
    np.testing.assert_array_equal(a.water_mm, b.water_mm)
    np.testing.assert_array_equal(a.bone_mm, b.bone_mm)
    if kind == "flat":
        assert np.ptp(a.water_mm) == 0.0 and a.bone_mm.max() == 0.0
    else:
        assert not np.array_equal(a.water_mm, c.water_mm)


def test_procedural_abdomen_values_and_anatomy_side(carm: CArm) -> None:
    for seed in range(4):
        ap = procedural_background(carm, np.random.default_rng(seed), holders=0)
        centre = ap.water_mm[240:272, 240:272].mean()
        assert 120.0 < centre < 380.0
        assert 5.0 < ap.bone_mm.max() < 60.0
        # the spine lies to the patient's right of the aorta (isocenter): larger u in AP
        column = ap.bone_mm.sum(axis=0)
        assert np.argmax(column) > carm.principal_point_px[0]
        # and posterior: smaller u in LAO 90 (camera x points anterior there)
        lat = procedural_background(carm.with_angles(90, 0), np.random.default_rng(seed), holders=0)
        assert np.argmax(lat.bone_mm.sum(axis=0)) < carm.principal_point_px[0]
    flat = procedural_background(carm, np.random.default_rng(0), kind="flat", tissue_mm=(200, 200))
    assert float(flat.water_mm[0, 0]) == 200.0
    ph = procedural_background(carm, np.random.default_rng(0), kind="phantom")
    assert ph.aorta_mask is not None and ph.aorta_mask[256, 256]
    with pytest.raises(ValueError, match="kind"):
        procedural_background(carm, np.random.default_rng(0), kind="brain")


def test_rescale_carm_keeps_the_detector() -> None:
    c = CArm.from_dict(
        {
            "source_to_detector_mm": 1200.0,
            "source_to_isocenter_mm": 800.0,
            "pixel_spacing_mm": 0.5,
            "image_size_px": [512, 512],
        }
    )
    r = rescale_carm(c, (128, 128))
    assert r.pixel_spacing_mm == (2.0, 2.0) and r.principal_point_px == (63.5, 63.5)
    assert math.isclose(r.f_px[0] * 4, c.f_px[0])
