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
    assert names == [
        "fenestrated",
        "fenestrated_coded",
        "iliac",
        "iliac_coded",
        "paper_fig3c",
        "thoracic",
        "thoracic_coded",
    ]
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


# ---------------------------------------------------------------------- the error boundary

INTERNAL_HINT = "(please report; rerun with --debug for the traceback)"


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def _raising(exc: BaseException):
    def command(args) -> int:
        raise exc

    return command


@pytest.mark.parametrize(
    ("exc", "shown"),
    [
        (np.linalg.LinAlgError("Singular matrix"), "numpy.linalg.LinAlgError: Singular matrix"),
        (MemoryError(), "MemoryError"),
        (RecursionError("maximum recursion depth exceeded"), "RecursionError: maximum recursion"),
        (OverflowError("int too large to convert to float"), "OverflowError: int too large"),
        (ValueError("a plain ValueError is not bad input"), "ValueError: a plain ValueError"),
        (FileNotFoundError("config/ not found"), "FileNotFoundError: config/ not found"),
        (KeyError("segments"), "KeyError: 'segments'"),
    ],
)
def test_internal_errors_exit_1_on_one_line(monkeypatch, capsys, exc, shown) -> None:
    import stent_instantiation.cli.design as design_cli

    monkeypatch.setattr(design_cli, "_cmd_design_list", _raising(exc))
    assert main(["design", "list"]) == 1
    captured = capsys.readouterr()
    (line,) = _lines(captured.err)
    assert line.startswith(f"stent-instantiation: internal error: {shown}")
    assert line.endswith(INTERNAL_HINT) and captured.out == ""


def test_debug_prints_the_traceback(monkeypatch, capsys) -> None:
    import cv2

    import stent_instantiation.cli.design as design_cli

    monkeypatch.setattr(design_cli, "_cmd_design_list", _raising(cv2.error("bad things")))
    assert main(["design", "list", "--debug"]) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err
    assert (
        _lines(err)[-1]
        == f"stent-instantiation: internal error: cv2.error: bad things {INTERNAL_HINT}"
    )
    assert main(["--debug", "design", "list"]) == 1  # before the subcommand too
    assert "Traceback (most recent call last)" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("exc", "status", "expected"),
    [
        (FileNotFoundError(2, "No such file or directory", "/x/in.json"), 2, "/x/in.json: No such"),
        (IsADirectoryError(21, "Is a directory", "/x/out"), 2, "/x/out: Is a directory"),
        (PermissionError(13, "Permission denied", "/x/o.ply"), 2, "/x/o.ply: Permission denied"),
        (OSError(5, "Input/output error", "/x/f"), 1, "internal error: OSError"),
        (KeyboardInterrupt(), 130, "stent-instantiation: interrupted"),
    ],
)
def test_os_errors_and_interrupts(monkeypatch, capsys, exc, status, expected) -> None:
    import stent_instantiation.cli.design as design_cli

    monkeypatch.setattr(design_cli, "_cmd_design_list", _raising(exc))
    assert main(["design", "list"]) == status
    (line,) = _lines(capsys.readouterr().err)
    assert expected in line


def test_broken_pipe_is_not_an_error(monkeypatch, capsys) -> None:
    import stent_instantiation.cli.design as design_cli

    monkeypatch.setattr(design_cli, "_cmd_design_list", _raising(BrokenPipeError()))
    saved = sys.stdout
    try:
        assert main(["design", "list"]) == 0
    finally:
        sys.stdout = saved
    assert capsys.readouterr().err == ""


def test_bad_input_messages_are_one_bounded_line(monkeypatch, capsys) -> None:
    import stent_instantiation.cli.design as design_cli
    from stent_instantiation.cli.boundary import MESSAGE_CHARS
    from stent_instantiation.errors import DesignError

    message = "d.yaml: not valid YAML: line 3\n  in '<unicode>'\r\n\x1b[31m" + "x" * 5000
    monkeypatch.setattr(design_cli, "_cmd_design_list", _raising(DesignError(message)))
    assert main(["design", "list"]) == 2
    (line,) = _lines(capsys.readouterr().err)
    assert line.startswith("stent-instantiation: error: d.yaml: not valid YAML: line 3\\n  in")
    assert "\\r\\n\\x1b[31m" in line and len(line) <= MESSAGE_CHARS and "x ... xxx" in line


