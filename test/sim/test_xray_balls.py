"""Spherical and cylindrical markers: ball chords, labelled tubes, the simulator's marker forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.sim.materials import Spectrum, mu_per_mm
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import RenderOptions, Simulator
from stent_instantiation.sim.xray import (
    Balls,
    Boxes,
    Tubes,
    XrayParams,
    ball_chords,
    box_chords,
    motion_shifts_from_velocity,
    pixel_rays,
    render,
    supersample_offsets,
    tube_chords,
)
from stent_instantiation.sim.xray.windows import _prepare_balls

#: No scatter, no detector blur: the path lengths and label mask are the objects' own.
IDEAL = XrayParams(scatter_fraction=0.0, detector_blur_sigma_px=0.0)


def small_carm(size: int = 96) -> CArm:
    """A crop-sized C-arm with the default pixel pitch and distances."""
    return CArm.from_dict(
        {
            "source_to_detector_mm": 1195.0,
            "source_to_isocenter_mm": 785.0,
            "pixel_spacing_mm": 0.7734375,
            "image_size_px": [size, size],
        }
    )


def at_pixel(carm: CArm, u: float, v: float, z: float) -> np.ndarray:
    """The point at depth ``z`` mm that projects to pixel ``(u, v)``."""
    return pixel_rays(carm, np.array([[u, v]]))[0] * z


def analytic_ball_chords(dirs: np.ndarray, centre: np.ndarray, r: float) -> np.ndarray:
    """``2 sqrt(r² − δ²)``, ``δ`` = distance of the centre from each ray's line."""
    d = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    delta2 = np.sum(np.cross(d, centre[None, :]) ** 2, axis=1)
    return 2.0 * np.sqrt(np.maximum(r * r - delta2, 0.0))


def all_rays(carm: CArm, s: int) -> np.ndarray:
    """``(H * W * s², 3)`` supersample rays of every pixel, pixel-major (row, column)."""
    vv, uu = np.mgrid[0 : carm.height, 0 : carm.width]
    uv = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    sub = supersample_offsets(s)
    return pixel_rays(carm, (uv[:, None, :] + sub[None]).reshape(-1, 2))


def test_ball_chords_are_the_analytic_chord() -> None:
    rng = np.random.default_rng(0)
    c = np.array([3.0, -2.0, 785.0])
    b = Balls(c[None], 0.75)
    # Rays at random distances from the centre (some missing it), from the source ...
    targets = c + rng.uniform(-1.0, 1.0, (500, 3))
    got = ball_chords(targets, b)
    np.testing.assert_allclose(got, analytic_ball_chords(targets, c, 0.75), atol=1e-9)
    assert (got == 0).any() and got.max() > 1.4
    # ... through the centre: the diameter; from an origin inside: the exit part only.
    assert ball_chords(c[None], b)[0] == pytest.approx(1.5, abs=1e-12)
    inside = ball_chords(np.array([[0.0, 0.0, 1.0]]), b, origins=c + [0.0, 0.0, 0.25])
    assert inside[0] == pytest.approx(0.5, abs=1e-12)
    assert b.radius_mm.shape == (1,) and b.labels.tolist() == [1]
    assert b.volumes_mm3[0] == pytest.approx(4 / 3 * math.pi * 0.75**3)


def test_ball_window_covers_its_exact_outline() -> None:
    # The bounding box of the projected ball is tight: every ray that hits it lies inside,
    # and the extreme rays of the outline touch its edges.
    carm = small_carm(96)
    c = at_pixel(carm, 70.2, 20.9, 300.0)  # close to the source, off-axis: an ellipse
    b = Balls(c[None], 2.0)
    bbox = _prepare_balls(carm, b).bbox[0]
    g = np.linspace(-15.0, 15.0, 1201)
    uu, vv = np.meshgrid(70.2 + g, 20.9 + g)
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    hit = uv[ball_chords(pixel_rays(carm, uv), b) > 0]
    step = g[1] - g[0]
    assert np.all(hit[:, 0] >= bbox[0]) and np.all(hit[:, 0] <= bbox[1])
    assert np.all(hit[:, 1] >= bbox[2]) and np.all(hit[:, 1] <= bbox[3])
    np.testing.assert_allclose(
        [hit[:, 0].min(), hit[:, 0].max(), hit[:, 1].min(), hit[:, 1].max()], bbox, atol=step
    )


