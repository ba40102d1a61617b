"""The stream tracker: lock-on, re-verification, and wrong locks released within 3 frames.

Streams are simulated without images (the true markers projected with 0.5 px noise,
:func:`~stent_instantiation.sim.detections.synthetic_detections`); correctness is judged
by :func:`~stent_instantiation.sim.detections.segments_correct` against the ground truth.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from stent_instantiation.classify import Classification, ClassificationError, SegmentAssignment
from stent_instantiation.classify.tracking import StreamTracker, TrackerConfig
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import resolve_carm, resolve_design
from stent_instantiation.pipeline import Instantiator, StreamInstantiator
from stent_instantiation.pose import so3
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import segments_correct, synthetic_detections
from stent_instantiation.sim.stream import FluoroStream, move_scene

SEED = 4242  # disjoint from the demo's stream (seed 0) and the evaluate streams (1000..)


@pytest.fixture(scope="module")
def thoracic():
    design = load_design(resolve_design("thoracic"))
    carm = load_carm(resolve_carm("flat_panel_512"))
    return design, carm


def _frames(design, carm, n, seed=SEED):
    """``n`` frames of one stream: (uv (N, 2), truth) per frame."""
    stream = FluoroStream(design, carm, seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        m = stream.motion_at(stream.time_s(k))
        scene = move_scene(stream.base_scene, m.R, m.t_mm)
        truth = synthetic_detections(scene.deployment.marker_positions, carm, rng, 0.5)
        out.append(truth)
    return out


def _right(cls: Classification, truth) -> np.ndarray:
    return segments_correct(
        [s.detections for s in cls.segments],
        [s.status == SegmentStatus.FAILED for s in cls.segments],
        truth,
    )


def _run(tracker, inst, frames):
    """Step every frame; per frame (result, right (n,), ok (n,))."""
    out = []
    for truth in frames:
        res = tracker.step(truth.uv, lambda uv=truth.uv: inst.classify(uv))
        cls = res.classification
        ok = np.array([s.status == SegmentStatus.OK for s in cls.segments])
        out.append((res, _right(cls, truth), ok))
    return out


def test_stream_locks_on_and_stays_right(thoracic):
    design, carm = thoracic
    frames = _frames(design, carm, 12)
    tracker = StreamTracker(design, carm)
    steps = _run(tracker, Instantiator(design, carm), frames)
    assert steps[0][0].event == "lock"
    assert not steps[0][2].any()  # the locking frame is not yet confirmed
    assert all(res.tracked for res, _, _ in steps[1:])
    ok = np.array([o for _, _, o in steps[1:]])
    right = np.array([r for _, r, _ in steps[1:]])
    # plain markers: a segment whose markers project close together stays ambiguous
    # (docs/tracking.md, "Results"); most are ok, and nothing wrong is
    assert ok.mean() >= 0.5
    assert not (ok & ~right).any()


def _true_classification(design, carm, index, seed=SEED) -> Classification:
    """The right labels and the true segment poses of frame ``index`` (camera frame)."""
    stream = FluoroStream(design, carm, seed=seed)
    m = stream.motion_at(stream.time_s(index))
    dep = move_scene(stream.base_scene, m.R, m.t_mm).deployment
    R, t = dep.in_camera(*carm.camera_from_isocenter())
    segs = tuple(
        SegmentAssignment(
            i, np.full(len(design.markers), -1), SegmentStatus.OK, 1.0, R[i], t[i], 0.0, 5
        )
        for i in range(len(design.segments))
    )
    return Classification(segs, np.zeros((0, 2), dtype=np.int64))


def _locked_truth(design, carm, n_before=4):
    """The true poses of frame ``n_before - 1``, and the 4 frames after it."""
    frames = _frames(design, carm, n_before + 4)
    return _true_classification(design, carm, n_before - 1), frames[n_before:]


def _shifted(cls: Classification, step: int) -> Classification:
    """Labels shifted by one segment: segment i takes the pose of segment i + step."""
    n = len(cls.segments)
    segs = []
    for i in range(n):
        j = i + step
        if 0 <= j < n:
            segs.append(replace(cls.segments[j], index=i))
        else:
            s = cls.segments[i]
            nan = np.full(3, np.nan)
            segs.append(replace(s, status=SegmentStatus.FAILED, R=np.full((3, 3), np.nan), t=nan))
    return replace(cls, segments=tuple(segs))


@pytest.mark.parametrize("step", [1, -1])
def test_shifted_lock_is_released_within_three_frames(thoracic, step):
    design, carm = thoracic
    right_cls, later = _locked_truth(design, carm)
    tracker = StreamTracker(design, carm)
    tracker.lock_to(_shifted(right_cls, step))
    steps = _run(tracker, Instantiator(design, carm), later[:3])
    events = [res.event for res, _, _ in steps]
    assert any(e.startswith("release") for e in events), events
    assert "shifted by one segment" in events[0]
    for _, right, ok in steps:
        assert not (ok & ~right).any()  # the wrong lock never makes a wrong segment ok
    # after the release the stream locks again, on the right labels
    res, right, _ = _run(tracker, Instantiator(design, carm), later[3:4])[0]
    assert tracker.state.locked
    assert right[[s.status != SegmentStatus.FAILED for s in res.classification.segments]].all()


@pytest.mark.parametrize("segment", [0, 2, 7])
def test_pattern_alias_lock_is_released_within_three_frames(thoracic, segment):
    design, carm = thoracic
    right_cls, later = _locked_truth(design, carm)
    probe = StreamTracker(design, carm)
    assert probe._aliases  # the thoracic pattern has aliases
    for a in range(len(probe._aliases)):
        tracker = StreamTracker(design, carm)
        Ra, ta = tracker._alias_motion[segment][a]
        # the segment read through the alias: marker j put where marker alias[j] is
        s = right_cls.segments[segment]
        segs = list(right_cls.segments)
        segs[segment] = replace(s, R=s.R @ Ra, t=s.R @ ta + s.t)
        tracker.lock_to(replace(right_cls, segments=tuple(segs)))
        steps = _run(tracker, Instantiator(design, carm), later[:3])
        released = [res.event.startswith("release") for res, _, _ in steps]
        assert any(released), [res.event for res, _, _ in steps]  # within 3 frames
        assert released[0]  # in fact in the first: the relabelled pattern fits far better
        for _, right, ok in steps:
            assert not (ok & ~right).any()


def test_alias_motion_maps_the_pattern(thoracic):
    design, carm = thoracic
    tracker = StreamTracker(design, carm)
    P = design.segment_markers_local(2)
    for a, (Ra, ta) in zip(tracker._aliases, tracker._alias_motion[2], strict=True):
        moved = P @ Ra.T + ta
        err = np.sort(np.linalg.norm(moved - P[a], axis=1))
        assert err[:-1].max() < 3.0  # all but one marker land on their alias (mm)
        assert np.allclose(Ra.T @ Ra, np.eye(3), atol=1e-9)


def test_prediction_uses_the_velocity(thoracic):
    design, carm = thoracic
    tracker = StreamTracker(design, carm, TrackerConfig(velocity_damping=1.0))
    from stent_instantiation.classify.tracking import SegmentTrack

    w = np.array([0.0, 0.01, 0.0])
    tr = SegmentTrack(0, np.eye(3), np.zeros(3), 1.0, np.array([1.0, 0, 0]), w)
    p = tracker._predicted(tr)
    assert np.allclose(p.t, [1.0, 0, 0])
    assert np.allclose(so3.log(p.R), w)


def test_reset_and_discontinuity(thoracic):
    design, carm = thoracic
    frames = _frames(design, carm, 2)
    si = StreamInstantiator(design, carm)
    assert si.solve(frames[0].uv).event == "lock"
    assert si.locked
    si.reset()
    assert not si.locked
    assert si.solve(frames[1].uv).event == "lock"


@pytest.mark.parametrize(
    ("field", "value"),
    [("gate_px", 0.0), ("sigma_px", -1.0), ("lock_min_fraction", 1.5), ("min_markers", 3)],
)
def test_config_errors_name_the_field(field, value):
    with pytest.raises(ClassificationError, match=field):
        TrackerConfig(**{field: value})


def test_bad_shape_probs_are_refused(thoracic):
    design, carm = thoracic
    coded = replace(design, markers=design.markers)  # plain design: probabilities ignored
    tracker = StreamTracker(coded, carm)
    assert tracker._shape_cost(np.full((3, 5), 0.2), 3) is None
