"""Fuzz cases of the file and command-line inputs: images and models (``detect``), option
values, command lines and output paths.

Each function draws one case of its kind from a ``random.Random``; :data:`FILE_KINDS`
lists them (corpus_content has the expectations' meaning).
"""

from __future__ import annotations

import random
from collections.abc import Callable

import numpy as np
from corpus_content import (
    BAD,
    FEW,
    IMAGE,
    INPUT,
    MARKERS,
    MODEL,
    FuzzCase,
    binary_bytes,
    encoded,
    flip,
    grey_png,
    png,
    shipped_model,
)

# ------------------------------------------------------------------ images and models (detect)


def _detect_argv(rng: random.Random, *extra: str) -> tuple[str, ...]:
    detector = ("--detector", "classical") if rng.random() < 0.5 else ()
    return ("detect", IMAGE, *detector, *extra)


def _image_case(kind: str, rng: random.Random, data: bytes, expect: str = BAD) -> FuzzCase:
    return FuzzCase(kind, _detect_argv(rng), {"image.png": data}, expect, ("image.png",))


def _i_truncated(rng: random.Random) -> FuzzCase:
    data = grey_png(512, 512, rng.choice([8, 16]))
    return _image_case("image.truncated", rng, data[: rng.randrange(8, len(data) - 12)])


def _i_header_bomb(rng: random.Random) -> FuzzCase:
    w, h = rng.choice(
        [
            (100_000, 100_000),
            (30_000, 30_000),
            (65_535, 65_535),
            (2**31 - 1, 1),
            (1, 2**31 - 1),
            (20_000, 20_000),
            (46_000, 46_000),
        ]
    )
    return _image_case("image.header_bomb", rng, png(w, h, depth=rng.choice([8, 16])))


def _i_degenerate(rng: random.Random) -> FuzzCase:
    w, h = rng.choice([(0, 0), (0, 512), (512, 0), (1, 1), (2, 2), (7, 7), (512, 1)])
    data = png(w, h) if 0 in (w, h) else grey_png(w, h)
    return _image_case("image.degenerate_size", rng, data)


def _i_colour(rng: random.Random) -> FuzzCase:
    img = np.zeros((512, 512, rng.choice([3, 4])), np.uint8)
    img[::7] = 200
    ext = rng.choice([".png", ".png", ".jpg", ".tiff"]) if img.shape[2] == 3 else ".png"
    return _image_case("image.colour", rng, encoded(img, ext))


def _i_float_tiff(rng: random.Random) -> FuzzCase:
    img = np.full((512, 512), rng.choice([np.nan, np.inf, -np.inf]), np.float32)
    img[::3] = 1.0
    return _image_case("image.non_finite", rng, encoded(img, ".tiff"))


def _i_not_image(rng: random.Random) -> FuzzCase:
    data = rng.choice(
        [
            b"not an image\n",
            b"",
            binary_bytes(rng),
            b"\x89PNG\r\n\x1a\n" + binary_bytes(rng),
            b"\x89PNG\r\n\x1a\n",
            b"GIF89a" + binary_bytes(rng),
            b"II*\0" + binary_bytes(rng),
        ]
    )
    return _image_case("image.not_an_image", rng, data)


def _i_size_mismatch(rng: random.Random) -> FuzzCase:
    w, h = rng.choice([(256, 256), (512, 256), (1024, 1024), (511, 512), (64, 64)])
    return _image_case("image.size_mismatch", rng, grey_png(w, h, rng.choice([8, 16])))


def _i_bitflip(rng: random.Random) -> FuzzCase:
    return _image_case(
        "image.bitflip", rng, flip(grey_png(512, 512), rng, rng.randrange(1, 9)), INPUT
    )


def _i_depth(rng: random.Random) -> FuzzCase:
    depth = rng.choice([1, 2, 4, 8, 16])
    row_bytes = (512 * depth + 7) // 8
    row = bytes(rng.randrange(256) for _ in range(row_bytes))
    return _image_case("image.bit_depth", rng, png(512, 512, (b"\0" + row) * 512, depth), INPUT)


def _i_noise(rng: random.Random) -> FuzzCase:
    gen = np.random.default_rng(rng.randrange(2**32))
    img = gen.integers(0, rng.choice([2, 256, 65536]), (512, 512)).astype(np.uint16)
    return _image_case("image.noise", rng, encoded(img, ".png"), INPUT)


