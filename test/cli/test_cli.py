"""The stent-instantiation command: design show/mesh/list, demo, and errors on bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from stent_instantiation.cli.main import main
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import config_dir

DESIGNS = config_dir() / "designs"


def test_design_show_json_contract(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "show", str(DESIGNS / "fenestrated.yaml"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    design = load_design(DESIGNS / "fenestrated.yaml")
    assert doc["name"] == "fenestrated"
    assert len(doc["segments"]) == len(design.segments)
    for seg in doc["segments"]:
        assert set(seg) >= {"index", "center_mm", "markers"}
        got = np.array([m["position_mm"] for m in seg["markers"]])
        np.testing.assert_allclose(got, design.segment_markers(seg["index"]), atol=1e-12)
        assert [m["type"] for m in seg["markers"]] == [0, 1, 2, 3, 4]


def test_design_show_text_and_name_lookup(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "show", "thoracic"]) == 0
    text = capsys.readouterr().out
    assert "design thoracic" in text and "height 179 mm" in text


def test_design_list(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "list"]) == 0
    out = capsys.readouterr().out
    for name in ("fenestrated", "iliac", "paper_fig3c", "thoracic"):
        assert name in out


def test_design_mesh_writes_file(tmp_path: Path) -> None:
    out = tmp_path / "iliac.ply"
    assert main(["design", "mesh", "iliac", "--out", str(out)]) == 0
    mesh = trimesh.load(out, force="mesh", process=False)
    assert len(mesh.vertices) > 30000


def test_bad_design_exits_2_with_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text((DESIGNS / "iliac.yaml").read_text().replace("gaps_mm: 3.6", "gaps_mm: -1"))
    assert main(["design", "show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml: gaps_mm[0]: must be > 0, got -1.0" in err
    assert main(["design", "mesh", str(bad), "--out", str(tmp_path / "x.obj")]) == 2
    assert main(["design", "mesh", "iliac", "--out", str(tmp_path / "x.vtk")]) == 2
    assert "unsupported format" in capsys.readouterr().err


def test_console_script_help_runs() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "stent_instantiation.cli.main", "design", "show", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "--json" in result.stdout


def test_design_meshes_and_summary(tmp_path: Path) -> None:
    from stent_instantiation.io.design_meshes import run_demo

    run_demo(tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    names = sorted(r["name"] for r in summary["designs"])
    assert names == ["fenestrated", "iliac", "paper_fig3c", "thoracic"]
    for name in names:
        for ext in (".ply", ".stl", ".obj"):
            assert (tmp_path / "meshes" / f"{name}{ext}").stat().st_size > 0
    assert "| fenestrated | 117 | 22-30 |" in (tmp_path / "summary.md").read_text()


@pytest.mark.slow
def test_demo_runs_the_graph_and_writes_its_outputs(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "141")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    assert main(["demo", "--out", str(tmp_path), "--frames", "6"]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["frames"] == 6 and report["frames_with_paths"] == 6
    assert report["mesh_distance_mm"]["mean"] < 2.5
    assert report["latency_ms"]["n"] == 6
    md = (tmp_path / "report.md").read_text()
    assert "## Accuracy against the simulator's ground truth" in md
    assert len(list((tmp_path / "overlays").glob("frame_*.png"))) == 6
    assert (tmp_path / "meshes" / "final_full.ply").stat().st_size > 100_000
    targets = json.loads((tmp_path / "targets.json").read_text())
    assert len(targets["frames"]) == 6 and targets["frames"][0]["targets"]
    header = (tmp_path / "targets.csv").read_text().splitlines()[0]
    assert header == "frame,stamp_s,path,index,x_mm,y_mm,z_mm"
    assert (tmp_path / "designs" / "meshes" / "fenestrated.ply").is_file()


@pytest.mark.parametrize(
    ("flag", "expected", "quiet"),
    [([], True, False), (["--no-radial-scale"], False, False), (["--quiet"], True, True)],
)
def test_evaluate_radial_scale_and_quiet_flags(
    tmp_path: Path, monkeypatch, flag, expected, quiet
) -> None:
    import stent_instantiation.evaluation.protocol as evaluation

    seen = {}

    def fake(preset, out, carm, **kwargs):
        seen.update(kwargs, preset=preset)
        return {}

    monkeypatch.setattr(evaluation, "run_evaluation", fake)
    assert main(["evaluate", "--preset", "quick", "--out", str(tmp_path), *flag]) == 0
    assert seen["radial_scale"] is expected and seen["preset"] == "quick"
    assert (seen["log"] is None) is quiet
