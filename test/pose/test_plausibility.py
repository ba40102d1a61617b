"""Plausibility of segment poses: source-detector range, field of view, scale, neighbours."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stent_instantiation.pose.plausibility import (
    PlausibilityConfig,
    PlausibilityError,
    radial_scale_band,
    segment_plausibility,
)
from stent_instantiation.pose.radial_scale import RadialScaleConfig


@pytest.fixture(scope="module")
def graft(design):
    """The fenestrated design's markers and centre heights, straight along the image's v axis."""
    n = len(design.segments)
    P = np.stack([design.segment_markers_local(i) for i in range(n)])
    heights = np.array([s.center_height_mm for s in design.segments])
    R = np.repeat(Rotation.from_rotvec([np.pi / 2, 0, 0]).as_matrix()[None], n, axis=0)
    # Segment frame z (the graft axis) -> camera -y: the graft runs up the image.
    t = np.column_stack([np.zeros(n), -(heights - heights.mean()), np.full(n, 785.0)])
    return P, heights, R, t


def _check(graft, carm, R=None, t=None, scale=None, **kwargs):
    P, heights, R0, t0 = graft
    R = R0 if R is None else R
    t = t0 if t is None else t
    scale = np.ones(len(P)) if scale is None else scale
    return segment_plausibility(R, t, scale, P, heights, carm, **kwargs)


def test_a_straight_graft_at_the_isocentre_is_plausible(graft, carm) -> None:
    res = _check(graft, carm)
    assert res.plausible.all() and res.n_implausible == 0
    assert res.reasons == ("",) * len(res.plausible)


def test_a_segment_beyond_the_detector_or_behind_the_source_is_not(graft, carm) -> None:
    t = graft[3].copy()
    t[1, 2] = 7500.0  # the 27-point cluster of issue #19 was solved at 7.5 m
    t[3, 2] = 20.0  # 20 mm from the focal spot
    res = _check(graft, carm, t=t, neighbours=False)
    assert res.plausible.tolist() == [True, False, True, False, True]
    assert "depth" in res.reasons[1] and "1145" in res.reasons[1]
    assert "depth" in res.reasons[3] and "[50," in res.reasons[3]


def test_a_segment_outside_the_field_of_view_is_not(graft, carm) -> None:
    t = graft[3].copy()
    t[0, 0] = 200.0  # 200 mm off the central ray at 785 mm: ~390 px off the centre
    res = _check(graft, carm, t=t, neighbours=False)
    assert res.plausible.tolist() == [False, True, True, True, True]
    assert "outside the 512 x 512 image" in res.reasons[0]
    # The margin lets a segment at the image's edge keep a marker just outside it.
    t[0, 0] = 125.0 + 0.05 * 512 * 785 / carm.f_px[0]
    assert _check(graft, carm, t=t, neighbours=False).plausible[0]


def test_the_radial_scale_must_lie_inside_its_prior(graft, carm) -> None:
    lo, hi = radial_scale_band(RadialScaleConfig(), PlausibilityConfig())
    sigma = math.hypot(0.1, 0.02)
    assert lo == pytest.approx(math.exp(-4 * sigma)) and hi == pytest.approx(1.4)
    scale = np.array([0.85, lo * 0.99, 1.0, 1.4, 1.1])  # 1.4: at the fit's clip
    res = _check(graft, carm, scale=scale, neighbours=False)
    assert res.plausible.tolist() == [True, False, True, False, True]
    assert "radial scale 1.400" in res.reasons[3]


def test_one_segment_far_across_the_view_is_the_one_blamed(graft, carm) -> None:
    t = graft[3].copy()
    t[2, 0] += 120.0  # sideways: more than 2 x the design spacing from every other segment
    res = _check(graft, carm, t=t)
    assert res.plausible.tolist() == [True, True, False, True, True]
    assert "across the view" in res.reasons[2]
    # Along the viewing ray the same offset is a depth error, not an implausible pose.
    t = graft[3].copy()
    t[2, 2] += 120.0
    assert _check(graft, carm, t=t).plausible.all()


def test_two_segments_on_top_of_each_other_are_both_blamed(graft, carm) -> None:
    t = graft[3].copy()
    t[3] = t[0] + [0.0, 0.0, 0.5]  # segments 0 and 3 (71 mm apart on the design) coincide
    # With the others posed, 3 is also too far across the view from 4: 3 alone is blamed.
    assert _check(graft, carm, t=t).plausible.tolist() == [True, True, True, False, True]
    # Alone, neither can be told from the other.
    checked = np.array([True, False, False, True, False])
    res = _check(graft, carm, t=t, checked=checked)
    assert res.plausible.tolist() == [False, True, True, False, True]
    assert "0.5 mm away" in res.reasons[0] and "from segment 3's" in res.reasons[0]
    assert "from segment 0's" in res.reasons[3]


def test_unchecked_segments_are_nobodys_neighbour(graft, carm) -> None:
    t = graft[3].copy()
    t[1] = np.nan  # a failed segment
    t[2, 0] += 120.0
    checked = np.array([True, False, True, True, True])
    res = _check(graft, carm, t=t, checked=checked)
    assert res.plausible.tolist() == [True, True, False, True, True]
    assert _check(
        graft, carm, t=t, checked=checked, config=PlausibilityConfig(enabled=False)
    ).plausible.all()
    # A non-finite pose that is checked is implausible.
    assert not _check(graft, carm, t=t, neighbours=False).plausible[1]


def test_bad_input_names_the_field(graft, carm) -> None:
    P, heights, R, t = graft
    with pytest.raises(PlausibilityError, match="radial_scale"):
        segment_plausibility(R, t, np.ones(2), P, heights, carm)
    with pytest.raises(PlausibilityError, match="depth_margin_mm must be >= 0, got -1"):
        PlausibilityConfig(depth_margin_mm=-1.0)
    with pytest.raises(PlausibilityError, match="neighbour_max_lateral"):
        PlausibilityConfig(neighbour_max_lateral=float("nan"))


def test_the_batched_prefilter_gives_the_one_at_a_time_verdicts(graft, carm, monkeypatch) -> None:
    # Random poses, many implausible in every way and many near the thresholds: the
    # verdicts and reasons with the batched prefilter equal those of the per-segment
    # checks alone (prefilter switched off).
    import stent_instantiation.pose.plausibility as pl

    P, heights = graft[0], graft[1]
    n = len(P)
    rng = np.random.default_rng(5)
    cases = []
    for k in range(400):
        R = Rotation.from_rotvec(rng.normal(size=(n, 3)) * rng.choice([0.1, 1.0, 3.0])).as_matrix()
        base = [0.0, 0.0, rng.choice([300.0, 700.0, 1100.0, 1190.0])] + rng.normal(size=3) * 50
        t = base + np.outer(heights, [0.1, 0.2, 1.0]) * rng.choice([0.3, 1.0, 2.0])
        t += rng.normal(size=(n, 3)) * rng.choice([1.0, 10.0, 40.0])
        scale = np.exp(rng.normal(size=n) * rng.choice([0.01, 0.1, 0.3]))
        if k % 7 == 0:
            t[rng.integers(n)] = np.nan
        cases.append((R, t, scale, rng.random(n) > 0.1))
    fast = [pl.segment_plausibility(R, t, s, P, heights, carm, c) for R, t, s, c in cases]
    monkeypatch.setattr(pl, "_clearly_plausible", lambda R, *a: np.zeros(len(R), bool))
    monkeypatch.setattr(pl, "_clear_pairs", lambda *a: {})
    slow = [pl.segment_plausibility(R, t, s, P, heights, carm, c) for R, t, s, c in cases]
    for f, s in zip(fast, slow, strict=True):
        assert f.reasons == s.reasons
        np.testing.assert_array_equal(f.plausible, s.plausible)
    reasons = [r for s in slow for r in s.reasons]
    for kind in ("not finite", "depth", "projects", "radial scale", "centre"):
        assert any(kind in r for r in reasons), kind
    assert sum(not r for r in reasons) > 100
