"""X-ray image formation: materials, analytic chords, Beer–Lambert, noise, markers, motion."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import CArm, project_points
from stent_instantiation.sim.materials import (
    MATERIALS,
    TABLES,
    Spectrum,
    get_material,
    mu_per_mm,
)
from stent_instantiation.sim.xray import (
    Boxes,
    Tubes,
    XrayParams,
    box_chords,
    motion_shifts_from_velocity,
    pixel_rays,
    render,
    supersample_offsets,
    tube_chords,
)

MONO = Spectrum.effective(60.0)
#: No scatter, no blur, one energy: attenuation is exactly Σ μ L (pixel-averaged exp).
IDEAL = XrayParams(spectrum=MONO, scatter_fraction=0.0, detector_blur_sigma_px=0.0)


def small_carm(size: int = 96) -> CArm:
    """A 96 × 96 crop-sized C-arm with the same pixel pitch and distances."""
    return CArm.from_dict(
        {
            "source_to_detector_mm": 1195.0,
            "source_to_isocenter_mm": 785.0,
            "pixel_spacing_mm": 0.7734375,
            "image_size_px": [size, size],
        }
    )


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix (Rodrigues) about a unit axis."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def dense_chord(
    dirs: np.ndarray, centers: np.ndarray, inside, half_range: float = 4.0, step: float = 2e-4
) -> np.ndarray:
    """Chord length by dense sampling along each ray from the source (independent check).

    Samples ``t`` within ``|centers[i]| ± half_range`` mm along the unit direction of ray
    ``i``; ``inside(points (n, S, 3), rows (n,)) -> bool (n, S)``.
    """
    d = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    out = np.zeros(len(d))
    offs = np.arange(-half_range, half_range, step) + step / 2
    for s0 in range(0, len(d), 16):
        rows = np.arange(s0, min(len(d), s0 + 16))
        t = np.linalg.norm(centers[rows], axis=1)[:, None] + offs[None, :]
        pts = d[rows, None, :] * t[..., None]
        out[rows] = inside(pts, rows).sum(axis=1) * step
    return out


# =============================================================================== materials


def test_water_and_gold_match_nist_rows() -> None:
    # μ/ρ water 60 keV 0.2059 cm²/g; gold 100 keV 5.158 cm²/g, ρ 19.32 (NIST).
    assert mu_per_mm("water", [60.0])[0] == pytest.approx(0.02059)
    assert mu_per_mm("gold", 100.0)[0] == pytest.approx(19.32 * 5.158 / 10)


def test_log_log_interpolation_and_edges() -> None:
    e0, e1, m0, m1 = 40.0, 50.0, 0.2683, 0.2269  # water
    e = 45.0
    want = math.exp(
        math.log(m0)
        + (math.log(e) - math.log(e0))
        / (math.log(e1) - math.log(e0))
        * (math.log(m1) - math.log(m0))
    )
    assert TABLES["water_liquid"].evaluate(e) == pytest.approx(want, rel=1e-12)
    iodine = TABLES["I"]
    assert iodine.evaluate(33.1694) == pytest.approx(35.82)  # on the K edge: above
    assert iodine.evaluate(33.16) < 7.0 < iodine.evaluate(33.18)
    au = TABLES["Au"]
    assert au.evaluate(80.7) < 2.2 and au.evaluate(80.75) > 8.0


def test_alloys_use_the_mixture_rule() -> None:
    e = np.array([39.0, 54.5, 68.0])
    steel = get_material("steel_316l")
    want = sum(w * TABLES[t].evaluate(e) for t, w in steel.composition)
    np.testing.assert_allclose(steel.mass_attenuation_cm2_g(e), want)
    nitinol = 0.55 * TABLES["Ni"].evaluate(e) + 0.45 * TABLES["Ti"].evaluate(e)
    np.testing.assert_allclose(mu_per_mm("nitinol", e), 6.45 * nitinol / 10)
    for m in MATERIALS.values():
        assert sum(w for _, w in m.composition) == pytest.approx(1.0)


def test_material_and_spectrum_errors() -> None:
    with pytest.raises(StentInstantiationError, match="unknown material"):
        mu_per_mm("unobtainium", 60.0)
    with pytest.raises(StentInstantiationError, match="within"):
        mu_per_mm("water", 10.0)
    with pytest.raises(StentInstantiationError, match="sum to 1"):
        Spectrum(np.array([40.0, 60.0]), np.array([0.5, 0.6]))


def test_default_spectrum_is_the_binned_kramers_spectrum() -> None:
    s = Spectrum.default()
    assert s.weights.sum() == pytest.approx(1.0)
    k = Spectrum.kramers(80.0, 3.0, 0.2, (20.0, 47.5, 62.5, 80.0))
    np.testing.assert_allclose(s.energies_kev, k.energies_kev, atol=0.8)
    np.testing.assert_allclose(s.weights, k.weights, atol=0.01)
    assert Spectrum.effective(55.0).energies_kev.tolist() == [55.0]


# =============================================================================== chords


def test_box_chord_along_each_axis_through_the_centre_is_the_full_extent() -> None:
    center = np.array([12.0, -7.0, 785.0])
    u0 = center / np.linalg.norm(center)  # box axis 0 along the ray to its centre
    u1 = np.cross(u0, [0.0, 1.0, 0.0])
    u1 /= np.linalg.norm(u1)
    u2 = np.cross(u0, u1)
    half = np.array([1.5, 0.5, 0.25])
    for i in range(3):
        axes = np.roll(np.array([u0, u1, u2]), i, axis=0)  # axis i along the ray
        b = Boxes(center[None], axes[None], half[None])
        assert box_chords(center[None], b)[0] == pytest.approx(2 * half[i], abs=1e-12)


def test_box_chords_match_dense_sampling() -> None:
    rng = np.random.default_rng(3)
    m = 6
    centers = np.column_stack(
        [rng.uniform(-20, 20, m), rng.uniform(-20, 20, m), 785 + rng.uniform(-5, 5, m)]
    )
    axes = random_rotations(rng, m).transpose(0, 2, 1)
    half = rng.uniform(0.2, 2.0, (m, 3))
    b = Boxes(centers, axes, half, "gold")
    idx = np.repeat(np.arange(m), 50)
    target = centers[idx] + rng.uniform(-1.5, 1.5, (idx.size, 3))
    got = box_chords(target, b, idx)

    def inside(p: np.ndarray, rows: np.ndarray) -> np.ndarray:
        j = idx[rows]
        local = np.einsum("nij,nsj->nsi", axes[j], p - centers[j][:, None, :])
        return np.all(np.abs(local) <= half[j][:, None, :], axis=2)

    want = dense_chord(target, centers[idx], inside)
    assert np.mean(got > 0) > 0.5
    np.testing.assert_allclose(got, want, atol=1e-3)


def test_cylinder_crossed_through_its_axis_is_a_diameter() -> None:
    a = np.array([-3.0, 2.0, 785.0])
    b = np.array([3.0, 2.0, 785.0])
    t = Tubes(a[None], b[None], 0.2, "nitinol")
    ray = np.array([[0.5, 2.0, 785.0]])  # perpendicular to the axis, through it (nearly)
    # Exact perpendicularity: axis along x, ray in the y-z plane through the axis point.
    ray_perp = np.array([[0.0, 2.0, 785.0]])
    assert tube_chords(ray_perp, t)[0] == pytest.approx(0.4, abs=1e-9)
    assert tube_chords(ray, t)[0] == pytest.approx(0.4, rel=1e-5)
    hollow = Tubes(a[None], b[None], 1.0, "catheter_polymer", inner_radius_mm=0.6)
    assert tube_chords(ray_perp, hollow)[0] == pytest.approx(0.8, abs=1e-9)


def test_tube_chords_match_dense_sampling_with_mitred_and_hollow_pieces() -> None:
    rng = np.random.default_rng(5)
    k = 8
    a = np.column_stack(
        [rng.uniform(-10, 10, k), rng.uniform(-10, 10, k), 785 + rng.uniform(-3, 3, k)]
    )
    e = rng.normal(size=(k, 3))
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    length = rng.uniform(0.5, 3.0, k)
    b = a + e * length[:, None]

    def tilted(n: int) -> np.ndarray:
        t = e + 0.4 * rng.normal(size=(k, 3))
        return t / np.linalg.norm(t, axis=1, keepdims=True)

    ns, ne = tilted(k), tilted(k)
    ok = (np.einsum("ij,ij->i", ns, e) > 0.6) & (np.einsum("ij,ij->i", ne, e) > 0.6)
    ns[~ok], ne[~ok] = e[~ok], e[~ok]
    for r, ri in ((0.4, 0.0), (1.0, 0.5)):
        tubes = Tubes(a, b, r, "steel_316l", ri, ns, ne)
        idx = np.repeat(np.arange(k), 40)
        # Targets near each piece: along its axis (and a bit beyond), within ~1.3 r of it.
        along = rng.uniform(-0.2, 1.2, idx.size)[:, None] * (b - a)[idx]
        target = a[idx] + along + rng.uniform(-1.3 * r, 1.3 * r, (idx.size, 3))
        got = tube_chords(target, tubes, idx)

        def inside(
            p: np.ndarray, rows: np.ndarray, r: float = r, ri: float = ri, idx: np.ndarray = idx
        ) -> np.ndarray:
            j = idx[rows]
            q = p - a[j][:, None, :]
            ax = np.einsum("nsj,nj->ns", q, e[j])
            rad = np.linalg.norm(q - ax[..., None] * e[j][:, None, :], axis=2)
            after_start = np.einsum("nsj,nj->ns", q, ns[j]) >= 0
            before_end = np.einsum("nsj,nj->ns", p - b[j][:, None, :], ne[j]) <= 0
            return (rad <= r) & (rad >= ri) & after_start & before_end

        want = dense_chord(target, (0.5 * (a + b))[idx], inside, half_range=5.0)
        assert np.mean(got > 0) > 0.3
        np.testing.assert_allclose(got, want, atol=1e-3)


def test_mitred_polyline_joints_neither_overlap_nor_leave_gaps() -> None:
    theta = np.linspace(0, math.radians(100), 6)  # 20° bends
    pts = np.column_stack([10 * np.cos(theta), 10 * np.sin(theta), np.full(6, 785.0)])
    t = Tubes.from_polyline(pts, 0.4, "nitinol", closed=False, max_piece_mm=5.0, tolerance_mm=0.01)
    assert len(t) == 5
    # Consecutive pieces share their cut plane.
    np.testing.assert_allclose(t.end_normals[:-1], t.start_normals[1:])
    rng = np.random.default_rng(0)
    # Multiplicity of random points near the joints: at most one piece.
    p = pts[1:-1][rng.integers(0, 4, 20000)] + rng.uniform(-0.6, 0.6, (20000, 3))

    def inside_piece(i: int, p: np.ndarray) -> np.ndarray:
        a, b = t.starts[i], t.ends[i]
        e = (b - a) / np.linalg.norm(b - a)
        q = p - a
        rad = np.linalg.norm(q - np.outer(q @ e, e), axis=1)
        return (rad <= 0.4) & (q @ t.start_normals[i] >= 0) & ((p - b) @ t.end_normals[i] <= 0)

    mult = sum(inside_piece(i, p).astype(int) for i in range(len(t)))
    assert mult.max() == 1
    # On a joint plane, the two cylinders' cross-sections coincide (no gap).
    for j in range(1, 5):
        n = t.start_normals[j]
        u = np.cross(n, [0, 0, 1.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        s = rng.uniform(-0.6, 0.6, (4000, 2))
        q = pts[j] + s[:, :1] * u + s[:, 1:] * v
        in_prev = inside_piece(j - 1, q - 1e-9 * n)
        in_next = inside_piece(j, q + 1e-9 * n)
        margin = (
            np.abs(
                np.linalg.norm(np.cross(q - pts[j], t.ends[j - 1] - t.starts[j - 1]), axis=1)
                / np.linalg.norm(t.ends[j - 1] - t.starts[j - 1])
                - 0.4
            )
            > 1e-6
        )
        assert np.array_equal(in_prev[margin], in_next[margin])


def test_from_polyline_keeps_the_shape_within_tolerance() -> None:
    th = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    loop = np.column_stack([15 * np.cos(th), 4 * np.sin(5 * th), 785 + 15 * np.sin(th)])
    t = Tubes.from_polyline(loop, 0.2, "nitinol", max_piece_mm=1.0, tolerance_mm=0.01)
    assert t.lengths_mm.max() <= 1.05
    # Every original point lies within ~tolerance of the piece chain.
    a, b = t.starts, t.ends
    d = b - a
    w = np.clip(
        np.einsum("pkj,kj->pk", loop[:, None, :] - a[None], d) / np.einsum("kj,kj->k", d, d), 0, 1
    )
    dist = np.linalg.norm(loop[:, None, :] - (a[None] + w[..., None] * d[None]), axis=2).min(axis=1)
    assert dist.max() < 0.02
    np.testing.assert_allclose(t.ends[-1], t.starts[0])  # closed


# =============================================================================== renderer


def scene_reference(carm: CArm, uv: np.ndarray, sets, pattern: str = "lattice", s: int = 4):
    """Pixel-averaged reference chords (float64) at pixels ``uv (n, 2)``.

    Each primitive is evaluated on the rays of the pixels within 3 px of the projection
    of its (generously padded) bounding points.
    """
    sub = supersample_offsets(s, pattern)
    pix_uv = np.repeat(uv, len(sub), axis=0)
    rays = pixel_rays(carm, (uv[:, None, :] + sub[None]).reshape(-1, 2))
    total = np.zeros(len(rays))
    for obj in sets:
        if isinstance(obj, Tubes):
            fn = tube_chords
            pad = 2 * obj.radius_mm
            ext = np.stack([obj.starts, obj.ends], axis=1)
        else:
            fn = box_chords
            pad = 0.0
            ext = obj.corners()
        for i in range(len(obj)):
            pts = (
                ext[i][:, None, :]
                + pad * np.array([[-1, -1, 0], [1, 1, 0], [-1, 1, 0], [1, -1, 0]])
            ).reshape(-1, 3)
            puv = project_points(pts, carm)
            lo, hi = puv.min(axis=0) - 3, puv.max(axis=0) + 3
            near = np.all((pix_uv >= lo) & (pix_uv <= hi), axis=1)
            rows = np.flatnonzero(near)
            total[rows] += fn(rays[rows], obj, np.full(rows.size, i))
    return total.reshape(len(uv), -1).mean(axis=1)


def test_renderer_chords_match_the_float64_reference() -> None:
    carm = small_carm(96)
    th = np.linspace(0, 2 * np.pi, 600, endpoint=False)
    ring = np.column_stack([8 * np.cos(th), 3 * np.sin(4 * th), 785 + 8 * np.sin(th)])
    wire = Tubes.from_polyline(ring, 0.2, "nitinol")
    cath = Tubes.from_polyline(
        np.column_stack([np.linspace(-2, 3, 30), np.linspace(-30, 30, 30), np.full(30, 780.0)]),
        1.0,
        "catheter_polymer",
        closed=False,
        inner_radius_mm=0.5,
    )
    rng = np.random.default_rng(2)
    boxes = Boxes(
        np.column_stack([rng.uniform(-15, 15, 5), rng.uniform(-15, 15, 5), np.full(5, 790.0)]),
        random_rotations(rng, 5).transpose(0, 2, 1),
        np.tile([1.5, 0.5, 0.25], (5, 1)),
        "gold",
    )
    vv, uu = np.mgrid[0 : carm.height, 0 : carm.width]
    uv = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    shape = (carm.height, carm.width)
    objects = (("nitinol", [wire]), ("catheter_polymer", [cath]), ("gold", [boxes]))
    # One supersampling rate everywhere: every pixel equals the reference.
    same = XrayParams(spectrum=MONO, scatter_fraction=0.0, marker_supersample=4)
    res = render(carm, boxes=[boxes], tubes=[wire, cath], params=same)
    for mat, objs in objects:
        ref = scene_reference(carm, uv, objs).reshape(shape)
        assert ref.max() > 0.1
        np.testing.assert_allclose(res.path_mm[mat], ref, atol=2e-5)
    # Default: 8 x 8 rays in marker pixels, 4 x 4 elsewhere.
    res = render(carm, boxes=[boxes], tubes=[wire, cath], params=IDEAL)
    for mat, objs in objects:
        ref4 = scene_reference(carm, uv, objs).reshape(shape)
        ref8 = scene_reference(carm, uv, objs, s=8).reshape(shape)
        got = res.path_mm[mat]
        ok = (np.abs(got - ref4) < 2e-5) | (np.abs(got - ref8) < 2e-5)
        assert ok.all()
        if mat == "gold":
            np.testing.assert_allclose(got, ref8, atol=2e-5)
            # Pixels hit by the box of each label carry that label.
            assert np.array_equal(res.label_mask > 0, ref8 > 0)
            assert set(np.unique(res.label_mask)) == {0, 1, 2, 3, 4, 5}


def test_beer_lambert_on_a_uniform_slab() -> None:
    carm = small_carm(64)
    bg = SimpleNamespace(water_mm=np.full((64, 64), 100.0), bone_mm=np.full((64, 64), 10.0))
    res = render(carm, background=bg, params=IDEAL)
    mu_w, mu_b = mu_per_mm("water", 60.0)[0], mu_per_mm("bone_cortical", 60.0)[0]
    np.testing.assert_allclose(res.attenuation, 100 * mu_w + 10 * mu_b, rtol=2e-6)
    # Polychromatic: −ln Σ w exp(−μ(E) L).
    spec = Spectrum.default()
    poly = render(carm, background=bg, params=XrayParams(spectrum=spec, scatter_fraction=0.0))
    t = spec.weights * np.exp(
        -100 * mu_per_mm("water", spec.energies_kev)
        - 10 * mu_per_mm("bone_cortical", spec.energies_kev)
    )
    np.testing.assert_allclose(poly.attenuation, -np.log(t.sum()), rtol=2e-6)
    # A steel slab box perpendicular to z: attenuation μ t |d| at every pixel centre.
    slab = Boxes(
        np.array([[0.0, 0.0, 700.0]]), np.eye(3)[None], np.array([[80.0, 80.0, 0.5]]), "steel_316l"
    )
    res = render(carm, boxes=[slab], params=IDEAL)
    vv, uu = np.mgrid[0:64, 0:64]
    d = pixel_rays(carm, np.column_stack([uu.ravel(), vv.ravel()]))
    want = mu_per_mm("steel_316l", 60.0)[0] * 1.0 * np.linalg.norm(d, axis=1)
    np.testing.assert_allclose(res.attenuation.ravel(), want, rtol=1e-5)


def test_iodine_and_scatter_on_a_uniform_field() -> None:
    carm = small_carm(48)
    bg = SimpleNamespace(water_mm=np.full((48, 48), 150.0), bone_mm=np.zeros((48, 48)))
    iod = np.full((48, 48), 20.0)
    p = XrayParams(spectrum=MONO, scatter_fraction=0.5, iodine_mg_per_ml=15.0)
    res = render(carm, background=bg, iodine_mm=iod, params=p)
    mu_i = TABLES["I"].evaluate(60.0) * 15.0 * 1e-4  # (μ/ρ) × c, 1/mm
    want = 150 * mu_per_mm("water", 60.0)[0] + 20 * mu_i - math.log(1.5)
    np.testing.assert_allclose(res.attenuation, want, rtol=1e-5)
    np.testing.assert_allclose(res.scatter, 0.5 * res.primary, rtol=1e-4)


def test_output_mapping_is_the_documented_one(carm: CArm) -> None:
    box = Boxes(np.array([[0.0, 0.0, 785.0]]), np.eye(3)[None], np.array([[1.5, 0.5, 0.25]]))
    for bits in (12, 16):
        p = XrayParams(bits=bits)
        res = render(carm, boxes=[box], params=p)
        assert res.image.dtype == np.uint16
        assert res.log_scale == 2 ** (bits - 4)
        want = np.clip(res.attenuation * res.log_scale, 0, 2**bits - 1)
        assert np.abs(res.image.astype(float) - want).max() <= 0.5 + 1e-3
        assert res.image.max() > 0 and res.image[0, 0] == 0  # flat field: attenuation 0


@pytest.mark.parametrize("threshold", [None, 50.0])
def test_flat_field_noise_is_poisson(threshold: float | None) -> None:
    carm = small_carm(256)
    n0 = 400.0
    p = XrayParams(
        photons_per_pixel=n0, detector_blur_sigma_px=0.0, gaussian_above_quanta=threshold
    )
    res = render(carm, params=p, rng=np.random.default_rng(11))
    c = res.counts.astype(float)
    assert c.mean() == pytest.approx(n0, rel=0.005)
    assert c.var() == pytest.approx(n0, rel=0.03)
    # Through the log (delta method): var(−ln(I / N0)) ≈ 1 / N0.
    a = -np.log(np.maximum(c, 0.5) / res.n0)
    assert a.var() == pytest.approx(1.0 / n0, rel=0.05)
    img = res.image.astype(float) / res.log_scale
    assert img.var() == pytest.approx(a.clip(0).var(), rel=0.02)


def test_noise_is_deterministic_for_a_seed(carm: CArm) -> None:
    box = Boxes(np.array([[3.0, -2.0, 785.0]]), np.eye(3)[None], np.array([[1.5, 0.5, 0.25]]))
    bg = SimpleNamespace(water_mm=np.full((512, 512), 180.0), bone_mm=np.zeros((512, 512)))
    kw = dict(boxes=[box], background=bg, params=XrayParams(aec_quanta=300))
    a = render(carm, rng=np.random.default_rng(7), **kw).image
    b = render(carm, rng=np.random.default_rng(7), **kw).image
    c = render(carm, rng=np.random.default_rng(8), **kw).image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_aec_sets_the_quanta_behind_the_patient() -> None:
    carm = small_carm(64)
    bg = SimpleNamespace(water_mm=np.full((64, 64), 200.0), bone_mm=np.zeros((64, 64)))
    res = render(carm, background=bg, params=XrayParams(aec_quanta=400.0))
    assert res.primary[16:48, 16:48].mean() == pytest.approx(400.0, rel=1e-4)
    assert res.n0 > 10 * 400.0


def inside_polygon(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Points ``(n, 2)`` inside the convex polygon ``poly (m, 2)`` (either winding)."""
    cross = []
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        cross.append((b[0] - a[0]) * (pts[:, 1] - a[1]) - (b[1] - a[1]) * (pts[:, 0] - a[0]))
    c = np.array(cross)
    return np.all(c >= 0, axis=0) | np.all(c <= 0, axis=0)