def _wrong_model(kind: str) -> bytes:
    """A valid ONNX model that is not a marker network (needs the ``onnx`` package)."""
    import onnx
    from onnx import TensorProto, helper

    if kind == "vector":
        x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [3])
        y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [3])
        graph = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "g", [x], [y])
    else:  # no input at all
        y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])
        const = helper.make_tensor("c", TensorProto.FLOAT, [1], [1.0])
        graph = helper.make_graph(
            [helper.make_node("Constant", [], ["y"], value=const)], "g", [], [y]
        )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return onnx._serialize(model) if hasattr(onnx, "_serialize") else model.SerializeToString()


def _model_case(rng: random.Random) -> FuzzCase:
    shipped = shipped_model()
    choice = rng.randrange(7)
    files = {"image.png": grey_png(512, 512)}
    model = MODEL
    if choice == 0:
        files["model.onnx"] = rng.choice([b"hello\n", b"", binary_bytes(rng)])
    elif choice == 1:
        files["model.onnx"] = shipped[: rng.randrange(1, 60_000)]
    elif choice in (2, 3):
        try:
            files["model.onnx"] = _wrong_model("vector" if choice == 2 else "empty")
        except ImportError:
            files["model.onnx"] = b"onnx not installed\n"
    elif choice == 4:
        files["model.onnx/"] = b""
    elif choice == 5:
        model = "{tmp}/missing.onnx"
    else:
        files["model.onnx"] = shipped[:16] + binary_bytes(rng)
    argv = ("detect", IMAGE, "--model", model)
    return FuzzCase("model.unusable", argv, files, BAD, ("model.onnx", "missing.onnx"))


def _model_bitflip(rng: random.Random) -> FuzzCase:
    files = {
        "image.png": grey_png(512, 512),
        "model.onnx": flip(shipped_model(), rng, rng.randrange(1, 5)),
    }
    return FuzzCase(
        "model.bitflip",
        ("detect", IMAGE, "--model", MODEL),
        files,
        INPUT,
        ("model.onnx", "image.png"),
    )


# ------------------------------------------------------------------ options and output paths


def _option_case(rng: random.Random) -> FuzzCase:
    table: list[tuple[tuple[str, ...], str, list[str]]] = [
        (("detect", IMAGE), "--threads", ["100000", "-5", "65", "abc", "1e3", "", " ", "9" * 5000]),
        (
            ("simulate", "--design", "iliac", "--out", "{tmp}/s"),
            "--views",
            ["0", "-1", "many", "1e9", "100001"],
        ),
        (
            ("simulate", "--design", "iliac", "--out", "{tmp}/s"),
            "--scenes",
            ["0", "-3", "x", "99999999"],
        ),
        (
            ("simulate", "--design", "iliac", "--out", "{tmp}/s"),
            "--seed",
            ["-1", "x", "1e3", str(2**64)],
        ),
        (
            ("simulate", "--design", "iliac", "--out", "{tmp}/s"),
            "--quanta",
            ["0", "-1", "nan", "inf", "1e400", "x"],
        ),
        (
            ("simulate", "--design", "iliac", "--out", "{tmp}/s"),
            "--motion-px",
            ["-1", "nan", "1e9"],
        ),
        (("evaluate", "--out", "{tmp}/e"), "--setups", ["0", "-1", "x", "1001"]),
        (("evaluate", "--out", "{tmp}/e"), "--seed", ["-1", "y"]),
        (("evaluate", "--out", "{tmp}/e"), "--preset", ["nope", "", "../x"]),
        (
            ("design", "mesh", "iliac", "--out", "{tmp}/m.ply"),
            "--height-step-mm",
            ["0", "-1", "nan", "1e400", "0.01", "x"],
        ),
        (
            ("design", "mesh", "iliac", "--out", "{tmp}/m.ply"),
            "--angle-step-deg",
            ["0", "0.7", "7", "nan", "50"],
        ),
        (("demo", "--out", "{tmp}/d"), "--frames", ["0", "-1", "x", "1e3"]),
        (("demo", "--out", "{tmp}/d"), "--seed", ["-1"]),
        (
            ("solve", "--markers", MARKERS, "--out", "{tmp}/r.json"),
            "--design",
            ["k" * 100_000, "", "/dev/zero", "nosuch"],
        ),
        (
            ("solve", "--design", "iliac", "--out", "{tmp}/r.json"),
            "--markers",
            ["/dev/zero", "/dev/null", "k" * 5000, "{tmp}"],
        ),
        (("detect", IMAGE), "--carm", ["/dev/zero", "nosuch", "k" * 5000]),
        (("detect", IMAGE), "--polarity", ["up", ""]),
    ]
    base, option, values = rng.choice(table)
    value = rng.choice(values)
    files = {"image.png": grey_png(512, 512), "markers.json": FEW}
    names = (option, value) if 0 < len(value) < 100 else (option,)
    return FuzzCase("option.bad_value", (*base, option, value), files, BAD, names)


