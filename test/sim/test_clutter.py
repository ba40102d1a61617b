"""Clutter families for training data: physical objects and detector artefacts."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from stent_instantiation.geometry.carm import CArm, project_points
from stent_instantiation.sim import xray
from stent_instantiation.sim.background import Background
from stent_instantiation.sim.clutter import (
    CLUTTER_LABEL_BASE,
    DETECTOR_FAMILIES,
    SCENE_FAMILIES,
    ClutterOptions,
    SceneClutter,
    apply_detector_artefacts,
    draw_scene_clutter,
)
from stent_instantiation.sim.clutter_devices import titanium_in_steel
from stent_instantiation.sim.materials import TABLES, Spectrum, mu_per_mm

#: Stent-marker stand-ins that no clutter may approach.
KEEP = np.array([[256.0, 256.0], [230.0, 300.0], [290.0, 210.0], [256.0, 180.0]])
#: No scatter, no blur: an object changes exactly the pixels its rays cross.
SHARP = xray.XrayParams(scatter_fraction=0.0, detector_blur_sigma_px=0.0)
G = 4096.0  # grey levels per unit attenuation


def only(family: str, **kw: object) -> ClutterOptions:
    return ClutterOptions(**{f"p_{family}": 1.0}, **kw)  # type: ignore[arg-type]


def keep_px(carm: CArm, mm: float = 4.0) -> float:
    return mm * float(np.mean(carm.f_px)) / carm.source_to_isocenter_mm


def object_points(clutter: SceneClutter) -> list[tuple[np.ndarray, float]]:
    """Every tube vertex and box centre (source frame) with its radius (mm)."""
    out = []
    for t in clutter.tubes:
        out.append((np.vstack([t.starts, t.ends]), t.radius_mm))
    for b in clutter.boxes:
        out.append((b.centers, 0.0))
    return out


def flat_background(carm: CArm, bone: np.ndarray | None = None) -> Background:
    shape = (carm.height, carm.width)
    return Background(
        np.full(shape, 200.0, np.float32),
        np.zeros(shape, np.float32) if bone is None else bone,
    )


# ---------------------------------------------------------------------- options


@pytest.mark.parametrize("name", ["p_guidewire", "p_lag", "p_edge_enhance"])
@pytest.mark.parametrize("value", [-0.1, 1.5, math.nan])
def test_probability_outside_unit_interval_raises_naming_it(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=name):
        ClutterOptions(**{name: value})  # type: ignore[arg-type]


def test_bad_sizes_raise_naming_the_field() -> None:
    with pytest.raises(ValueError, match="sheath_diameter_mm"):
        ClutterOptions(sheath_diameter_mm=(8.0, 4.0))
    with pytest.raises(ValueError, match="edge_kernel_px"):
        ClutterOptions(edge_kernel_px=(4, 15))
    with pytest.raises(ValueError, match="max_count"):
        ClutterOptions(max_count=0)
    with pytest.raises(ValueError, match="keep_out_mm"):
        ClutterOptions(keep_out_mm=-1.0)


def test_training_mix_has_every_family_between_20_and_50_percent() -> None:
    opts = ClutterOptions.training()
    for family in SCENE_FAMILIES + DETECTOR_FAMILIES:
        assert 0.2 <= opts.probability(family) <= 0.5, family
    assert all(ClutterOptions.none().probability(f) == 0.0 for f in SCENE_FAMILIES)


# ---------------------------------------------------------------------- none


def test_none_draws_nothing_and_leaves_the_rng_untouched(carm: CArm) -> None:
    rng = np.random.default_rng(5)
    clutter = draw_scene_clutter(carm, rng, ClutterOptions.none(), KEEP)
    assert clutter.boxes == () and clutter.tubes == () and clutter.families == ()
    assert clutter.bone_mm is None and clutter.iodine_mm is None
    image = np.random.default_rng(0).integers(0, 60000, (64, 80)).astype(np.uint16)
    out, applied = apply_detector_artefacts(image, rng, ClutterOptions.none())
    assert applied == () and out.dtype == np.uint16 and np.array_equal(out, image)
    assert out is not image
    assert rng.random() == np.random.default_rng(5).random()


# ---------------------------------------------------------------------- physical families


@pytest.mark.parametrize("family", SCENE_FAMILIES)
@pytest.mark.parametrize("seed", [0, 1])
def test_each_physical_family_is_drawn_visible_and_clear_of_keep_out(
    carm: CArm, family: str, seed: int
) -> None:
    clutter = draw_scene_clutter(carm, np.random.default_rng(seed), only(family), KEEP)
    assert clutter.families == (family,)
    limit = keep_px(carm)
    if family in ("plaque", "vessels"):
        assert not clutter.tubes and not clutter.boxes
        path = clutter.bone_mm if family == "plaque" else clutter.iodine_mm
        other = clutter.iodine_mm if family == "plaque" else clutter.bone_mm
        assert other is None and path is not None
        assert path.shape == (carm.height, carm.width) and path.dtype == np.float32
        assert path.min() >= 0 and path.max() > 0.5
        rows, cols = np.nonzero(path > 0)
        d = np.linalg.norm(np.column_stack([cols, rows])[:, None] - KEEP[None], axis=2)
        assert d.min() >= limit - 1.5
        return
    assert clutter.bone_mm is None and clutter.iodine_mm is None
    pts = object_points(clutter)
    assert pts
    seen = False
    for p, radius in pts:
        assert np.all(p[:, 2] > 0)
        z = p[:, 2]
        assert np.all(np.abs(z - carm.source_to_isocenter_mm) <= 165.0)
        uv = project_points(p, carm)
        seen |= bool(np.any((uv >= 0).all(axis=1) & (uv < [carm.width, carm.height]).all(axis=1)))
        d = np.linalg.norm(uv[:, None] - KEEP[None], axis=2)
        assert d.min() >= limit, (family, d.min(), limit, radius)
    assert seen
    for b in clutter.boxes:
        assert b.labels.min() >= CLUTTER_LABEL_BASE


def test_keep_out_is_what_keeps_objects_away(carm: CArm) -> None:
    """With a dense keep-out grid objects thread between its points; without it they do not."""
    grid = np.stack(np.meshgrid(np.arange(156, 357, 40), np.arange(156, 357, 40)), -1)
    keep = grid.reshape(-1, 2).astype(float)
    limit = keep_px(carm)
    near_without = 0
    for seed in range(5):
        for keep_uv in (keep, None):
            opts = ClutterOptions(p_guidewire=1.0, p_clips=1.0, p_ecg=1.0, max_count=3)
            clutter = draw_scene_clutter(carm, np.random.default_rng(seed), opts, keep_uv)
            d = min(
                float(np.linalg.norm(project_points(p, carm)[:, None] - keep[None], axis=2).min())
                for p, _ in object_points(clutter)
            )
            if keep_uv is None:
                near_without += d < limit
            else:
                assert d >= limit
    assert near_without >= 2


def test_every_clip_has_its_own_label(carm: CArm) -> None:
    clutter = draw_scene_clutter(carm, np.random.default_rng(2), only("clips", max_count=3), KEEP)
    labels = np.concatenate([b.labels for b in clutter.boxes])
    assert labels.min() == CLUTTER_LABEL_BASE
    assert len(np.unique(labels)) == len(labels) // 2  # two legs per clip
    assert np.array_equal(np.unique(labels), CLUTTER_LABEL_BASE + np.arange(len(labels) // 2))


def support_mask(carm: CArm, clutter: SceneClutter, grow_px: float) -> np.ndarray:
    """Pixels within the projected radius + ``grow_px`` of a tube axis or a box corner."""
    mask = np.zeros((carm.height, carm.width), np.uint8)
    scale = float(np.mean(carm.f_px))
    for t in clutter.tubes:
        for a, b in zip(t.starts, t.ends, strict=True):
            ua, ub = project_points(np.stack([a, b]), carm)
            r = t.radius_mm * scale / min(a[2], b[2]) + grow_px
            pa = tuple(round(float(x)) for x in ua)
            pb = tuple(round(float(x)) for x in ub)
            cv2.line(mask, pa, pb, 1, max(1, math.ceil(2 * r)))
    for bx in clutter.boxes:
        for corners in bx.corners():
            hull = cv2.convexHull(np.round(project_points(corners, carm)).astype(np.int32))
            cv2.fillConvexPoly(mask, hull, 1)
    if clutter.boxes:
        k = 2 * math.ceil(grow_px) + 1
        mask = cv2.dilate(mask, np.ones((k, k), np.uint8))
    return mask.astype(bool)


@pytest.mark.parametrize("family", SCENE_FAMILIES)
def test_rendered_family_changes_the_image_only_where_it_projects(carm: CArm, family: str) -> None:
    clutter = draw_scene_clutter(carm, np.random.default_rng(3), only(family), KEEP)
    empty = xray.render(carm, background=flat_background(carm), params=SHARP)
    full = xray.render(
        carm,
        boxes=clutter.boxes,
        tubes=clutter.tubes,
        background=flat_background(carm, clutter.bone_mm),
        iodine_mm=clutter.iodine_mm,
        params=SHARP,
    )
    diff = full.image.astype(np.int64) - empty.image.astype(np.int64)
    changed = np.abs(diff) > 2
    assert changed.sum() > 20
    assert diff.min() >= -2  # clutter only adds attenuation
    if family in ("plaque", "vessels"):
        path = clutter.bone_mm if family == "plaque" else clutter.iodine_mm
        assert path is not None
        assert np.all(path[changed] > 0)
        assert np.all(diff[path > 0.2] > 2)
        assert not full.label_mask.any()
        return
    support = support_mask(carm, clutter, 2.0)
    assert np.all(support[changed]), np.argwhere(changed & ~support)[:5]
    if family == "clips":
        labelled = full.label_mask > 0
        assert labelled.any() and np.all(full.label_mask[labelled] >= CLUTTER_LABEL_BASE)
        assert np.all(changed[full.label_mask > 0] | (diff[full.label_mask > 0] >= 0))
        assert np.all(labelled[diff > 400])
    else:
        assert not full.label_mask.any()


def test_same_seed_same_clutter_and_families_are_independent(carm: CArm) -> None:
    opts = ClutterOptions.training()
    a = draw_scene_clutter(carm, np.random.default_rng(11), opts, KEEP)
    b = draw_scene_clutter(carm, np.random.default_rng(11), opts, KEEP)
    assert a.families == b.families
    for ta, tb in zip(a.tubes, b.tubes, strict=True):
        assert np.array_equal(ta.starts, tb.starts) and ta.material == tb.material
    for xa, xb in zip(a.boxes, b.boxes, strict=True):
        assert np.array_equal(xa.centers, xb.centers)
    for ma, mb in ((a.bone_mm, b.bone_mm), (a.iodine_mm, b.iodine_mm)):
        assert (ma is None and mb is None) or np.array_equal(ma, mb)
    # A family's objects do not depend on which other families are switched on.
    alone = draw_scene_clutter(carm, np.random.default_rng(4), only("guidewire"), KEEP)
    both = draw_scene_clutter(
        carm, np.random.default_rng(4), ClutterOptions(p_guidewire=1.0, p_sheath=1.0), KEEP
    )
    assert both.families == ("guidewire", "sheath")
    assert np.array_equal(alone.tubes[0].starts, both.tubes[0].starts)


def test_titanium_stand_in_matches_titanium_attenuation() -> None:
    spec = Spectrum.default()
    mu_ti = TABLES["Ti"].evaluate(spec.energies_kev) * 4.506 / 10.0
    mu_st = mu_per_mm("steel_316l", spec.energies_kev)
    ratio = mu_ti / mu_st
    assert 0.3 < titanium_in_steel() < 0.42
    assert np.all(np.abs(ratio / titanium_in_steel() - 1.0) < 0.1)


# ---------------------------------------------------------------------- artefacts


def flat_image(value: float = 5.0, shape: tuple[int, int] = (128, 160)) -> np.ndarray:
    return np.full(shape, round(value * G), np.uint16)


def test_collimator_attenuates_beyond_its_edge_and_spares_keep_out() -> None:
    img = flat_image()
    keep = np.array([[80.0, 64.0], [40.0, 30.0]])
    for seed in range(6):
        out, applied = apply_detector_artefacts(
            img, np.random.default_rng(seed), only("collimator"), keep_out_uv=keep
        )
        assert applied == ("collimator",)
        diff = out.astype(np.int64) - img.astype(np.int64)
        assert diff.min() >= -1
        assert (diff > 0.5 * G).mean() > 0.005  # a region far brighter: the blade
        assert np.all(np.abs(diff[keep[:, 1].astype(int), keep[:, 0].astype(int)]) <= 0.01 * G)


def test_vignetting_brightens_the_rim_smoothly() -> None:
    img = flat_image()
    out, applied = apply_detector_artefacts(img, np.random.default_rng(2), only("vignetting"))
    assert applied == ("vignetting",)
    diff = out.astype(np.int64) - img.astype(np.int64)
    corners = [diff[0, 0], diff[0, -1], diff[-1, 0], diff[-1, -1]]
    assert min(corners) > diff[64, 80] + 0.02 * G
    assert np.abs(np.diff(diff, axis=1)).max() < 0.02 * G


def test_grid_lines_are_a_faint_near_nyquist_periodic_pattern() -> None:
    img = flat_image()
    out, applied = apply_detector_artefacts(img, np.random.default_rng(1), only("grid"))
    assert applied == ("grid",)
    diff = (out.astype(np.float64) - img) / G
    assert 0.001 < np.abs(diff).max() <= 0.021
    spec_u = np.abs(np.fft.rfft(diff, axis=1)).sum(axis=0)
    spec_v = np.abs(np.fft.rfft(diff, axis=0)).sum(axis=1)
    spec_u[0] = spec_v[0] = 0.0  # the means of the rows and columns
    spec, n = (spec_u, diff.shape[1]) if spec_u.max() > spec_v.max() else (spec_v, diff.shape[0])
    assert 0.28 <= np.argmax(spec) / n <= 0.5


def test_dead_pixels_stick_at_zero_or_max() -> None:
    img = flat_image()
    out, applied = apply_detector_artefacts(img, np.random.default_rng(0), only("dead_pixels"))
    assert applied == ("dead_pixels",)
    stuck = (out == 0) | (out == 65535)
    assert stuck.sum() >= 5
    assert np.array_equal(out[~stuck], img[~stuck])


def test_lag_mixes_in_the_previous_frame() -> None:
    rng = np.random.default_rng(7)
    img = (G * (5.0 + 0.3 * rng.standard_normal((128, 160)))).astype(np.uint16)
    prev = (G * (5.0 + 0.3 * rng.standard_normal((128, 160)))).astype(np.uint16)
    out, applied = apply_detector_artefacts(img, np.random.default_rng(3), only("lag"), prev)
    assert applied == ("lag",)
    a, p, o = (x.astype(np.float64) for x in (img, prev, out))
    assert np.all(o >= np.minimum(a, p) - 1) and np.all(o <= np.maximum(a, p) + 1)
    assert np.corrcoef((o - a).ravel(), (p - a).ravel())[0, 1] > 0.95
    assert (
        np.corrcoef(o.ravel(), p.ravel())[0, 1] > 0.1 > abs(np.corrcoef(a.ravel(), p.ravel())[0, 1])
    )
    # Without a previous frame: a shifted ghost of the frame itself, only at structure.
    step = flat_image()
    step[:, 80:] += np.uint16(G)
    ghost, _ = apply_detector_artefacts(step, np.random.default_rng(3), only("lag"))
    changed = np.abs(ghost.astype(np.int64) - step) > 2
    assert changed.any() and not changed[:, :70].any() and not changed[:, 90:].any()
    with pytest.raises(ValueError, match="previous"):
        apply_detector_artefacts(img, rng, only("lag"), prev[:10])


def test_edge_enhancement_overshoots_at_edges_only() -> None:
    step = flat_image()
    step[:, 80:] += np.uint16(G)
    out, applied = apply_detector_artefacts(step, np.random.default_rng(0), only("edge_enhance"))
    assert applied == ("edge_enhance",)
    assert out.max() > step.max() + 0.05 * G and out.min() < step.min() - 0.05 * G
    assert np.array_equal(out[:, :60], step[:, :60]) and np.array_equal(out[:, 100:], step[:, 100:])


def test_artefacts_clip_to_the_uint16_range() -> None:
    img = np.full((64, 64), 65000, np.uint16)
    out, _ = apply_detector_artefacts(img, np.random.default_rng(0), only("vignetting"))
    assert out.dtype == np.uint16 and out.min() >= 65000 and out.max() == 65535


def test_same_seed_same_artefacts_and_bad_image_raises() -> None:
    rng = np.random.default_rng(9)
    img = (G * (5.0 + 0.3 * rng.standard_normal((96, 96)))).astype(np.uint16)
    opts = ClutterOptions(**{f"p_{f}": 1.0 for f in DETECTOR_FAMILIES})
    a, fa = apply_detector_artefacts(img, np.random.default_rng(1), opts)
    b, fb = apply_detector_artefacts(img, np.random.default_rng(1), opts)
    assert fa == fb == DETECTOR_FAMILIES and np.array_equal(a, b) and a.dtype == np.uint16
    with pytest.raises(ValueError, match="image"):
        apply_detector_artefacts(img.astype(np.float32), rng, opts)