def projected_footprint(carm: CArm, box: Boxes) -> tuple[np.ndarray, np.ndarray]:
    """(centre inside, square overlaps) masks (H, W) of the box's projected outline."""
    import cv2

    uv = project_points(box.corners()[0], carm)
    hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(float)
    u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 2
    u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 2
    vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
    pts = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    centre = inside_polygon(pts, hull)
    g = np.linspace(-0.5, 0.5, 11)
    touch = np.zeros(len(pts), bool)
    for du in g:
        for dv in g:
            touch |= inside_polygon(pts + np.array([du, dv]), hull)
    full_c = np.zeros((carm.height, carm.width), bool)
    full_t = np.zeros((carm.height, carm.width), bool)
    full_c[vv.ravel(), uu.ravel()] = centre
    full_t[vv.ravel(), uu.ravel()] = touch
    return full_c, full_t


@pytest.mark.parametrize("frac", [(0.0, 0.0), (0.25, 0.1), (0.5, 0.5), (0.37, 0.81), (0.9, 0.33)])
def test_isolated_marker_centroid_and_label_mask(carm: CArm, frac: tuple[float, float]) -> None:
    # Place a 3 × 1 × 0.5 mm gold box so that its centre projects to (180 + fu, 300 + fv).
    z = 785.0
    u, v = 180.0 + frac[0], 300.0 + frac[1]
    x, y = pixel_rays(carm, np.array([[u, v]]))[0, :2] * z
    axes = rotation([0, 0, 1], 0.5 + frac[0])[None].transpose(0, 2, 1)
    box = Boxes(np.array([[x, y, z]]), axes, np.array([[1.5, 0.5, 0.25]]), "gold", np.array([7]))
    res = render(carm, boxes=[box], params=XrayParams())  # noise-free, detector blur on
    want = project_points(box.centers, carm)[0]
    np.testing.assert_allclose(want, [u, v], atol=1e-9)
    vv, uu = np.mgrid[0 : carm.height, 0 : carm.width]
    # Intensity-weighted centroid of the attenuation (background 0 here) ...
    a = res.attenuation
    cen = np.array([(a * uu).sum(), (a * vv).sum()]) / a.sum()
    assert np.abs(cen - want).max() < 0.05
    # ... and of the transmission deficit 1 − I/I_bg, linear in each pixel's covered
    # fraction, which stays unbiased without detector blur too (the −log of saturated
    # partial-volume pixels is not: 0.1–0.2 px toward pixel centres).
    sharp = render(carm, boxes=[box], params=XrayParams(detector_blur_sigma_px=0.0))
    w = 1.0 - np.exp(-sharp.attenuation)
    cen_w = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
    assert np.abs(cen_w - want).max() < 0.05
    # The label mask covers the projected box and only pixels that the outline reaches.
    centre, touch = projected_footprint(carm, box)
    assert np.all(res.label_mask[centre] == 7)
    assert set(np.unique(res.label_mask)) == {0, 7}
    assert not np.any(res.label_mask[~touch])
    assert res.marker_chord_mm.max() == pytest.approx(0.5, rel=0.01)


