"""The held-out real-anatomy detection set (``evaluation.detection --real``)."""

from __future__ import annotations

import json
from itertools import islice

import numpy as np
import pytest

from stent_instantiation.evaluation.detection import evaluate_detector, heldout_frames, main


def test_real_set_has_the_same_scenes_in_front_of_radiographs() -> None:
    bank = list(islice(heldout_frames(0, n_scenes=1, n_motion=0), 2))
    real = list(islice(heldout_frames(0, n_scenes=1, n_motion=0, background="radiograph"), 2))
    for b, r in zip(bank, real, strict=True):
        assert r.background == "radiograph" and b.background == "bank"
        # the deployments and views are drawn before the backgrounds: same ground truth
        assert np.allclose(r.frame.marker_uv, b.frame.marker_uv)
        assert r.frame.carm.primary_angle_deg == b.frame.carm.primary_angle_deg
        assert not np.array_equal(r.frame.image, b.frame.image)


def test_sphere_markers_are_one_ball_per_marker() -> None:
    (hf,) = islice(heldout_frames(0, n_scenes=1, n_motion=0, marker_form="sphere"), 1)
    assert hf.marker_form == "sphere"
    lm = hf.frame.label_mask
    labels = np.unique(lm[(lm > 0) & (lm < 1000)])
    assert len(labels) == len(hf.frame.marker_uv)
    # a 1 mm ball covers a few pixels (1 mm = 1.97 px), a 3 x 1 mm bar many more
    (bar,) = islice(heldout_frames(0, n_scenes=1, n_motion=0), 1)
    area_ball = np.mean([np.sum(lm == k) for k in labels])
    lb = bar.frame.label_mask
    area_bar = np.mean([np.sum(lb == k) for k in np.unique(lb[(lb > 0) & (lb < 1000)])])
    assert area_ball < 0.6 * area_bar


def test_real_evaluation_records_its_protocol(tmp_path) -> None:
    frames = list(islice(heldout_frames(5, n_scenes=1, n_motion=0, background="radiograph"), 2))
    res = evaluate_detector("unverified", tmp_path, seed=5, frames=frames, log=None)
    assert res["protocol"]["background"] == "radiograph"
    assert res["protocol"]["marker_form"] == "design"
    assert res["candidate_check"] is False
    doc = json.loads((tmp_path / "detection_unverified.json").read_text())
    assert doc["overall"]["frames"] == 2


def test_command_line_real_set_and_its_options(tmp_path, capsys) -> None:
    assert (
        main(
            [
                "--out",
                str(tmp_path),
                "--real",
                "--designs",
                "thoracic",
                "--scenes",
                "1",
                "--motion",
                "0",
                "--detectors",
                "classical",
                "--marker-form",
                "sphere",
                "--marker-diameter-mm",
                "1.5",
                "--quiet",
            ]
        )
        == 0
    )
    doc = json.loads((tmp_path / "detection_classical.json").read_text())
    assert doc["protocol"]["background"] == "radiograph"
    assert doc["protocol"]["marker_form"] == "sphere"
    assert doc["overall"]["frames"] == 13
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), "--marker-diameter-mm", "9"])
    assert "--marker-diameter-mm" in capsys.readouterr().err


def test_false_positives_on_distractors_are_counted_apart() -> None:
    from stent_instantiation.detect import Detections
    from stent_instantiation.evaluation.detection_metrics import frame_metrics, summarize

    frames = islice(heldout_frames(0, n_scenes=1, n_motion=0), 13, 14)  # fenestrated, view 0
    (hf,) = list(frames)
    f = hf.frame
    assert hf.distractors and len(f.distractor_uv)
    inside = [
        k
        for k, (u, v) in enumerate(f.distractor_uv)
        if 0 <= u < 512
        and 0 <= v < 512
        and np.min(np.linalg.norm(f.marker_uv - (u, v), axis=1)) > 3
    ]
    uv = np.array([f.marker_uv[0], f.distractor_uv[inside[0]], [3.0, 3.0]])
    shape = f.image.shape
    det = Detections(
        uv, np.ones(3), np.ones(3, np.int64), np.zeros(shape, np.float32), np.zeros(shape, bool)
    )
    row = frame_metrics(det, f, 0.508)
    assert (row["n_matched"], row["n_false_positive"]) == (1, 2)
    assert row["n_false_positive_on_distractors"] == 1
    row.update(latency_ms=1.0)
    assert summarize([row], 0.508)["false_positives_per_frame_on_distractors"] == 1.0