def test_rendered_balls_match_the_analytic_chords_volume_and_labels() -> None:
    carm = small_carm(96)
    fx, fy = carm.f_px
    rng = np.random.default_rng(3)
    spots = [(30.0, 40.0, 0.5, 785.0), (62.0, 55.0, 1.25, 800.0), (45.0, 70.0, 0.35, 770.0)]
    centres, radii = [], []
    for u, v, r, z in spots:
        du, dv = rng.uniform(-0.5, 0.5, 2)
        centres.append(at_pixel(carm, u + du, v + dv, z))
        radii.append(r)
    balls = Balls(np.array(centres), np.array(radii), "gold", np.array([4, 11, 2]))
    res = render(carm, balls=[balls], params=IDEAL)
    s = IDEAL.marker_supersample
    rays = all_rays(carm, s)
    shape = (carm.height, carm.width)
    per_ray = np.stack(
        [analytic_ball_chords(rays, c, r) for c, r in zip(centres, radii, strict=True)]
    )
    per_ray = per_ray.reshape(len(spots), carm.height * carm.width, s * s)
    ref = per_ray.mean(axis=2).reshape(len(spots), *shape)
    gold = res.path_mm["gold"]
    np.testing.assert_allclose(gold, ref.sum(axis=0), atol=1e-4)
    d_pix = np.linalg.norm(all_rays(carm, 1), axis=1).reshape(shape)
    for k, (c, r) in enumerate(zip(centres, radii, strict=True)):
        # The centre pixel: the mean of the analytic chords of its supersample rays.
        u, v = np.rint(c[:2] / c[2] * [fx, fy] + carm.principal_point_px).astype(int)
        assert gold[v, u] == pytest.approx(ref[k, v, u], abs=1e-4)
        assert ref[k, v, u] > r  # the centre pixel is deep inside the ball
        # Volume: Σ L · z² / (fx fy) / |d| (the pixel's cross-section at the ball's depth).
        own = ref[k] > 0
        vol = (gold[own] / d_pix[own]).sum() * c[2] ** 2 / (fx * fy)
        assert vol == pytest.approx(4.0 / 3.0 * math.pi * r**3, rel=0.01)
    # Labels: exactly the pixels that any supersample ray of a ball hits.
    hit = per_ray.max(axis=2).reshape(len(spots), *shape) > 0
    want = np.zeros(shape, np.int32)
    for k, lab in enumerate(balls.labels):
        want[hit[k]] = lab
    assert not np.any(hit.sum(axis=0) > 1)  # the balls' footprints are apart
    assert np.array_equal(res.label_mask, want)
    np.testing.assert_allclose(res.marker_chord_mm, gold, atol=1e-6)
    # The attenuation is Beer–Lambert of the same chords (one energy, no scatter or blur).
    mono = XrayParams(
        spectrum=Spectrum.effective(60.0), scatter_fraction=0.0, detector_blur_sigma_px=0.0
    )
    primary = render(carm, balls=[balls], params=mono).primary  # before the log's clamp
    mu = mu_per_mm("gold", mono.spectrum.energies_kev)[0]
    t = np.exp(-mu * per_ray).prod(axis=0).mean(axis=1).reshape(shape)
    np.testing.assert_allclose(primary / mono.photons_per_pixel, t, rtol=1e-4, atol=1e-6)


def test_balls_and_boxes_share_the_label_mask_by_largest_chord() -> None:
    carm = small_carm(64)
    c = at_pixel(carm, 32.3, 31.6, 785.0)
    box = Boxes(c[None] + [1.2, 0.0, 0.0], np.eye(3)[None], np.array([[1.5, 0.5, 0.25]]))
    ball = Balls(c[None], 0.6, labels=np.array([5]))
    res = render(carm, boxes=[box], balls=[ball], params=IDEAL)
    s = IDEAL.marker_supersample
    rays = all_rays(carm, s)
    lb = ball_chords(rays, ball).reshape(-1, s * s).mean(axis=1).reshape(64, 64)
    lx = box_chords(rays, box).reshape(-1, s * s).mean(axis=1).reshape(64, 64)
    np.testing.assert_allclose(res.path_mm["gold"], lb + lx, atol=1e-4)
    sure = np.abs(lb - lx) > 1e-4
    want = np.where(lb > lx, 5, np.where(lx > 0, 1, 0))
    assert np.array_equal(res.label_mask[sure], want[sure])
    assert {1, 5} <= set(np.unique(res.label_mask))


