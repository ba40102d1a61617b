"""Simulated frames: exact ground truth, sub-pixel marker centres, label masks, files."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from stent_instantiation.cli.main import main
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.io.resources import config_dir
from stent_instantiation.sim.deployment import DeploymentParams
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import (
    DISTRACTOR_LABEL_BASE,
    RenderOptions,
    Simulator,
)

CONFIG = config_dir()


def test_ground_truth_reprojects_exactly(design, carm) -> None:
    sim = Simulator(design, carm, SceneOptions("paper", distractors=True), RenderOptions())
    rng = np.random.default_rng(1)
    scene = sim.scene(rng)
    frame = sim.render(scene, carm.with_angles(30.0, 10.0), rng)
    doc = frame.ground_truth()
    view = CArm.from_dict(doc["carm"])
    K = view.K
    pos = np.array([m["position_mm"] for m in doc["markers"]])
    uv = np.array([[m["u"], m["v"]] for m in doc["markers"]])
    proj = pos @ K.T
    np.testing.assert_allclose(proj[:, :2] / proj[:, 2:], uv, atol=1e-9)
    # The same points from the isocenter frame through the view's projection matrix.
    iso = scene.deployment.marker_positions.reshape(-1, 3)
    h = np.column_stack([iso, np.ones(len(iso))]) @ view.projection_matrix().T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], uv, atol=1e-9)
    # Segment poses carry the (drifted, deformed) local markers onto the 3D positions.
    R = np.array([s["R"] for s in doc["segments"]])
    t = np.array([s["t_mm"] for s in doc["segments"]])
    local = scene.deployment.marker_local_mm
    via_pose = np.einsum("nij,nmj->nmi", R, local) + t[:, None, :]
    np.testing.assert_allclose(via_pose.reshape(-1, 3), pos, atol=1e-9)
    assert [m["segment"] for m in doc["markers"]] == list(np.repeat(range(5), 5))
    assert [m["type"] for m in doc["markers"]] == [0, 1, 2, 3, 4] * 5
    assert len(doc["distractors"]) == 4 * 2 + 3
    assert doc["view_angles_deg"] == {"primary": 30.0, "secondary": 10.0}


def test_noise_free_marker_centroids_are_subpixel_exact(design, carm) -> None:
    sim = Simulator(design, carm, render_options=RenderOptions(background="none", noise=False))
    rng = np.random.default_rng(2)
    scene = sim.scene(rng, params=DeploymentParams.rigid(roll_deg=17.0, tilt_deg=8.0))
    scene = replace(scene, mesh=replace(scene.mesh, stents=()))  # markers only
    checked = 0
    for angle in (-60.0, 0.0, 45.0):
        frame = sim.render(scene, carm.with_angles(angle, 5.0), None)
        att = frame.extras["attenuation"]
        uv = frame.marker_uv
        for k, (u, v) in enumerate(uv):
            others = np.delete(uv, k, axis=0)
            if np.min(np.linalg.norm(others - (u, v), axis=1)) < 12.0:
                continue  # not isolated
            u0, v0 = round(u), round(v)
            win = att[v0 - 6 : v0 + 7, u0 - 6 : u0 + 7]
            vv, uu = np.mgrid[v0 - 6 : v0 + 7, u0 - 6 : u0 + 7]
            cu, cv = (win * uu).sum() / win.sum(), (win * vv).sum() / win.sum()
            assert np.hypot(cu - u, cv - v) < 0.05, (angle, k, cu - u, cv - v)
            checked += 1
            label = 1 + frame.marker_segment[k] * 5 + frame.marker_type[k]
            assert frame.label_mask[v0, u0] == label
    assert checked >= 20


def test_label_mask_marks_markers_and_distractors(design, carm) -> None:
    sim = Simulator(design, carm, SceneOptions("mild", distractors=True), RenderOptions())
    rng = np.random.default_rng(3)
    frame = sim.render(sim.scene(rng), carm, rng)
    labels = set(np.unique(frame.label_mask)) - {0}
    markers = {lab for lab in labels if lab < DISTRACTOR_LABEL_BASE}
    distractors = {lab for lab in labels if lab >= DISTRACTOR_LABEL_BASE}
    assert len(markers) >= 20  # a few may hide behind others
    assert len(distractors) >= 8
    share = np.mean(frame.label_mask > 0)
    assert 0.0005 < share < 0.01  # markers are ~0.1-0.2 % of the pixels (paper)


def test_deterministic_for_a_seed(design, carm) -> None:
    sim = Simulator(design, carm, SceneOptions(catheter=True), RenderOptions(motion_px=3.0))
    a = sim.render(sim.scene(np.random.default_rng(5)), carm, np.random.default_rng(6))
    b = sim.render(sim.scene(np.random.default_rng(5)), carm, np.random.default_rng(6))
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.label_mask, b.label_mask)
    c = sim.render(sim.scene(np.random.default_rng(5)), carm, np.random.default_rng(7))
    assert np.any(a.image != c.image)


def test_bad_render_options() -> None:
    with pytest.raises(ValueError, match="background must be"):
        RenderOptions(background="ct")
    with pytest.raises(ValueError, match="motion_px"):
        RenderOptions(motion_px=-1.0)
    with pytest.raises(ValueError, match="quanta_behind_patient"):
        RenderOptions(quanta_behind_patient=0.0)


def test_simulate_cli_writes_the_contract(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    args = ["simulate", "--design", "iliac", "--views", "2", "--scenes", "2", "--seed", "4"]
    assert main([*args, "--out", str(out), "--preview", "--background", "procedural"]) == 0
    index = json.loads((out / "index.json").read_text())
    assert index["seed"] == 4 and len(index["frames"]) == 4
    for entry in index["frames"]:
        image = cv2.imread(str(out / entry["image"]), cv2.IMREAD_UNCHANGED)
        assert image.dtype == np.uint16 and image.shape == (512, 512)
        doc = json.loads((out / entry["json"]).read_text())
        assert set(doc["carm"]) >= {
            "source_to_detector_mm",
            "source_to_isocenter_mm",
            "pixel_spacing_mm",
            "image_size_px",
            "primary_angle_deg",
            "secondary_angle_deg",
        }
        assert len(doc["markers"]) == 30
        assert (out / doc["mesh"]["file"]).is_file()
        mask = cv2.imread(str(out / doc["label_mask_file"]), cv2.IMREAD_UNCHANGED)
        assert mask.dtype == np.uint16 and mask.max() > 0
        assert (out / f"{entry['stem']}_preview.png").is_file()
    # The same seed writes the same frames.
    again = tmp_path / "again"
    assert main([*args, "--out", str(again), "--background", "procedural"]) == 0
    first = cv2.imread(str(out / index["frames"][0]["image"]), cv2.IMREAD_UNCHANGED)
    second = cv2.imread(str(again / index["frames"][0]["image"]), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(first, second)


def test_simulate_cli_rejects_bad_arguments(tmp_path: Path, capsys) -> None:
    assert main(["simulate", "--design", "iliac", "--scenes", "0", "--out", str(tmp_path)]) == 2
    assert (
        "argument --scenes: must be an integer from 1 to 10000, got '0'" in capsys.readouterr().err
    )
    assert main(["simulate", "--design", "iliac", "--views", "many", "--out", str(tmp_path)]) == 2