def test_one_line_escapes_and_truncates() -> None:
    from stent_instantiation.cli.boundary import one_line

    assert one_line("a\nb\tc\x00d") == "a\\nb c\\x00d"
    assert one_line("é ü ok") == "é ü ok"
    assert one_line("y" * 48 + "end", limit=12) == "yyy ... yend"
    assert len(one_line("z" * 10**7)) == 300
    assert one_line("short", limit=10) == "short"


def test_warnings_and_native_output_only_with_debug(monkeypatch, capfd) -> None:
    import os
    import warnings

    import stent_instantiation.cli.design as design_cli
    from stent_instantiation.cli.boundary import native_stderr_captured

    def noisy(args) -> int:
        warnings.warn("a library warning", RuntimeWarning, stacklevel=1)
        with np.errstate(divide="warn"):
            np.log(np.zeros(1))
        with native_stderr_captured():
            os.write(2, b"libpng warning: iCCP: known incorrect sRGB profile\n")
        return 0

    monkeypatch.setattr(design_cli, "_cmd_design_list", noisy)
    assert main(["design", "list"]) == 0
    assert capfd.readouterr().err == ""
    assert main(["design", "list", "--debug"]) == 0
    err = capfd.readouterr().err
    assert "a library warning" in err and "divide by zero" in err
    assert "native: libpng warning: iCCP" in err


def test_usage_errors_return_2_with_one_line(capsys) -> None:
    assert main(["solve"]) == 2
    (line,) = _lines(capsys.readouterr().err)
    assert line.startswith("stent-instantiation solve: error: the following arguments are required")
    assert main(["frobnicate"]) == 2
    (line,) = _lines(capsys.readouterr().err)
    assert "invalid choice: 'frobnicate'" in line
    assert main(["--version"]) == 0


def test_every_help_documents_the_exit_statuses(capsys) -> None:
    for argv in (["--help"], ["solve", "--help"], ["design", "mesh", "--help"]):
        assert main(argv) == 0
        out = capsys.readouterr().out
        assert "exit status:" in out and "130  interrupted" in out and "--debug" in out


def test_error_types() -> None:
    from stent_instantiation.errors import (
        InternalError,
        LimitError,
        StentInstantiationError,
        UsageError,
    )

    assert issubclass(LimitError, StentInstantiationError)
    assert issubclass(UsageError, ValueError) and UsageError("x", "p").prog == "p"
    assert not issubclass(InternalError, StentInstantiationError)


# ---------------------------------------------------------------------- option values


