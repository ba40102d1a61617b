"""Four-marker segments checked against their neighbours' prediction."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation, Slerp

from stent_instantiation.geometry.carm import load_carm, pixels_to_normalized, project_points
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import config_dir
from stent_instantiation.pose.neighbour_prior import (
    NeighbourPriorConfig,
    NeighbourPriorError,
    check_weak_segments,
)
from stent_instantiation.sim.deployment import DeploymentParams, deploy

CONFIG = config_dir()


@pytest.fixture(scope="module")
def straight():
    """A rigid (straight) iliac graft seen at 30 deg: exact poses and centres."""
    design = load_design(CONFIG / "designs" / "iliac.yaml")
    carm = load_carm(CONFIG / "carm" / "flat_panel_512.yaml").with_angles(30.0, 0.0)
    rng = np.random.default_rng(3)
    dep = deploy(design, DeploymentParams.random(rng, "rigid"), rng)
    R_ci, t_ci = carm.camera_from_isocenter()
    R, t = dep.in_camera(R_ci, t_ci)
    cam = dep.marker_positions @ R_ci.T + t_ci
    uv = project_points(cam.reshape(-1, 3), carm).reshape(*cam.shape[:2], 2)
    xy = pixels_to_normalized(uv.reshape(-1, 2), carm).reshape(uv.shape)
    P = np.stack([design.segment_markers_local(i) for i in range(len(design.segments))])
    z = np.array([s.center_height_mm for s in design.segments])
    return design, carm, R, t, P, xy, z


def test_an_alias_pose_of_a_four_marker_segment_is_replaced(straight) -> None:
    _, carm, R, t, P, xy, z = straight
    seen = np.ones(P.shape[:2], bool)
    seen[2, 1] = False  # segment 2 lost one marker
    bad_R, bad_t = R.copy(), t.copy()
    bad_R[2] = Rotation.from_rotvec([0.0, 1.2, 0.3]).as_matrix() @ R[2]  # ~70 deg off
    bad_t[2] = t[2] + [3.0, -4.0, 250.0]
    usable = np.ones(len(R), bool)
    got_R, got_t, changed = check_weak_segments(
        bad_R, bad_t, P, xy, seen, usable, z, float(carm.f_px[0])
    )
    assert changed.tolist() == [False, False, True, False, False, False]
    np.testing.assert_allclose(got_R[2], R[2], atol=1e-6)
    np.testing.assert_allclose(got_t[2], t[2], atol=1e-4)
    np.testing.assert_array_equal(got_R[[0, 1, 3, 4, 5]], bad_R[[0, 1, 3, 4, 5]])


def test_right_poses_and_five_marker_segments_are_kept(straight) -> None:
    _, carm, R, t, P, xy, z = straight
    seen = np.ones(P.shape[:2], bool)
    seen[4, 0] = False
    usable = np.ones(len(R), bool)
    got_R, _, changed = check_weak_segments(R, t, P, xy, seen, usable, z, float(carm.f_px[0]))
    assert not changed.any()
    np.testing.assert_array_equal(got_R, R)
    # A wrong pose of a *five*-marker segment is not this step's business.
    wrong = R.copy()
    wrong[1] = Rotation.from_rotvec([0.5, 0.0, 0.0]).as_matrix() @ R[1]
    _, _, changed = check_weak_segments(wrong, t, P, xy, seen, usable, z, float(carm.f_px[0]))
    assert not changed.any()
    # Disabled: nothing happens.
    _, _, changed = check_weak_segments(
        wrong, t, P, xy, seen, usable, z, 1.0, NeighbourPriorConfig(enabled=False)
    )
    assert not changed.any()


def test_bad_input_is_rejected(straight) -> None:
    _, _, R, t, P, xy, z = straight
    with pytest.raises(NeighbourPriorError, match="usable"):
        check_weak_segments(R, t, P, xy, np.ones(P.shape[:2], bool), [True], z, 1.0)
    with pytest.raises(NeighbourPriorError, match="rotation_sigma_deg"):
        NeighbourPriorConfig(rotation_sigma_deg=0.0)


def test_a_segment_posed_from_its_neighbours_is_reported_ambiguous(straight) -> None:
    from stent_instantiation.classify import classify_markers
    from stent_instantiation.pipeline import (
        Instantiator,
        InstantiatorConfig,
        refine_segment_poses,
    )
    from stent_instantiation.pose.radial_scale import RadialScaleConfig
    from stent_instantiation.pose.status import SegmentStatus

    design, carm, R, _, P, xy, _ = straight
    n, m = P.shape[:2]
    uv = (xy * carm.f_px + carm.K[:2, 2]).reshape(-1, 2)
    keep = np.ones(n * m, bool)
    keep[2 * m + 1] = False  # segment 2 loses one marker
    labels = np.column_stack([np.repeat(np.arange(n), m), np.tile(np.arange(m), n)])[keep]
    cls = classify_markers(design, carm, uv[keep], known=labels)
    # Force an alias pose on segment 2, as RPnP sometimes returns with four markers.
    seg = cls.segments[2]
    alias = Rotation.from_rotvec([0.0, 1.2, 0.3]).as_matrix() @ seg.R
    segs = list(cls.segments)
    segs[2] = type(seg)(**{**seg.__dict__, "R": alias, "t": seg.t + [3.0, -4.0, 250.0]})
    forced = type(cls)(tuple(segs), cls.labels, cls.timings_ms)
    # Without the radial-scale fit (which, on exact data, also walks out of this alias).
    rigid = InstantiatorConfig(radial_scale=RadialScaleConfig(enabled=False))
    refined = refine_segment_poses(design, carm, uv[keep], forced, rigid)
    assert refined.resolved_from_neighbours.tolist() == [False, False, True, False, False, False]
    np.testing.assert_allclose(refined.R[2], R[2], atol=1e-5)
    statuses = refined.statuses(forced)
    assert statuses[2] == SegmentStatus.AMBIGUOUS
    assert all(s == SegmentStatus.OK for i, s in enumerate(statuses) if i != 2)
    # The exact frame itself: nothing is re-solved, every segment stays ok.
    result = Instantiator(design, carm).solve(uv[keep], known=labels)
    assert all(s.status == SegmentStatus.OK for s in result.segments)


# Recorded inputs of check_weak_segments: three warm frames of the segment_pose node on
# the simulated fenestrated stream at 3 fps (bench/pipeline_latency.py's, seed 0), three
# of a thoracic stream at 15 fps (seed 3), with the node's real detections.
RECORDED = Path(__file__).parent / "data" / "neighbour_prior_frames.npz"


def _recorded() -> list[tuple]:
    data = np.load(RECORDED)
    keys = ("R", "t", "markers", "xy", "seen", "usable", "z", "f")
    n = len({k.split("_")[0] for k in data.files})
    return [tuple(data[f"{i}_{k}"] for k in keys) for i in range(n)]


def _reference(R, t, P, xy, seen, usable, z, f):
    """The check as it was written first: scipy's MINPACK LM, finite-difference Jacobian,
    scipy rotations; here run to full convergence (tolerances 1e-15) for the optimum."""
    cfg = NeighbourPriorConfig()
    R, t = R.copy(), t.copy()
    counts = seen.sum(1)
    weak = usable & (counts <= cfg.max_markers) & (counts >= 4)
    good = np.flatnonzero(usable & (counts > cfg.max_markers))
    changed = np.zeros(len(R), bool)
    k = (
        f / cfg.marker_sigma_px,
        np.degrees(1.0) / cfg.rotation_sigma_deg,
        1 / cfg.position_sigma_mm,
    )
    for i in np.flatnonzero(weak):
        below, above = good[good < i], good[good > i]
        if len(below) and len(above):
            j, h = below[-1], above[0]
            w = (z[i] - z[j]) / (z[h] - z[j])
            Rp = Slerp([0.0, 1.0], Rotation.from_matrix(R[[j, h]]))([w]).as_matrix()[0]
            tp = (1 - w) * t[j] + w * t[h]
        elif len(below) or len(above):
            j = below[-1] if len(below) else above[0]
            Rp, tp = R[j], t[j] + R[j][:, 2] * (z[i] - z[j])
        else:
            continue
        Pi, mi = P[i][seen[i]], xy[i][seen[i]]

        def res(x, Pi=Pi, mi=mi, Rp=Rp, tp=tp):
            X = Pi @ (Rotation.from_rotvec(x[:3]).as_matrix() @ Rp).T + x[3:]
            r = (X[:, :2] / X[:, 2:3] - mi) * k[0]
            return np.concatenate([r.ravel(), x[:3] * k[1], (x[3:] - tp) * k[2]])

        x_rpnp = np.concatenate([Rotation.from_matrix(R[i] @ Rp.T).as_rotvec(), t[i]])
        rpnp = best = float(np.sum(res(x_rpnp) ** 2))
        best_x = x_rpnp
        if rpnp <= cfg.min_improvement:
            continue
        for x0 in (np.concatenate([np.zeros(3), tp]), x_rpnp):
            sol = least_squares(res, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
            if float(np.sum(sol.fun**2)) < best:
                best_x, best = sol.x, float(np.sum(sol.fun**2))
        if best < rpnp - cfg.min_improvement:
            R[i] = Rotation.from_rotvec(best_x[:3]).as_matrix() @ Rp
            t[i] = best_x[3:]
            changed[i] = True
    return R, t, changed


def test_recorded_frames_reach_the_optimum_of_the_finite_difference_solver() -> None:
    # The batched analytic-Jacobian LM converges to the same minima as scipy's: same
    # segments changed, poses within 1e-7 (rotation entries) and 1e-6 mm of the fully
    # converged optimum (the first implementation, scipy's default tolerances, stopped
    # up to 1.2e-6 / 3.2e-6 mm short of it on these frames).
    frames = _recorded()
    n_changed = 0
    for R, t, P, xy, seen, usable, z, f in frames:
        got_R, got_t, changed = check_weak_segments(R, t, P, xy, seen, usable, z, float(f))
        ref_R, ref_t, ref_changed = _reference(R, t, P, xy, seen, usable, z, float(f))
        np.testing.assert_array_equal(changed, ref_changed)
        np.testing.assert_allclose(got_R, ref_R, rtol=0, atol=1e-7)
        np.testing.assert_allclose(got_t, ref_t, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(got_R[~changed], R[~changed])
        n_changed += int(changed.sum())
    assert n_changed >= 6  # the frames do exercise the re-solve


def test_the_analytic_jacobian_matches_finite_differences() -> None:
    from stent_instantiation.pose import neighbour_prior as npr

    rng = np.random.default_rng(11)
    B, q = 4, 4
    Rp = Rotation.from_rotvec(rng.normal(size=(B, 3))).as_matrix()
    x = np.concatenate(
        [rng.normal(size=(B, 3)) * 0.3, rng.normal(size=(B, 3)) * 5 + [0, 0, 700]], 1
    )
    x[0, :3] = 0.0  # the small-angle series
    c = np.full((B, q), 500.0)
    c[1, 3] = 0.0  # a padded marker
    pr = npr._Problems(
        rng.normal(size=(B, q, 3)) * 10, c, rng.normal(size=(B, q, 2)) * 0.02, Rp,
        x[:, 3:] + 1.0, 2.86, 0.2,
    )  # fmt: skip

    def residuals(x):
        _, proj, _, _, _ = npr._markers(x, pr, False)
        r = ((proj - pr.m) * pr.c[..., None]).reshape(B, -1)
        return np.concatenate([r, npr._prior(x, pr)], axis=1)

    r = residuals(x)
    Jn = np.stack([(residuals(x + h) - residuals(x - h)) / 2e-6 for h in 1e-6 * np.eye(6)], axis=-1)
    E, H, g = npr._linearise(x, pr)
    np.testing.assert_allclose(E, np.sum(r * r, axis=1), rtol=1e-12)
    np.testing.assert_allclose(npr._cost(x, pr), E, rtol=1e-12)
    np.testing.assert_allclose(H, np.einsum("bki,bkj->bij", Jn, Jn), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(g, np.einsum("bki,bk->bi", Jn, r), rtol=1e-6, atol=1e-6)


def test_the_float_minimiser_reaches_the_batched_minima() -> None:
    # A frame's few re-solves run on Python floats (_minimise_small); the batched numpy
    # LM is the same algorithm: same minima to far below the tolerances of the poses
    # (1e-6 mm, 1e-6 deg), and a rounding-level difference in the costs.
    from stent_instantiation.pose import neighbour_prior as npr

    captured = []
    small = npr._minimise_small

    def spy(x, pr, max_nfev):
        captured.append((x.copy(), pr, max_nfev))
        return small(x, pr, max_nfev)

    npr._minimise_small = spy
    try:
        for R, t, P, xy, seen, usable, z, f in _recorded():
            check_weak_segments(R, t, P, xy, seen, usable, z, float(f))
    finally:
        npr._minimise_small = small
    assert len(captured) >= 6 and all(len(x) <= npr._FLOATS_MAX_PROBLEMS for x, _, _ in captured)
    for x0, pr, max_nfev in captured:
        x_f, E_f = small(x0, pr, max_nfev)
        x_b, E_b = npr._minimise(x0, pr, max_nfev)
        np.testing.assert_allclose(E_f, E_b, rtol=1e-12)
        np.testing.assert_allclose(x_f[:, :3], x_b[:, :3], rtol=0, atol=1e-8)  # rad
        np.testing.assert_allclose(x_f[:, 3:], x_b[:, 3:], rtol=0, atol=1e-7)  # mm
        # one float linearisation is the batched one to rounding
        for b in range(len(x0)):
            on = pr.c[b] != 0
            one = (
                pr.P[b][on].tolist(), pr.c[b][on].tolist(), pr.m[b][on].tolist(),
                pr.Rp[b].tolist(), pr.tp[b].tolist(), pr.k_rot, pr.k_pos,
            )  # fmt: skip
            E1, H1, g1 = npr._linearise_floats(x0[b].tolist(), one)
            E, H, g = npr._linearise(x0[b : b + 1], pr.take(np.array([b])))
            np.testing.assert_allclose(E1, E[0], rtol=1e-12)
            np.testing.assert_allclose(H1, H[0][np.tril_indices(6)], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(g1, g[0], rtol=1e-9, atol=1e-9)


def test_the_float_minimiser_on_a_bad_start_and_on_many_problems() -> None:
    from stent_instantiation.pose import neighbour_prior as npr

    rng = np.random.default_rng(5)
    B, q = 2, 4
    pr = npr._Problems(
        rng.normal(size=(B, q, 3)) * 10, np.full((B, q), 500.0), rng.normal(size=(B, q, 2)) * 0.02,
        np.broadcast_to(np.eye(3), (B, 3, 3)).copy(), np.array([[0.0, 0.0, 700.0]] * B), 2.86, 0.2,
    )  # fmt: skip
    x0 = np.array([[0.1, 0.0, 0.0, 0.0, 0.0, 700.0], [np.nan, 0, 0, 0, 0, 700.0]])
    # a NaN start: the batched minimiser's answer (the problem is not moved)
    x_f, E_f = npr._minimise_small(x0, pr, 100)
    x_b, E_b = npr._minimise(x0, pr, 100)
    np.testing.assert_array_equal(np.isnan(E_f), np.isnan(E_b))
    np.testing.assert_allclose(x_f[0], x_b[0], atol=1e-7)
    assert np.isnan(x_f[1, 0]) and np.isnan(E_f[1])
    # more problems than the float path takes: the batched minimiser, bit for bit
    many = npr._FLOATS_MAX_PROBLEMS + 1
    rows = np.zeros(many, dtype=np.int64)
    x_m, E_m = npr._minimise_small(np.repeat(x0[:1], many, 0), pr.take(rows), 100)
    x_mb, E_mb = npr._minimise(np.repeat(x0[:1], many, 0), pr.take(rows), 100)
    np.testing.assert_array_equal(x_m, x_mb)
    np.testing.assert_array_equal(E_m, E_mb)
