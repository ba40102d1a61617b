"""``stent-instantiation detect``: the stent markers in one image.

Prints the marker centres as text, or with ``--json`` the ``{"markers": [{"u", "v",
"score", "area", ...}]}`` document of DESIGN.md ("Contracts") on stdout.

Bad input names its file: an image that cannot be decoded (OpenCV's own error included)
or does not fit the C-arm names the image, a ``--model`` that onnxruntime cannot load
or run is "not a usable ONNX model". What OpenCV, libpng and onnxruntime write on stderr
is kept for ``--debug`` (:func:`~stent_instantiation.cli.boundary.native_stderr_captured`).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from stent_instantiation.cli.arguments import add_carm, input_file, int_in, model_file
from stent_instantiation.cli.boundary import errors_naming, native_stderr_captured, one_line
from stent_instantiation.detect import POLARITIES
from stent_instantiation.errors import DetectionError, StentInstantiationError

#: The most onnxruntime intra-op threads ``--threads`` takes (0: onnxruntime's default,
#: one per physical core).
MAX_THREADS = 64
#: ``--max-markers`` default: the ``marker_segmentation`` node's ``max_markers``.
DEFAULT_MAX_MARKERS = 200


def add_detect_command(sub: Any) -> None:
    """Add ``detect`` to the sub-parsers ``sub``."""
    p = sub.add_parser("detect", help="detect the stent markers in one image")
    p.add_argument("image", type=input_file, help="8/16-bit single-channel PNG/TIFF")
    add_carm(p)
    p.add_argument(
        "--detector",
        choices=["onnx", "classical"],
        default="onnx",
        help="the shipped Focal U-Net (default) or the classical top-hat detector",
    )
    p.add_argument("--model", type=model_file, default=None, help="another ONNX model file")
    p.add_argument(
        "--threads",
        type=int_in(0, MAX_THREADS),
        default=2,
        help=f"onnxruntime intra-op threads, 0..{MAX_THREADS} (0: one per core; default 2)",
    )
    p.add_argument(
        "--polarity",
        choices=list(POLARITIES),
        default="bright",
        help="bright: more attenuation is brighter (log image, as the simulator writes it; "
        "default); dark: markers dark on grey (a fluoroscopy display); transmission: linear "
        "in the transmitted intensity (raw detector counts), converted by -log",
    )
    p.add_argument(
        "--max-markers",
        type=int_in(0, 100_000),
        default=DEFAULT_MAX_MARKERS,
        help="more markers than this: the frame is refused as noise-only or of the wrong "
        f"polarity, exit 2, as the segmentation node does (0: no limit; default "
        f"{DEFAULT_MAX_MARKERS})",
    )
    p.add_argument("--json", action="store_true", help='print {"markers": [...]} (DESIGN.md)')
    p.set_defaults(func=_cmd_detect)


def _library_message(exc: BaseException) -> str:
    """A library exception as ``TYPE: first line`` (OpenCV's location prefix dropped)."""
    text = str(exc).strip()
    if "error: " in text:  # "OpenCV(5.1.0) /io/.../loadsave.cpp:80: error: (-215:...) ..."
        text = text.split("error: ", 1)[1]
    kind = type(exc)
    package = kind.__module__.split(".")[0]
    name = kind.__name__ if package == "builtins" else f"{package}.{kind.__name__}"
    return f"{name}: {one_line(text, 160)}"


def read_image_file(path: Path) -> Any:
    """The image of ``path`` (:func:`~stent_instantiation.io.images.read_image`).

    Raises:
        DetectionError: unreadable, undecodable (OpenCV's error), or not single-channel;
            the message names ``path``.
    """
    import cv2

    from stent_instantiation.io.images import read_image

    with errors_naming(path):
        try:
            return read_image(path)
        except cv2.error as exc:
            raise DetectionError(f"{path}: cannot decode image ({_library_message(exc)})") from exc


@contextmanager
def _model_run_errors(model: Path | None) -> Iterator[None]:
    """Errors of onnxruntime running a user's ``model``, as :class:`DetectionError`.

    The shipped model's failures (``model`` None) stay internal errors.
    """
    try:
        yield
    except Exception as exc:
        if model is None or not type(exc).__module__.startswith("onnxruntime"):
            raise
        raise DetectionError(f"{model}: not a usable ONNX model ({_library_message(exc)})") from exc


def _load_detector(args: argparse.Namespace) -> Any:
    from stent_instantiation.detect import load_detector

    if args.model is None or args.detector != "onnx":
        return load_detector(args.detector, args.model, args.threads)
    try:
        return load_detector(args.detector, args.model, args.threads)
    except StentInstantiationError as exc:
        if str(args.model) not in str(exc):
            exc.args = (f"{args.model}: {exc}",)
        raise
    except Exception as exc:  # any failure to load the user's file is about that file
        raise DetectionError(
            f"{args.model}: not a usable ONNX model ({_library_message(exc)})"
        ) from exc


def _cmd_detect(args: argparse.Namespace) -> int:
    from stent_instantiation.detect import check_polarity
    from stent_instantiation.geometry.carm import load_carm

    check_polarity(args.polarity)
    carm = load_carm(args.carm)
    with native_stderr_captured():
        image = read_image_file(args.image)
        detector = _load_detector(args)
        with _model_run_errors(args.model), errors_naming(args.image):
            det = detector.detect(image, carm, args.polarity)
    if args.max_markers and len(det) > args.max_markers:
        raise DetectionError(
            f"{args.image}: {len(det)} markers found, more than --max-markers "
            f"{args.max_markers}: a noise-only frame or the wrong --polarity"
        )
    if args.json:
        print(json.dumps(det.to_json()))
    else:
        print(f"{len(det)} markers ({det.detector}, {det.timings_ms.get('total', 0.0):.1f} ms)")
        for (u, v), score, area in zip(det.uv, det.score, det.area, strict=True):
            print(f"  u={u:8.2f}  v={v:8.2f}  score={score:.3f}  area={int(area)} px")
    return 0