def test_ball_motion_blur_spreads_along_the_shift() -> None:
    carm = small_carm(64)
    ball = Balls(at_pixel(carm, 30.3, 33.6, 785.0)[None], 0.5)
    still = render(carm, balls=[ball], params=IDEAL)
    shifts = motion_shifts_from_velocity([0.0, 600.0], 0.01, n_sub=9)  # 6 px along v
    moving = render(carm, balls=[ball], params=IDEAL, motion_shifts_px=shifts)
    vv, uu = np.mgrid[0:64, 0:64]

    def moments(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = 1.0 - np.exp(-a)
        m = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
        var = np.array([(w * (uu - m[0]) ** 2).sum(), (w * (vv - m[1]) ** 2).sum()]) / w.sum()
        return m, var

    m0, v0 = moments(still.attenuation)
    m1, v1 = moments(moving.attenuation)
    np.testing.assert_allclose(m1, m0, atol=0.05)
    assert v1[1] == pytest.approx(v0[1] + np.var(shifts[:, 1]), rel=0.05)
    assert v1[0] == pytest.approx(v0[0], rel=0.05)
    # The path length is conserved (one shift per supersample ray: to sampling noise) and
    # the label mask is the exposure-midpoint one.
    assert moving.path_mm["gold"].sum() == pytest.approx(still.path_mm["gold"].sum(), rel=0.01)
    assert np.array_equal(moving.label_mask, still.label_mask)
    np.testing.assert_allclose(moving.marker_chord_mm, still.marker_chord_mm, atol=1e-6)


def test_labelled_tubes_are_cylindrical_markers() -> None:
    carm = small_carm(64)
    c = at_pixel(carm, 31.4, 30.8, 785.0)
    axis = np.array([0.8, 0.5, 0.33])
    axis /= np.linalg.norm(axis)
    ends = np.stack([c - 1.0 * axis, c + 1.0 * axis, c + [0, 6, 0] - axis, c + [0, 6, 0] + axis])
    marker = Tubes(ends[[0, 2]], ends[[1, 3]], 0.5, "gold", labels=np.array([3, 8]))
    res = render(carm, tubes=[marker], params=IDEAL)
    s = IDEAL.marker_supersample  # marker pixels get the marker rate
    rays = all_rays(carm, s)
    per = [tube_chords(rays, marker, np.full(len(rays), i)).reshape(-1, s * s) for i in (0, 1)]
    ref = [p.mean(axis=1).reshape(64, 64) for p in per]
    np.testing.assert_allclose(res.path_mm["gold"], ref[0] + ref[1], atol=1e-4)
    want = np.where(ref[0] > ref[1], 3, np.where(ref[1] > 0, 8, 0))
    assert np.array_equal(res.label_mask, want)
    # Unlabelled, the same tube is a wire: no label, the lower supersampling rate.
    wire = Tubes(marker.starts, marker.ends, 0.5, "gold")
    plain = render(carm, tubes=[wire], params=IDEAL)
    assert not plain.label_mask.any()
    s = IDEAL.supersample
    rays = all_rays(carm, s)
    ref4 = sum(
        tube_chords(rays, wire, np.full(len(rays), i)).reshape(-1, s * s).mean(axis=1)
        for i in (0, 1)
    )
    np.testing.assert_allclose(plain.path_mm["gold"], ref4.reshape(64, 64), atol=1e-4)


def test_no_balls_leaves_the_frame_bit_identical() -> None:
    carm = small_carm(64)
    th = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    wire = Tubes.from_polyline(
        np.column_stack([8 * np.cos(th), 3 * np.sin(3 * th), 785 + 8 * np.sin(th)]), 0.2
    )
    box = Boxes(
        at_pixel(carm, 20.4, 30.2, 785.0)[None], np.eye(3)[None], np.array([[1, 0.5, 0.25]])
    )
    shifts = motion_shifts_from_velocity([300.0, 100.0], 0.01, n_sub=5)
    for sh in (None, shifts):
        kw = {"boxes": [box], "tubes": [wire], "params": XrayParams(), "motion_shifts_px": sh}
        a = render(carm, rng=np.random.default_rng(5), **kw)
        b = render(carm, rng=np.random.default_rng(5), balls=(), **kw)
        c = render(carm, rng=np.random.default_rng(5), balls=[Balls(np.zeros((0, 3)), 1.0)], **kw)
        for other in (b, c):
            assert np.array_equal(a.image, other.image)
            assert np.array_equal(a.label_mask, other.label_mask)
            assert np.array_equal(a.attenuation, other.attenuation)


def test_bad_balls_are_rejected() -> None:
    z = np.array([[0.0, 0.0, 785.0]])
    with pytest.raises(StentInstantiationError, match="behind"):
        Balls(np.array([[0.0, 0.0, 0.5]]), 1.0)
    with pytest.raises(StentInstantiationError, match=r"Balls\.radius_mm"):
        Balls(z, 0.0)
    with pytest.raises(StentInstantiationError, match=r"Balls\.radius_mm"):
        Balls(z, np.array([1.0, 2.0]))
    with pytest.raises(StentInstantiationError, match=r"Balls\.centers"):
        Balls(np.zeros(3), 1.0)
    with pytest.raises(StentInstantiationError, match=r"Balls\.labels"):
        Balls(z, 1.0, labels=np.array([0]))
    with pytest.raises(StentInstantiationError, match=r"Tubes\.labels"):
        Tubes(z, z + 1.0, 0.5, labels=np.array([1, 2]))
    with pytest.raises(StentInstantiationError, match="unknown material"):
        Balls(z, 1.0, "kryptonite")
    box = Boxes(z, np.eye(3)[None], np.ones((1, 3)))
    with pytest.raises(StentInstantiationError, match="balls must hold Balls"):
        render(small_carm(16), balls=[box])  # type: ignore[list-item]


@pytest.mark.parametrize("form", ["sphere", "cylinder"])
def test_simulator_marker_forms_label_every_marker(design, carm, form: str) -> None:
    opts = RenderOptions(background="none", noise=False, marker_form=form)
    sim = Simulator(design, carm, SceneOptions(distractors=False), opts)
    scene = sim.scene(np.random.default_rng(4))
    frame = sim.render(scene)
    n = len(frame.marker_uv)
    assert n > 0
    assert set(np.unique(frame.label_mask)) == set(range(n + 1))
    uv = np.rint(frame.marker_uv).astype(int)
    assert np.array_equal(frame.label_mask[uv[:, 1], uv[:, 0]], 1 + np.arange(n))
    # Every marker is the one form: a sphere covers the same footprint in every view.
    if form == "sphere":
        area = np.bincount(frame.label_mask.ravel(), minlength=n + 1)[1:]
        assert area.min() >= 3 and area.max() <= 12
    design_frame = Simulator(
        design, carm, SceneOptions(distractors=False), RenderOptions(background="none", noise=False)
    ).render(scene)
    assert not np.array_equal(design_frame.image, frame.image)
    np.testing.assert_array_equal(design_frame.marker_uv, frame.marker_uv)


def test_render_options_marker_form_is_validated() -> None:
    assert RenderOptions().marker_form == "design"
    assert RenderOptions().marker_diameter_mm == 1.0 and RenderOptions().marker_length_mm == 2.0
    with pytest.raises(ValueError, match="marker_form"):
        RenderOptions(marker_form="cube")
    with pytest.raises(ValueError, match="marker_diameter_mm"):
        RenderOptions(marker_form="sphere", marker_diameter_mm=0.1)
    with pytest.raises(ValueError, match="marker_diameter_mm"):
        RenderOptions(marker_diameter_mm=float("nan"))
    with pytest.raises(ValueError, match="marker_length_mm"):
        RenderOptions(marker_length_mm=11.0)