def test_motion_blur_spreads_the_marker_along_the_shift(carm: CArm) -> None:
    z = 785.0
    x, y = pixel_rays(carm, np.array([[256.3, 240.6]]))[0, :2] * z
    box = Boxes(np.array([[x, y, z]]), np.eye(3)[None], np.array([[0.5, 0.5, 0.25]]), "gold")
    p = XrayParams(detector_blur_sigma_px=0.0)
    still = render(carm, boxes=[box], params=p)
    shifts = motion_shifts_from_velocity([600.0, 0.0], 0.01, n_sub=9)  # 6 px along u
    np.testing.assert_allclose(shifts[:, 0], np.linspace(-8 / 3, 8 / 3, 9))
    moving = render(carm, boxes=[box], params=p, motion_shifts_px=shifts)
    vv, uu = np.mgrid[0 : carm.height, 0 : carm.width]

    def moments(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = 1.0 - np.exp(-a)
        m = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
        var = np.array([(w * (uu - m[0]) ** 2).sum(), (w * (vv - m[1]) ** 2).sum()]) / w.sum()
        return m, var

    m0, v0 = moments(still.attenuation)
    m1, v1 = moments(moving.attenuation)
    np.testing.assert_allclose(m1, m0, atol=0.05)
    assert v1[0] == pytest.approx(v0[0] + np.var(shifts[:, 0]), rel=0.05)
    assert v1[1] == pytest.approx(v0[1], rel=0.05)
    # The label mask is the exposure-midpoint (unshifted) one.
    assert np.array_equal(moving.label_mask, still.label_mask)
    np.testing.assert_allclose(moving.marker_chord_mm, still.marker_chord_mm, atol=1e-6)


def test_supersample_lattice_is_n_rooks() -> None:
    for s in (2, 3, 4, 5):
        off = supersample_offsets(s)
        n = s * s
        assert off.shape == (n, 2)
        for col in range(2):
            idx = np.sort(np.rint((off[:, col] + 0.5) * n - 0.5).astype(int))
            assert np.array_equal(idx, np.arange(n))
    grid = supersample_offsets(3, "grid")
    assert sorted(set(np.round(grid[:, 0], 9))) == pytest.approx([-1 / 3, 0.0, 1 / 3])


def test_bad_inputs_are_rejected(carm: CArm) -> None:
    with pytest.raises(StentInstantiationError, match="behind"):
        Boxes(np.array([[0.0, 0.0, 0.1]]), np.eye(3)[None], np.array([[1.0, 1.0, 1.0]]))
    with pytest.raises(StentInstantiationError, match="orthonormal"):
        Boxes(np.array([[0.0, 0.0, 785.0]]), 2 * np.eye(3)[None], np.array([[1.0, 1.0, 1.0]]))
    with pytest.raises(StentInstantiationError, match="unknown material"):
        Tubes(np.array([[0.0, 0, 700]]), np.array([[1.0, 0, 700]]), 0.2, "kryptonite")
    with pytest.raises(StentInstantiationError, match="shape"):
        render(
            carm, background=SimpleNamespace(water_mm=np.zeros((3, 3)), bone_mm=np.zeros((3, 3)))
        )
    with pytest.raises(StentInstantiationError, match=r"XrayParams\.bits"):
        XrayParams(bits=20)


def test_full_motion_sampling_is_the_mean_of_shifted_static_frames() -> None:
    carm = small_carm(64)
    z = 785.0
    x, y = pixel_rays(carm, np.array([[30.2, 33.7]]))[0, :2] * z
    box = Boxes(
        np.array([[x, y, z]]), rotation([0, 0, 1], 0.3).T[None], np.array([[1.5, 0.5, 0.25]])
    )
    shifts = np.array([[-2.0, 1.0], [0.0, 0.0], [3.0, -1.0]])  # whole pixels: exact rolls

    def rolled_mean(img: np.ndarray) -> np.ndarray:
        return np.mean([np.roll(img, (int(dv), int(du)), axis=(0, 1)) for du, dv in shifts], 0)

    p = XrayParams(spectrum=MONO, scatter_fraction=0.0, detector_blur_sigma_px=0.0)
    full = XrayParams(
        spectrum=MONO, scatter_fraction=0.0, detector_blur_sigma_px=0.0, motion_full_sampling=True
    )
    still = render(carm, boxes=[box], params=p)
    moving = render(carm, boxes=[box], params=full, motion_shifts_px=shifts)
    np.testing.assert_allclose(moving.primary, rolled_mean(still.primary), rtol=1e-5)
    # The default (one shift per supersample ray) has the same total deficit.
    fast = render(carm, boxes=[box], params=p, motion_shifts_px=shifts)
    n0 = p.photons_per_pixel
    assert (n0 - fast.primary).sum() == pytest.approx((n0 - moving.primary).sum(), rel=0.02)
    # A moving background is shifted the same way (away from the replicated border).
    ramp = np.tile(np.linspace(150.0, 200.0, 64), (64, 1)) + np.linspace(0, 20, 64)[:, None]
    bg = SimpleNamespace(water_mm=ramp, bone_mm=np.zeros((64, 64)))
    still_bg = render(carm, background=bg, params=p)
    moving_bg = render(carm, background=bg, params=p, motion_shifts_px=shifts)
    inner = (slice(4, -4), slice(4, -4))
    np.testing.assert_allclose(
        moving_bg.primary[inner], rolled_mean(still_bg.primary)[inner], rtol=1e-5
    )
    fixed = XrayParams(
        spectrum=MONO,
        scatter_fraction=0.0,
        detector_blur_sigma_px=0.0,
        motion_includes_background=False,
    )
    np.testing.assert_allclose(
        render(carm, background=bg, params=fixed, motion_shifts_px=shifts).primary,
        still_bg.primary,
        rtol=1e-6,
    )


def test_boxes_from_rotations_and_defaults() -> None:
    R = rotation([1.0, 2.0, 0.5], 0.7)
    b = Boxes.from_rotations(np.array([[1.0, 2.0, 785.0]]), R[None], [3.0, 1.0, 0.5])
    np.testing.assert_allclose(b.axes[0], R.T)
    np.testing.assert_allclose(b.half_extents[0], [1.5, 0.5, 0.25])
    assert b.labels.tolist() == [1] and b.material == "gold"
    # A ray along the box's long axis through its centre crosses 3 mm.
    c = b.centers[0]
    d = R[:, 0]
    o = c - 10.0 * d
    assert box_chords(d[None], b, origins=o)[0] == pytest.approx(3.0, abs=1e-12)
