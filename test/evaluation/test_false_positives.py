"""False detections (sim.false_detections), their injection into an evaluation frame,
the reliability diagram and the report rows of the calibrated status."""

from __future__ import annotations

import numpy as np
import pytest

from stent_instantiation.evaluation.metrics import FrameResult, per_design, reliability
from stent_instantiation.evaluation.protocol import (
    EvaluationPreset,
    _preset_for_run,
    add_false_positives,
)
from stent_instantiation.evaluation.report import reliability_table, summary_table
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import config_dir
from stent_instantiation.sim.detections import synthetic_detections
from stent_instantiation.sim.false_detections import (
    FALSE_KINDS,
    detection_attributes,
    false_detections,
)
from stent_instantiation.sim.scene import SceneOptions, make_scene


@pytest.fixture(scope="module")
def scenes():
    carm = load_carm(config_dir() / "carm" / "flat_panel_512.yaml")
    out = {}
    for g in ("iliac", "fenestrated"):
        design = load_design(config_dir() / "designs" / f"{g}.yaml")
        scene = make_scene(design, np.random.default_rng(5), SceneOptions("paper"))
        out[g] = (design, scene, carm.with_angles(20.0, 0.0))
    return out


def test_false_detections_are_reproducible_inside_the_image_and_near_the_graft(scenes):
    for _, scene, view in scenes.values():
        a = false_detections(scene, view, 40, np.random.default_rng(1))
        b = false_detections(scene, view, 40, np.random.default_rng(1))
        np.testing.assert_array_equal(a.uv, b.uv)
        np.testing.assert_array_equal(a.attributes.score, b.attributes.score)
        w, h = view.image_size_px
        assert a.uv.shape == (40, 2)
        assert (a.uv >= 0).all() and (a.uv[:, 0] <= w - 1).all() and (a.uv[:, 1] <= h - 1).all()
        assert set(np.unique(a.kind)) <= set(range(len(FALSE_KINDS)))
        # Rim and crossing blobs lie on the graft: within 15 px of a projected marker
        # or graft vertex (the graft's image spans ~100-200 px).
        R, t = view.camera_from_isocenter()
        from stent_instantiation.geometry.carm import project_points

        graft_uv = project_points(scene.mesh.graft.vertices[::7] @ R.T + t, view)
        on_graft = a.kind != FALSE_KINDS.index("noise")
        d = np.linalg.norm(a.uv[on_graft, None] - graft_uv[None], axis=-1).min(1)
        assert on_graft.any() and (d < 15.0).all(), d.max()


def test_fenestrated_rim_blobs_sit_at_the_holes(scenes):
    _, scene, view = scenes["fenestrated"]
    fd = false_detections(scene, view, 30, np.random.default_rng(2), mix=(1.0, 0.0, 0.0))
    R, t = view.camera_from_isocenter()
    from stent_instantiation.geometry.carm import project_points

    g = scene.mesh.graft
    rim_uv = project_points(g.vertices[np.asarray(g.edge_hole) >= 0] @ R.T + t, view)
    d = np.linalg.norm(fd.uv[:, None] - rim_uv[None], axis=-1).min(1)
    assert (d < 6.0).all(), d.max()  # 1 mm jitter is ~2 px at the isocentre


def test_attributes_overlap_but_favour_true_markers():
    rng = np.random.default_rng(3)
    true = detection_attributes("marker", 4000, rng).score
    for kind in FALSE_KINDS:
        fp = detection_attributes(kind, 4000, rng).score
        assert fp.mean() < true.mean()
        # Overlap: a good share of false blobs score above the true markers' 25th pct.
        assert (fp > np.quantile(true, 0.25)).mean() > 0.1, kind
    with pytest.raises(ValueError, match="kind"):
        detection_attributes("blob", 3, rng)
    with pytest.raises(ValueError, match="n must be"):
        false_detections(None, None, -1, rng)


def test_injection_keeps_the_ground_truth(scenes):
    design, scene, view = scenes["iliac"]
    rng = np.random.default_rng(4)
    det = synthetic_detections(
        scene.deployment.marker_positions, view, rng, 0.5, marker_shapes=design.marker_shape_ids
    )
    uv, sc, truth = add_false_positives(det.uv, None, det, scene, view, 10, rng)
    assert len(uv) == len(det.uv) + 10 and sc.shape == (len(uv),)
    n, m = det.gt.shape
    for i in range(n):
        for k in range(m):
            if det.gt[i, k] >= 0:
                np.testing.assert_allclose(uv[truth.gt[i, k]], det.uv[det.gt[i, k]])
    assert (truth.labels[:, 0] < 0).sum() == 10
    assert len(truth.shape_index) == len(uv)
    same = add_false_positives(det.uv, None, det, scene, view, 0, rng)
    assert same[0] is det.uv and same[1] is None


def test_preset_overrides():
    p = _preset_for_run("quick", None, None, None, 10, ("iliac_coded", "fenestrated_coded"))
    assert p.false_positives == 10
    assert p.designs == ("iliac_coded", "fenestrated_coded")
    assert p.distractors == ("fenestrated_coded",)
    with pytest.raises(ValueError, match="false_positives"):
        EvaluationPreset("x", false_positives=-1)


def _row(mode: str, right: list[bool], p: list[float], ok: int, right_ok: int) -> FrameResult:
    return FrameResult(
        design="iliac",
        setup=0,
        frame=0,
        view_deg=0.0,
        motion=False,
        mode=mode,
        marker_error_mm=1.0,
        marker_error_aligned_mm=0.5,
        angular_error_deg=2.0,
        mesh_distance_mm=3.0,
        mesh_distance_aligned_mm=0.75,
        segments_correct=sum(right),
        segments_total=len(right),
        wrong_unflagged=sum(1 for r, q in zip(right, p, strict=True) if not r and q >= 0.9),
        status_counts={"ok": ok, "ambiguous": len(right) - ok},
        time_ms={"total": 1.0},
        right_ok=right_ok,
        segment_right=right,
        segment_p_right=p,
    )


def test_reliability_bins_and_report_rows():
    rows = [
        _row("automatic", [True, True, False, True], [0.995, 0.97, 0.3, 0.6], 2, 2),
        _row("automatic", [True, False, True, True], [0.9995, 0.92, float("nan"), 0.85], 2, 1),
        _row("manual", [True] * 4, [float("nan")] * 4, 4, 4),
    ]
    bins = reliability(rows)
    assert sum(b["segments"] for b in bins) == 7  # NaN and manual rows left out
    top = next(b for b in bins if b["lo"] == 0.999)
    assert top["segments"] == 1 and top["fraction_right"] == 1.0
    low = next(b for b in bins if b["lo"] == 0.0)
    assert low["segments"] == 1 and low["fraction_right"] == 0.0
    d = per_design(rows)["iliac"]["automatic"]
    assert d["ok_wrong_pct"] == pytest.approx(100.0 * 1 / 4)
    assert d["right_ok_pct"] == pytest.approx(100.0 * 3 / 6)
    table = summary_table(rows)
    assert "| `ok` that are wrong (A) % | 25.00 | 25.00 |" in table
    assert "| Right and `ok` (A) % of right | 50.0 | 50.0 |" in table
    assert "| 0.999-1.000 | 1 | 0.9995 | 1.000 |" in reliability_table(rows)
