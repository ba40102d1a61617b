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

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from stent_instantiation.io.resources import DEFAULT_MODEL_PATH


def model_metadata(model_path: str | Path | None = None) -> Mapping[str, Any]:
    """The metadata of an ONNX marker model (default: the shipped one), JSON fields decoded.

    Every value that parses as JSON is returned parsed (numbers, lists, objects), the
    others as the stored string.
    """
    import onnxruntime as ort

    path = DEFAULT_MODEL_PATH if model_path is None else Path(model_path)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    out: dict[str, Any] = {}
    for key, value in sess.get_modelmeta().custom_metadata_map.items():
        try:
            out[key] = json.loads(value)
        except (json.JSONDecodeError, TypeError):
            out[key] = value
    return out