def _command_case(rng: random.Random) -> FuzzCase:
    argv, names = rng.choice(
        [
            (("frobnicate",), ("frobnicate",)),
            (("solve",), ("--design",)),
            (("design", "show", "iliac", "--no-such-option"), ("--no-such-option",)),
            (("detect",), ("image",)),
            (("design",), ("ACTION",)),
            ((), ("COMMAND",)),
            (("--debug", "solve", "--out"), ("--out",)),
            (("design", "show", "iliac", "extra"), ("extra",)),
        ]
    )
    return FuzzCase("option.command_line", argv, {}, BAD, names)


def _out_case(rng: random.Random) -> FuzzCase:
    long = "a" * 300
    table: list[tuple[tuple[str, ...], dict[str, bytes], tuple[str, ...]]] = [
        (("solve", "--design", "iliac", "--markers", MARKERS, "--out", "{tmp}"), {}, ("tmp",)),
        (
            ("solve", "--design", "iliac", "--markers", MARKERS, "--out", "{file:blocker}/r.json"),
            {"blocker": b"x"},
            ("blocker",),
        ),
        (
            ("solve", "--design", "iliac", "--markers", MARKERS, "--out", f"{{tmp}}/{long}.json"),
            {},
            ("a" * 20,),
        ),
        (
            (
                "solve",
                "--design",
                "iliac",
                "--markers",
                MARKERS,
                "--out",
                "{tmp}/r.json",
                "--mesh",
                "{tmp}/m.vtk",
            ),
            {},
            ("m.vtk",),
        ),
        (
            ("solve", "--design", "iliac", "--markers", MARKERS, "--out", "{tmp}/r.ply"),
            {},
            ("r.ply",),
        ),
        (("design", "mesh", "iliac", "--out", "{file:d.ply}"), {"d.ply/": b""}, ("d.ply",)),
        (("design", "mesh", "iliac", "--out", "{tmp}/m.txt"), {}, ("m.txt",)),
        (
            ("design", "mesh", "iliac", "--out", "/proc/no_such_dir/m.ply"),
            {},
            ("no_such_dir", "m.ply"),
        ),
        (
            ("design", "mesh", "iliac", "--out", "{file:blocker}/x/m.ply"),
            {"blocker": b"x"},
            ("blocker",),
        ),
        (
            ("simulate", "--design", "iliac", "--out", "{file:blocker}"),
            {"blocker": b"x"},
            ("blocker",),
        ),
        (("evaluate", "--out", "{file:blocker}"), {"blocker": b"x"}, ("blocker",)),
        (("demo", "--out", "{file:blocker}/d"), {"blocker": b"x"}, ("blocker",)),
    ]
    argv, files, names = rng.choice(table)
    return FuzzCase("out.unusable", argv, {"markers.json": FEW, **files}, BAD, names)


#: Kind -> generator of the file and command-line inputs.
FILE_KINDS: dict[str, Callable[[random.Random], FuzzCase]] = {
    "image.truncated": _i_truncated,
    "image.header_bomb": _i_header_bomb,
    "image.degenerate_size": _i_degenerate,
    "image.colour": _i_colour,
    "image.non_finite": _i_float_tiff,
    "image.not_an_image": _i_not_image,
    "image.size_mismatch": _i_size_mismatch,
    "image.bitflip": _i_bitflip,
    "image.bit_depth": _i_depth,
    "image.noise": _i_noise,
    "model.unusable": _model_case,
    "model.bitflip": _model_bitflip,
    "option.bad_value": _option_case,
    "option.command_line": _command_case,
    "out.unusable": _out_case,
}
