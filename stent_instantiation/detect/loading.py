"""Choosing a detector by name, and the ``detect`` command's run on one image file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from stent_instantiation.detect.classical import ClassicalDetector
from stent_instantiation.detect.onnx_backend import MarkerDetector
from stent_instantiation.detect.preprocessing import check_polarity
from stent_instantiation.detect.results import Detections
from stent_instantiation.io.images import read_image


def load_detector(
    kind: str = "onnx", model_path: str | Path | None = None, intra_op_threads: int = 2
) -> MarkerDetector | ClassicalDetector:
    """The detector of ``kind``: ``"onnx"`` or ``"classical"``.

    ``"onnx"``: :meth:`MarkerDetector.load` of ``model_path`` (default: the shipped
    model) with ``intra_op_threads``; it falls back to the classical detector with a
    ``RuntimeWarning`` when the model or onnxruntime is missing.

    Raises:
        ValueError: an unknown ``kind``.
    """
    if kind == "onnx":
        return MarkerDetector.load(model_path, intra_op_threads=intra_op_threads)
    if kind == "classical":
        return ClassicalDetector()
    raise ValueError(f"detector kind must be 'onnx' or 'classical', got {kind!r}")


def detect_file(
    image_path: str | Path,
    carm: Any | None = None,
    detector: str = "onnx",
    model_path: str | Path | None = None,
    intra_op_threads: int = 2,
    polarity: str = "bright",
) -> Detections:
    """Detect markers in an image file (the ``detect`` command).

    :func:`~stent_instantiation.io.images.read_image`, then :func:`load_detector`
    (``"onnx"`` falls back to the classical detector with a warning when the model is
    missing) and ``detect(image, carm, polarity)``. The polarity is checked before the
    file is read.

    Raises:
        DetectionError: an unknown polarity, an unreadable or multi-channel file, a bad
            image or a size mismatch with ``carm``.
    """
    check_polarity(polarity)
    image = read_image(image_path)
    det = load_detector(detector, model_path, intra_op_threads)
    return det.detect(image, carm, polarity)
