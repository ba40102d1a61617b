"""The drift check: a frame whose residuals exceed the noise model is re-run wider.

Ground truth from the simulator (``harsh_drift``: isotropic 0.5-1.5 mm marker drift,
against the classifier's calibrated 0.37-0.59 mm), fixed seeds.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from stent_instantiation.classify import ClassificationError, ClassifierConfig, classify_markers
from stent_instantiation.classify.calibration import FEATURES
from stent_instantiation.classify.costs import _sigma2
from stent_instantiation.classify.drift_check import frame_chi2
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import config_dir
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import segments_correct, synthetic_detections
from stent_instantiation.sim.scene import SceneOptions, make_scene

VIEWS = (-60.0, -30.0, 0.0, 30.0, 60.0)


def test_frame_chi2_against_a_direct_sum() -> None:
    cfg = ClassifierConfig(noise_px=1.0, drift_mm=0.5)
    fx = 2000.0
    poses = {
        0: (np.eye(3), np.array([0.0, 0.0, 800.0]), 2.0, ""),
        1: (np.eye(3), np.array([5.0, 0.0, 1000.0]), 1.0, ""),
        2: (np.eye(3), np.array([0.0, 0.0, 900.0]), float("nan"), "no pose"),  # left out
    }
    nm = {0: 5, 1: 4, 2: 5}
    s2 = [1.0 + (fx / z * 0.5) ** 2 for z in (800.0, 1000.0)]
    want = (5 * 4.0 / s2[0] + 4 * 1.0 / s2[1]) / ((10 - 6) + (8 - 6))
    assert frame_chi2(poses, nm, fx, cfg) == pytest.approx(want, rel=1e-12)
    assert float(_sigma2(np.asarray(fx / 800.0), cfg)) == pytest.approx(s2[0])
    assert math.isnan(frame_chi2({}, {}, fx, cfg))


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), "2"])
def test_config_refuses_a_bad_threshold(value) -> None:
    with pytest.raises(ClassificationError, match="drift_check_chi2"):
        ClassifierConfig(drift_check_chi2=value)
    with pytest.raises(ClassificationError, match="wide_drift_mm"):
        ClassifierConfig(wide_drift_mm=-0.5)
    ClassifierConfig(drift_check_chi2=float("inf"))  # no check


def _frames(design, carm, preset, seed):
    rng = np.random.default_rng(seed)
    scene = make_scene(design, rng, SceneOptions(deployment_preset=preset))
    for a in VIEWS:
        view = carm.with_angles(a, 0.0)
        det = synthetic_detections(scene.deployment.marker_positions, view, rng, 0.5, merge_px=2.0)
        yield view, det


def _right(res, det) -> int:
    return int(
        segments_correct(
            [s.detections for s in res.segments],
            [s.status == SegmentStatus.FAILED for s in res.segments],
            det,
        ).sum()
    )


def test_harsh_drift_frames_are_rerun_wider_and_read_better(carm) -> None:
    design = load_design(config_dir() / "designs" / "iliac.yaml")
    off = ClassifierConfig(drift_check_chi2=float("inf"))
    n_wide = right_on = right_off = 0
    # seed 0 draws an isotropic drift of 1.36 mm (the classifier assumes 0.37 mm)
    for view, det in _frames(design, carm, "harsh_drift", 0):
        res = classify_markers(design, view, det.uv)
        base = classify_markers(design, view, det.uv, config=off)
        n_wide += res.wide_drift
        right_on += _right(res, det)
        right_off += _right(base, det)
        k = ~np.isnan(res.features[:, 0])
        assert (res.features[k, FEATURES.index("widened")] == float(res.wide_drift)).all()
        if res.wide_drift:  # a warm start from a widened frame stays widened
            warm = classify_markers(design, view, det.uv, previous=res)
            assert warm.warm_started and warm.wide_drift
    assert n_wide >= 3
    assert right_on >= right_off + 6, (right_on, right_off)


def test_paper_frames_keep_the_configured_model(carm) -> None:
    design = load_design(config_dir() / "designs" / "iliac.yaml")
    off = ClassifierConfig(drift_check_chi2=float("inf"))
    for view, det in _frames(design, carm, "paper", 5):
        res = classify_markers(design, view, det.uv)
        assert not res.wide_drift, view.primary_angle_deg
        base = classify_markers(design, view, det.uv, config=off)
        for a, b in zip(res.segments, base.segments, strict=True):
            assert (a.detections == b.detections).all()
    # the check off by config, forced on by a tiny threshold: the wider model runs
    forced = classify_markers(design, view, det.uv, config=replace(off, drift_check_chi2=1e-6))
    assert forced.wide_drift
