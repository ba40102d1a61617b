"""Instantiator, the solve contract, and the evaluation protocol's exact cases."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from stent_instantiation.cli.main import main
from stent_instantiation.evaluation.metrics import per_design
from stent_instantiation.evaluation.protocol import EvaluationPreset, evaluate, run_evaluation
from stent_instantiation.geometry.carm import load_carm, project_points
from stent_instantiation.geometry.design import load_design
from stent_instantiation.geometry.mesh import build_mesh
from stent_instantiation.io.markers_json import MarkerInputError, parse_markers_json
from stent_instantiation.io.resources import config_dir
from stent_instantiation.pipeline import Instantiator
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.deployment import DeploymentParams, deploy
from stent_instantiation.sim.detections import match_detections

CONFIG = config_dir()


@pytest.fixture(scope="module")
def setup():
    design = load_design(CONFIG / "designs" / "fenestrated.yaml")
    carm = load_carm(CONFIG / "carm" / "flat_panel_512.yaml").with_angles(15.0, 0.0)
    rng = np.random.default_rng(4)
    dep = deploy(design, DeploymentParams.random(rng, "rigid"), rng)
    R_ci, t_ci = carm.camera_from_isocenter()
    cam = dep.marker_positions @ R_ci.T + t_ci
    uv = project_points(cam.reshape(-1, 3), carm)
    labels = np.column_stack([np.repeat(np.arange(5), 5), np.tile(np.arange(5), 5)])
    return design, carm, dep, cam, uv, labels, (R_ci, t_ci)


def test_exact_centres_give_the_exact_graft(setup) -> None:
    design, carm, dep, cam, uv, labels, (R_ci, t_ci) = setup
    solver = Instantiator(design, carm)
    for known in (labels, None):  # manual and automatic classification
        order = np.random.default_rng(1).permutation(len(uv))
        result = solver.solve(uv[order], known=None if known is None else known[order])
        markers = np.array([s.markers_mm for s in result.segments])
        assert np.abs(markers - cam).max() < 1e-6
        gt = dep.deformed_mesh(build_mesh(design)).graft.vertices @ R_ci.T + t_ci
        assert np.abs(result.mesh.graft.vertices - gt).max() < 1e-6
        assert all(s.status != SegmentStatus.FAILED for s in result.segments)
        got = result.classification.labels
        np.testing.assert_array_equal(got, labels[order])


def test_solve_cli_contract(setup, tmp_path: Path) -> None:
    design, carm, _, cam, uv, _, _ = setup
    doc = {
        "markers": [{"u": float(u), "v": float(v), "segment": None, "type": None} for u, v in uv]
    }
    doc["markers"][0].update(segment=0, type=0)
    markers = tmp_path / "m.json"
    markers.write_text(json.dumps(doc))
    carm_file = tmp_path / "carm.yaml"
    carm_file.write_text(json.dumps(carm.to_dict()))  # JSON is YAML
    out = tmp_path / "r.json"
    argv = ["solve", "--design", "fenestrated", "--carm", str(carm_file)]
    assert main([*argv, "--markers", str(markers), "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert len(res["segments"]) == 5
    for seg in res["segments"]:
        assert set(seg) >= {"index", "R", "t_mm", "markers_mm", "reprojection_rms_px", "status"}
        np.testing.assert_allclose(seg["markers_mm"], cam[seg["index"]], atol=1e-6)
        assert seg["status"] in ("ok", "ambiguous")
    assert Path(res["mesh_path"]).is_file()
    assert len(trimesh.load(res["mesh_path"], force="mesh", process=False).faces) > 80000
    assert [t["name"] for t in res["targets"]] == [h.name for h in design.holes]
    for t in res["targets"]:
        assert set(t) >= {"name", "kind", "center_mm", "normal", "path_mm"}
        steps = np.linalg.norm(np.diff(np.array(t["path_mm"]), axis=0), axis=1)
        assert np.all(steps <= 1.0 + 1e-9)
    cl = np.array(res["centerline_mm"])
    assert cl.shape[1] == 3 and len(cl) > 100


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"marks": []}, "'markers' list"),
        ({"markers": [{"u": 1.0}]}, r"markers\[0\]: 'u' and 'v' must be numbers"),
        ({"markers": [{"u": 1.0, "v": "x"}]}, "must be numbers"),
        ({"markers": [{"u": 1.0, "v": float("nan")}]}, "finite"),
        ({"markers": [{"u": 1, "v": 2, "segment": 1}]}, "both 'segment' and 'type'"),
        ({"markers": [{"u": 1, "v": 2, "segment": -1, "type": 0}]}, r"segment: must be null"),
        ({"markers": [{"u": 1, "v": 2, "colour": 3}]}, "unknown key 'colour'"),
    ],
)
def test_bad_marker_input(doc: dict, message: str) -> None:
    with pytest.raises(MarkerInputError, match=message):
        parse_markers_json(doc, "m.json")


def test_solve_cli_rejects_out_of_design_labels(tmp_path: Path, capsys) -> None:
    markers = tmp_path / "m.json"
    markers.write_text(json.dumps({"markers": [{"u": 1, "v": 2, "segment": 9, "type": 0}]}))
    argv = ["solve", "--design", "iliac", "--markers", str(markers), "--out", str(tmp_path / "r")]
    assert main(argv) == 2
    assert "outside the design (6 segments, 5 types)" in capsys.readouterr().err
    markers.write_text("{not json")
    assert main(argv) == 2
    assert "not valid JSON" in capsys.readouterr().err


@pytest.fixture(scope="module")
def rigid_evaluation(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("rigid_eval")
    return run_evaluation("rigid", out, setups=1, log=io.StringIO()), out


@pytest.mark.slow
def test_rigid_evaluation_manual_mode_is_exact(rigid_evaluation) -> None:
    doc, out = rigid_evaluation
    for design, modes in doc["per_design"].items():
        m = modes["manual"]
        assert m["marker_error_mm"] < 1e-6, design
        assert m["mesh_distance_mm"] < 0.01, design
        assert m["angular_error_deg"] < 1e-6, design
        assert m["classification_pct"] == 100.0, design
        assert m["radial_scale_error_pct"] < 1e-6, design  # uncompressed: s = 1 exactly
        assert m["angular_error_floor_deg"] < 1e-6, design  # no drift
    assert doc["radial_scale"] is True
    # Automatic classification: every wrong segment is flagged, and nearly all are right.
    for design, modes in doc["per_design"].items():
        assert modes["automatic"]["wrong_unflagged"] == 0, design
        assert modes["automatic"]["classification_pct"] >= 95.0, design
    md = (out / "evaluation.md").read_text()
    assert "| Angle (A) deg |" in md and "| Classification (A) % |" in md
    assert "| Radial scale error (M) % |" in md
    for name in ("angular_error", "mesh_distance", "marker_error"):
        assert (out / f"{name}.png").stat().st_size > 1000
    frames = doc["frames"]
    assert len(frames) == 3 * 13 * 2  # three grafts, 13 views, two modes
    assert sorted({f["view_deg"] for f in frames}) == list(range(-90, 91, 15))


@pytest.mark.slow
def test_rigid_evaluation_automatic_mode_is_exact(rigid_evaluation) -> None:
    doc, _ = rigid_evaluation
    for design, modes in doc["per_design"].items():
        m = modes["automatic"]
        assert m["classification_pct"] == 100.0, design
        assert m["marker_error_mm"] < 1e-6, design
        assert m["mesh_distance_mm"] < 0.01, design
        assert m["angular_error_deg"] < 1e-6, design


def test_match_detections_hand_case() -> None:
    """Nearest detection within the gate; a shared detection is merged; others are FPs."""
    markers = np.array([[[10.0, 10.0], [20.0, 10.0]], [[30.0, 10.0], [30.8, 10.0]]])
    uv = np.array([[30.4, 10.1], [10.3, 9.8], [100.0, 100.0], [20.0, 14.0]])
    truth = match_detections(uv, markers, gate_px=1.0)
    # (0,0) -> detection 1; (0,1) nothing within 1 px (detection 3 is 4 px away);
    # (1,0) and (1,1) share detection 0 (merged); detections 2 and 3 explain nothing.
    np.testing.assert_array_equal(truth.gt, [[1, -1], [0, 0]])
    np.testing.assert_array_equal(truth.merged, [True, False, False, False])
    np.testing.assert_array_equal(truth.labels, [[1, 0], [0, 0], [-1, -1], [-1, -1]])
    empty = match_detections(np.zeros((0, 2)), markers, gate_px=1.0)
    assert (empty.gt == -1).all() and empty.labels.shape == (0, 2)
    with pytest.raises(ValueError, match="gate_px"):
        match_detections(uv, markers, gate_px=0.0)
    with pytest.raises(ValueError, match="markers_uv"):
        match_detections(uv, markers[0], gate_px=1.0)


@pytest.mark.slow
def test_evaluation_with_detected_centres(tmp_path: Path) -> None:
    """The protocol on rendered frames through the shipped detector (one graft, 13 views):
    manual correspondences on detected centres stay close to the ground-truth geometry."""
    preset = EvaluationPreset(
        "detector-test",
        designs=("thoracic",),
        setups=1,
        motion_frames=1,
        centres="detector",
        detector="onnx",
        seed=3,
    )
    carm = load_carm(CONFIG / "carm" / "flat_panel_512.yaml")
    results = evaluate(preset, carm, log=io.StringIO())
    assert len(results) == 14 * 2
    manual = [r for r in results if r.mode == "manual"]
    auto = [r for r in results if r.mode == "automatic"]
    assert all("detect" in r.time_ms and r.time_ms["detect"] > 0 for r in results)
    # Detected centres (sub-pixel, ~0.06 mm) with true correspondences: about the
    # accuracy of exact centres (~1.2 mm on this graft), far from a broken pipeline (cm).
    assert np.mean([r.mesh_distance_aligned_mm for r in manual]) < 2.0
    assert np.mean([r.marker_error_aligned_mm for r in manual]) < 3.5
    # Still frames: nearly every marker found, so nearly every segment posed from its own
    # markers (a lost or merged marker may leave a segment with three).
    still = [r for r in manual if not r.motion]
    assert sum(r.segments_correct for r in still) >= 0.97 * sum(r.segments_total for r in still)
    # Automatic classification of the detector's output never leaves a wrong segment ok.
    assert sum(r.wrong_unflagged for r in auto) == 0
    assert sum(r.segments_correct for r in auto) >= 0.8 * sum(r.segments_total for r in auto)
    with pytest.raises(ValueError, match="centres"):
        EvaluationPreset("bad", centres="gt")


def test_evaluation_survives_a_frame_without_any_pose(monkeypatch) -> None:
    from dataclasses import replace

    import stent_instantiation.evaluation.protocol as ev
    from stent_instantiation.errors import StentInstantiationError

    original = Instantiator.solve
    calls = {"n": 0}

    def flaky(self, uv, known=None, scores=None, previous=None, shape_probs=None):
        calls["n"] += 1
        if calls["n"] == 3:  # frame 1, manual mode
            raise StentInstantiationError("no stent segment has a usable pose")
        return original(
            self, uv, known=known, scores=scores, previous=previous, shape_probs=shape_probs
        )

    monkeypatch.setattr(Instantiator, "solve", flaky)
    carm = load_carm(CONFIG / "carm" / "flat_panel_512.yaml")
    preset = replace(ev.PRESETS["rigid"], designs=("iliac",), setups=1)
    results = evaluate(preset, carm, log=io.StringIO())
    bad = [r for r in results if not r.instantiated]
    assert len(bad) == 1 and bad[0].frame == 1 and bad[0].mode == "manual"
    assert bad[0].status_counts["failed"] == 6 and math.isnan(bad[0].mesh_distance_mm)
    summary = per_design(results)["iliac"]["manual"]
    assert summary["frames_not_instantiated"] == 1
    assert summary["mesh_distance_mm"] < 0.01  # the other 12 frames, exact
    assert summary["classification_pct"] < 100.0  # the failed frame's segments count as wrong
