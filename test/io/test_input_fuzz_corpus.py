"""The fuzz corpus of test/data/fuzz/ (issue #19's repro inputs): clean, one-line refusals.

Each file once crashed or hung a command; see test/data/fuzz/README.md. The test simply
finishing is the time check (each took minutes or a traceback before).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from stent_instantiation.cli.main import main
from stent_instantiation.errors import DetectionError, LimitError
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.images import read_image
from stent_instantiation.io.limits import DesignLimitError
from stent_instantiation.io.onnx_model import model_metadata

FUZZ = Path(__file__).resolve().parents[1] / "data" / "fuzz"
ALIAS_BOMB = FUZZ / "design_alias_bomb.yaml"
PNG_HEADER = FUZZ / "png_header_100000x100000.png"


def test_the_corpus_is_there() -> None:
    assert ALIAS_BOMB.stat().st_size == 315
    assert PNG_HEADER.stat().st_size == 74


def test_alias_bomb_design(one_line) -> None:
    with pytest.raises(DesignLimitError) as info:
        load_design(ALIAS_BOMB)
    one_line(info.value, str(ALIAS_BOMB), "limit of 20000 nodes", "aliases expanded")


def test_alias_bomb_through_the_cli(capsys) -> None:
    assert main(["design", "show", str(ALIAS_BOMB)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(ALIAS_BOMB) in err and len(err) < 400


def test_png_header_100000(one_line) -> None:
    with pytest.raises(DetectionError) as info:
        read_image(PNG_HEADER)
    assert isinstance(info.value, LimitError)
    one_line(info.value, str(PNG_HEADER), "declares 100000 x 100000 pixels")


def test_png_header_through_the_cli(capfd) -> None:
    assert main(["detect", str(PNG_HEADER), "--detector", "classical", "--json"]) == 2
    captured = capfd.readouterr()
    err = captured.err.strip()
    assert "\n" not in err and str(PNG_HEADER) in err and "100000" in err
    assert "cv2.error" not in err and captured.out == ""


def test_bad_onnx_model_is_a_detection_error(tmp_path: Path, one_line) -> None:
    model = tmp_path / "model.onnx"
    model.write_bytes(b"not a protobuf at all")
    with pytest.raises(DetectionError) as info:
        model_metadata(model)
    one_line(info.value, str(model), "cannot load the ONNX model")


def test_markers_json_fuzz_through_the_cli(tmp_path: Path, capsys) -> None:
    cases = {
        "deep.json": "[" * 100_000,
        "nan.json": '{"markers": [{"u": NaN, "v": 1}]}',
        "bool.json": json.dumps({"markers": [{"u": True, "v": 1}]}),
        "string.json": json.dumps({"markers": [{"u": "123.5", "v": 1}]}),
        "huge_int.json": json.dumps({"markers": [{"u": 1, "v": 1, "segment": 2**63, "type": 0}]}),
        "binary.json": b"\x89PNG\r\n\x1a\n\xff\xfe",
    }
    for name, content in cases.items():
        path = tmp_path / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
        argv = [
            "solve",
            "--design",
            "iliac",
            "--markers",
            str(path),
            "--out",
            str(tmp_path / "r.json"),
        ]
        assert main(argv) == 2, name
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and str(path) in err, (name, err)