def _png(path: Path, shape=(512, 512)) -> Path:
    import cv2

    cv2.imwrite(str(path), np.zeros(shape, np.uint16))
    return path


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["detect", "{img}", "--threads", "100000"], "--threads"),
        (["detect", "{img}", "--threads", "-5"], "--threads"),
        (["detect", "{img}", "--threads", "two"], "--threads"),
        (["design", "mesh", "iliac", "--out", "{tmp}/m.ply", "--angle-step-deg", "0.7"], "--angle"),
        (
            ["design", "mesh", "iliac", "--out", "{tmp}/m.ply", "--height-step-mm", "nan"],
            "--height",
        ),
        (
            ["design", "mesh", "iliac", "--out", "{tmp}/m.ply", "--height-step-mm", "1e400"],
            "--height",
        ),
        (["simulate", "--design", "iliac", "--out", "{tmp}/s", "--scenes", "0"], "--scenes"),
        (["simulate", "--design", "iliac", "--out", "{tmp}/s", "--views", "many"], "--views"),
        (["simulate", "--design", "iliac", "--out", "{tmp}/s", "--quanta", "-1"], "--quanta"),
        (["simulate", "--design", "iliac", "--out", "{tmp}/s", "--seed", "-1"], "--seed"),
        (["evaluate", "--out", "{tmp}/e", "--setups", "0"], "--setups"),
        (["evaluate", "--out", "{tmp}/e", "--preset", "nope"], "--preset"),
        (["demo", "--out", "{tmp}/d", "--frames", "0"], "--frames"),
        (["solve", "--design", "iliac", "--markers", "/dev/zero", "--out", "{tmp}/r"], "--markers"),
        (["solve", "--design", "/dev/zero", "--markers", "{img}", "--out", "{tmp}/r"], "--design"),
    ],
)
def test_option_values_are_checked_when_parsed(tmp_path: Path, capsys, argv, option) -> None:
    img = _png(tmp_path / "f.png")
    filled = [a.replace("{img}", str(img)).replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(filled) == 2
    (line,) = _lines(capsys.readouterr().err)
    assert f"error: argument {option}" in line


def test_threads_range_includes_0_and_64(tmp_path: Path) -> None:
    from stent_instantiation.cli.main import build_parser

    img = str(_png(tmp_path / "f.png"))
    for n in ("0", "1", "64"):
        args = build_parser(["detect"]).parse_args(["detect", img, "--threads", n])
        assert args.threads == int(n)


def test_design_mesh_refuses_a_grid_too_fine(tmp_path: Path, capsys) -> None:
    out = tmp_path / "m.ply"
    argv = ["design", "mesh", "thoracic", "--out", str(out), "--height-step-mm", "0.1"]
    assert main([*argv, "--angle-step-deg", "0.1"]) == 2
    (line,) = _lines(capsys.readouterr().err)
    assert "thoracic.yaml: --height-step-mm 0.1 and --angle-step-deg 0.1 give" in line
    assert not out.exists()


def test_mesh_suffixes_are_the_export_formats() -> None:
    from stent_instantiation.cli.arguments import MESH_SUFFIXES
    from stent_instantiation.geometry.mesh import EXPORT_FORMATS

    assert tuple(MESH_SUFFIXES) == tuple(EXPORT_FORMATS)


# ---------------------------------------------------------------------- output paths


@pytest.fixture()
def few_markers(tmp_path: Path) -> Path:
    path = tmp_path / "few.json"
    path.write_text(json.dumps({"markers": [{"u": 100.0, "v": 120.0}, {"u": 140.0, "v": 160.0}]}))
    return path


@pytest.mark.parametrize(
    ("out", "expected"),
    [
        ("{tmp}", "{tmp}: is a folder, expected a file"),
        ("{tmp}/blocker/r.json", "{tmp}/blocker/r.json: {tmp}/blocker is not a folder"),
        ("{tmp}/blocker/x/y/r.json", "{tmp}/blocker is not a folder"),
        ("{tmp}/" + "a" * 300 + ".json", "File name too long"),
        ("{tmp}/r.ply", "{tmp}/r.ply: the mesh would overwrite it (give --mesh)"),
    ],
)
def test_unusable_out_paths(tmp_path: Path, few_markers: Path, capsys, out, expected) -> None:
    (tmp_path / "blocker").write_text("a file")
    argv = ["solve", "--design", "fenestrated", "--markers", str(few_markers)]
    assert main([*argv, "--out", out.replace("{tmp}", str(tmp_path))]) == 2
    (line,) = _lines(capsys.readouterr().err)
    assert "argument --out: " in line and expected.replace("{tmp}", str(tmp_path)) in line


def test_out_folders_and_writability(
    tmp_path: Path, few_markers: Path, capsys, monkeypatch
) -> None:
    import os

    blocker = tmp_path / "blocker"
    blocker.write_text("a file")
    assert main(["simulate", "--design", "iliac", "--out", str(blocker)]) == 2
    assert f"argument --out: {blocker}: exists and is not a folder" in capsys.readouterr().err
    monkeypatch.setattr(os, "access", lambda path, mode: False)
    argv = ["solve", "--design", "iliac", "--markers", str(few_markers)]
    assert main([*argv, "--out", str(tmp_path / "new" / "r.json")]) == 2
    err = capsys.readouterr().err
    assert f"argument --out: {tmp_path}/new/r.json: {tmp_path} is not writable" in err


def test_mesh_format_is_checked_when_parsed(tmp_path: Path, few_markers: Path, capsys) -> None:
    argv = ["solve", "--design", "iliac", "--markers", str(few_markers), "--out"]
    assert main([*argv, str(tmp_path / "r.json"), "--mesh", str(tmp_path / "m.vtk")]) == 2
    assert "unsupported format '.vtk' (use one of .ply, .stl, .obj)" in capsys.readouterr().err


# ---------------------------------------------------------------------- errors name their file


def test_no_usable_pose_names_the_markers_file(few_markers: Path, tmp_path: Path, capsys) -> None:
    argv = ["solve", "--design", "fenestrated", "--markers", str(few_markers)]
    assert main([*argv, "--out", str(tmp_path / "r.json")]) == 2
    (line,) = _lines(capsys.readouterr().err)
    assert line.startswith(f"stent-instantiation: error: {few_markers}: no stent segment has a")


def test_image_size_error_names_the_image(tmp_path: Path, capsys) -> None:
    img = _png(tmp_path / "small.png", (64, 80))
    assert main(["detect", str(img), "--detector", "classical"]) == 2
    (line,) = _lines(capsys.readouterr().err)
    assert line.startswith(f"stent-instantiation: error: {img}: image is 80 x 64 px")


def test_errors_naming_prefixes_once() -> None:
    from stent_instantiation.cli.boundary import errors_naming
    from stent_instantiation.errors import PoseError

    with pytest.raises(PoseError, match=r"^m\.json: too few points$"), errors_naming("m.json"):
        raise PoseError("too few points")
    with pytest.raises(PoseError, match=r"^bad m\.json$"), errors_naming("m.json"):
        raise PoseError("bad m.json")
    with pytest.raises(KeyError), errors_naming("m.json"):
        raise KeyError("not bad input: unchanged")


@pytest.mark.parametrize("content", ["text", "truncated", "random", "folder", "missing"])
def test_unusable_model_is_bad_input(tmp_path: Path, capsys, content) -> None:
    from stent_instantiation.io.resources import DEFAULT_MODEL_PATH

    img = _png(tmp_path / "f.png")
    model = tmp_path / "model.onnx"
    if content == "text":
        model.write_text("hello\n")
    elif content == "truncated":
        model.write_bytes(DEFAULT_MODEL_PATH.read_bytes()[:5000])
    elif content == "random":
        model.write_bytes(np.random.default_rng(0).bytes(3000))
    elif content == "folder":
        model.mkdir()
    assert main(["detect", str(img), "--model", str(model)]) == 2
    (line,) = _lines(capsys.readouterr().err)
    assert f"{model}: " in line
    if content in ("text", "truncated", "random"):  # the loader's words, or the CLI's
        assert line.startswith(f"stent-instantiation: error: {model}: ")
        assert "ONNX model (" in line


def test_detect_refuses_a_noise_frame_with_more_markers_than_max_markers(tmp_path, capsys) -> None:
    """Issue #19: ``detect`` returned 423 markers on salt-and-pepper noise with exit 0."""
    import cv2

    rng = np.random.default_rng(19)
    img = np.full((512, 512), 20000, np.uint16)
    flips = rng.random(img.shape)
    img[flips < 0.02], img[flips > 0.98] = 0, 65535
    path = tmp_path / "salt_and_pepper.png"
    cv2.imwrite(str(path), img)
    assert main(["detect", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(path) in err and "more than --max-markers 200" in err
    assert main(["detect", str(path), "--max-markers", "0", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["markers"]) > 200
