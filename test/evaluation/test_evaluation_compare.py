"""evaluation_compare: two evaluate runs frame by frame, still and motion apart."""

from __future__ import annotations

import json
import math

import pytest

from stent_instantiation.evaluation.compare import compare, format_table, load_frames, main


def _frame(design, frame, motion, mode, mesh):
    return {
        "design": design,
        "setup": 0,
        "frame": frame,
        "mode": mode,
        "motion": motion,
        "mesh_distance_aligned_mm": mesh,
    }


def _runs():
    a = [
        _frame("iliac", 0, False, "manual", 1.0),
        _frame("iliac", 1, False, "manual", 3.0),
        _frame("iliac", 2, True, "manual", 2.0),
    ]
    b = [
        _frame("iliac", 0, False, "manual", 1.5),
        _frame("iliac", 1, False, "manual", 2.5),
        _frame("iliac", 2, True, "manual", float("nan")),  # not instantiated
    ]
    return a, b


def test_compare_means_by_group_and_ignores_frames_without_a_result():
    a, b = _runs()
    (row,) = compare(a, b)
    assert row["design"] == "iliac" and row["mode"] == "manual"
    assert row["still"]["a"] == pytest.approx(2.0) and row["still"]["b"] == pytest.approx(2.0)
    assert row["still"]["change"] == pytest.approx(0.0) and row["still"]["frames"] == 2
    assert row["motion"]["a"] == pytest.approx(2.0) and math.isnan(row["motion"]["b"])
    assert row["all"]["a"] == pytest.approx(2.0) and row["all"]["b"] == pytest.approx(2.0)
    text = format_table([row], "syn", "det")
    assert "| iliac | manual | 2.00 -> 2.00 (+0 %)" in text


def test_compare_refuses_runs_of_different_frames_and_the_cli_reports_errors(tmp_path, capsys):
    a, b = _runs()
    with pytest.raises(ValueError, match="different frames"):
        compare(a, b[:2])
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "evaluation.json").write_text(json.dumps({"frames": a}))
    (tmp_path / "b.json").write_text(json.dumps({"frames": b}))
    assert len(load_frames(tmp_path / "a")) == 3
    assert main([str(tmp_path / "a"), str(tmp_path / "b.json")]) == 0
    assert "still frames" in capsys.readouterr().out
    assert main([str(tmp_path / "a"), str(tmp_path / "missing")]) == 2
    (tmp_path / "c.json").write_text(json.dumps({"rows": []}))
    assert main([str(tmp_path / "a"), str(tmp_path / "c.json")]) == 2
    assert "not an evaluation.json" in capsys.readouterr().err
