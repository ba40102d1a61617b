"""The evaluation package's public API, its reports, and the quiet detection evaluation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

import stent_instantiation.evaluation as evaluation
from stent_instantiation.evaluation.metrics import MODES, FrameResult, per_design
from stent_instantiation.evaluation.report import summary_table


def _row(design: str, frame: int, mode: str, **kw) -> FrameResult:
    values = dict(
        design=design,
        setup=0,
        frame=frame,
        view_deg=0.0,
        motion=False,
        mode=mode,
        marker_error_mm=1.0,
        marker_error_aligned_mm=0.5,
        angular_error_deg=2.0,
        mesh_distance_mm=3.0,
        mesh_distance_aligned_mm=0.75,
        segments_correct=5,
        segments_total=5,
        wrong_unflagged=0,
        status_counts={"ok": 5},
        time_ms={"total": 10.0 + frame},
    )
    values.update(kw)
    return FrameResult(**values)


def test_public_api_resolves() -> None:
    for name in evaluation.__all__:
        assert getattr(evaluation, name) is not None, name
    with pytest.raises(AttributeError):
        _ = evaluation.no_such_name


def test_per_design_and_table_skip_frames_not_instantiated() -> None:
    rows = [_row("iliac", 0, m) for m in MODES]
    rows += [
        _row("iliac", 1, "manual"),
        _row(
            "iliac",
            1,
            "automatic",
            marker_error_mm=math.nan,
            mesh_distance_aligned_mm=math.nan,
            segments_correct=0,
            instantiated=False,
            status_counts={"failed": 5},
            time_ms={},
        ),
    ]
    auto = per_design(rows)["iliac"]["automatic"]
    assert auto["marker_error_mm"] == 1.0 and auto["mesh_distance_aligned_mm"] == 0.75
    assert auto["classification_pct"] == 50.0 and auto["frames_not_instantiated"] == 1
    assert auto["status_counts"] == {"ok": 5, "failed": 5}
    assert auto["time_ms_p50"] == 10.0
    table = summary_table(rows)
    assert table.splitlines()[0] == "| | iliac 1 | all |"
    assert "| frames | 1-2 | |" in table
    assert "| Classification (A) % | 50.0 | 50.0 |" in table
    assert "| Frames not instantiated (A) | 1 | 1 |" in table


def test_detection_evaluation_quiet(tmp_path: Path, capsys) -> None:
    from stent_instantiation.evaluation.detection import main

    argv = ["--out", str(tmp_path), "--scenes", "1", "--motion", "0", "--detectors", "classical"]
    assert main([*argv, "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert "| classical | 39 |" in captured.out
    doc = json.loads((tmp_path / "detection_classical.json").read_text())
    assert doc["overall"]["frames"] == 39
    assert (tmp_path / "summary.md").read_text() + "\n" == captured.out  # print adds one
