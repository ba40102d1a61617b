"""Four-marker segments checked against their neighbours' prediction."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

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
