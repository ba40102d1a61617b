"""Reading an ONNX marker model file's metadata (what training and calibration wrote).

The marker network's file carries its settings as ONNX metadata (string key -> string
value; JSON for structured entries such as ``conditions``): the normalisation, the
thresholds, the counting rule, the pixel size it was trained at (written by
:func:`stent_instantiation.train.export.export_onnx` and ``train.calibrate --write``).
The detector reads the same entries from the session it runs
(:class:`stent_instantiation.detect.MarkerDetector`); this module reads them from a file,
for reports, calibration and tests. onnxruntime is imported on first use only.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from stent_instantiation.errors import DetectionError, StentInstantiationError
from stent_instantiation.io.json_file import loads_json
from stent_instantiation.io.messages import one_line, source_name
from stent_instantiation.io.resources import DEFAULT_MODEL_PATH


def inference_session(model_path: str | Path, **options: Any) -> Any:
    """An ``onnxruntime.InferenceSession`` of ``model_path``; a bad file is a DetectionError.

    Args:
        model_path: the ``.onnx`` file.
        **options: passed to ``InferenceSession`` (``providers``, ``sess_options``).

    Raises:
        DetectionError: the file is missing or not a model onnxruntime can load (one
            line naming the file, with onnxruntime's reason).
    """
    import onnxruntime as ort

    try:
        return ort.InferenceSession(str(model_path), **options)
    except Exception as exc:  # onnxruntime's own types (Fail, InvalidProtobuf, NoSuchFile ...)
        reason = one_line(str(exc).split(" failed:")[-1].strip(), 160)
        raise DetectionError(
            f"{source_name(model_path)}: cannot load the ONNX model ({reason})"
        ) from None


def model_metadata(model_path: str | Path | None = None) -> Mapping[str, Any]:
    """The metadata of an ONNX marker model (default: the shipped one), JSON fields decoded.

    Every value that parses as JSON (with the bounded loader,
    :func:`~stent_instantiation.io.json_file.loads_json`) is returned parsed (numbers,
    lists, objects), the others as the stored string.

    Raises:
        DetectionError: the file is not a model onnxruntime can load.
    """
    path = DEFAULT_MODEL_PATH if model_path is None else Path(model_path)
    sess = inference_session(path, providers=["CPUExecutionProvider"])
    out: dict[str, Any] = {}
    for key, value in sess.get_modelmeta().custom_metadata_map.items():
        try:
            out[key] = loads_json(value, f"{path} metadata {key}", StentInstantiationError)
        except StentInstantiationError:
            out[key] = value
    return out
