"""Re-choose an exported marker model's thresholds on its own validation frames.

The training chooses the mask threshold, the detection threshold and the counting rule
on its validation frames (:mod:`stent_instantiation.train.thresholds`) and stores them in
the ONNX metadata. When the centre extraction changes (e.g. the peak rule of
:func:`stent_instantiation.detect.extract_markers`), the same choice is made again here
for an existing model, without retraining: the validation frames are rendered exactly as
the training drew them (stream ``[VAL_SEED_TAG, seed]`` with the model's seed, the
:class:`~stent_instantiation.train.data.FrameConditions` of its ``conditions`` metadata,
else the defaults), the ONNX model is run by
onnxruntime, and with ``--write`` the three values are written back into the model file,
with the validation frames' pixel size at the isocentre (``mm_per_px_at_isocenter``, the
scale the detector resamples other frames to) and a ``calibration`` entry naming the
command. Needs the ``onnx`` package (the
``train`` extra) only for ``--write``.

Usage (the shipped model)::

    .venv/bin/python -m stent_instantiation.train.calibrate --write
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from stent_instantiation.detect import (
    DEFAULT_MODEL_PATH,
    MarkerDetector,
    mm_per_px_at_isocenter,
)
from stent_instantiation.train.data import (
    VAL_SEED_TAG,
    FrameConditions,
    FrameSource,
    conditions_from_metadata,
    render_frames,
)
from stent_instantiation.train.onnx_metadata import set_metadata
from stent_instantiation.train.thresholds import (
    DEFAULT_VAL_FRAMES,
    THRESHOLDS,
    f2_score,
    select_thresholds,
)

#: The metadata keys this command rewrites (the last: the validation frames' pixel size
#: at the isocentre, the scale :class:`~stent_instantiation.detect.MarkerDetector`
#: resamples other frames to).
CALIBRATED_KEYS = ("threshold", "detection_threshold", "count_by", "mm_per_px_at_isocenter")


def model_conditions(metadata: dict[str, str]) -> FrameConditions:
    """The frame conditions a model was trained under.

    Its ``conditions`` metadata (written by the training since it records them), else
    the defaults.
    """
    raw = metadata.get("conditions")
    if raw is None:
        return FrameConditions()
    return conditions_from_metadata(json.loads(raw))


def calibrate(
    model_path: str | Path = DEFAULT_MODEL_PATH,
    seed: int | None = None,
    val_frames: int = DEFAULT_VAL_FRAMES,
    log: TextIO | None = sys.stderr,
) -> dict[str, Any]:
    """The validation of ``model_path`` on the training's validation frames.

    Args:
        model_path: an ONNX model exported by the training.
        seed: the training seed (default: the model's ``seed`` metadata, else 0).
        val_frames: validation frames (the training's default).
        log: progress stream (None: quiet).

    Returns:
        :func:`~stent_instantiation.train.thresholds.select_thresholds`' result plus
        ``"seed"``, ``"val_frames"``, ``"mm_per_px_at_isocenter"`` (of the validation
        frames' C-arm) and ``"previous"`` (the metadata values before).

    Raises:
        FileNotFoundError: no model file.
    """
    path = Path(model_path)
    if not path.is_file():
        raise FileNotFoundError(f"marker model not found: {path}")
    det = MarkerDetector.load(path, fallback=False, allow_spinning=False)
    assert isinstance(det, MarkerDetector)
    meta = det.metadata
    if seed is None:
        seed = int(json.loads(meta.get("seed", "0")))
    source = FrameSource(model_conditions(meta), det.channels, contrast_noise=det.contrast_noise)
    frames = render_frames(
        source, np.random.default_rng([VAL_SEED_TAG, seed]), val_frames, log, "validation"
    )
    out = select_thresholds(det.predict, frames, THRESHOLDS)
    out["seed"] = seed
    out["val_frames"] = val_frames
    out["mm_per_px_at_isocenter"] = mm_per_px_at_isocenter(source.carm)
    out["previous"] = {k: meta.get(k) for k in CALIBRATED_KEYS}
    return out


def write_thresholds(model_path: str | Path, result: dict[str, Any], command: str) -> None:
    """Write a calibration ``result`` into the metadata of ``model_path``.

    The mask threshold, detection threshold, counting rule and pixel size, and a
    ``calibration`` entry with ``command``.
    """
    import onnx

    path = Path(model_path)
    proto = onnx.load(str(path))
    values = {
        "threshold": f"{float(result['mask_threshold']):.6g}",
        "detection_threshold": f"{float(result['detection_threshold']):g}",
        "count_by": str(result["count_by"]),
        "mm_per_px_at_isocenter": f"{float(result['mm_per_px_at_isocenter']):.9g}",
        "calibration": json.dumps(
            {"command": command, "seed": result["seed"], "val_frames": result["val_frames"]}
        ),
    }
    set_metadata(proto, values)
    onnx.checker.check_model(proto)
    path.write_bytes(proto.SerializeToString())


def format_result(result: dict[str, Any]) -> str:
    """A short text report: the chosen values and the F2 table by threshold."""
    lines = [
        f"seed {result['seed']}, {result['val_frames']} validation frames",
        f"mask threshold {result['mask_threshold']:g} "
        f"(IoU {result['iou_by_threshold'][result['mask_threshold']]:.3f})",
        f"detection threshold {result['detection_threshold']:g}, count by {result['count_by']}",
        f"previous metadata: {result['previous']}",
        "threshold/count  recall  precision  FP/frame  F2",
    ]
    for key, d in result["detection"].items():
        lines.append(
            f"{key:>15s}  {100 * d['recall']:6.2f}  {100 * d['precision']:9.2f}  "
            f"{d['fp_per_frame']:8.2f}  {f2_score(d):.4f}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: see the module docstring."""
    p = argparse.ArgumentParser(
        prog="python -m stent_instantiation.train.calibrate",
        description="Re-choose a marker model's thresholds on the training's validation frames.",
    )
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL_PATH, help="ONNX model")
    p.add_argument("--seed", type=int, default=None, help="training seed (default: metadata)")
    p.add_argument("--val-frames", type=int, default=DEFAULT_VAL_FRAMES)
    p.add_argument("--write", action="store_true", help="write the values into the model")
    p.add_argument("--json", type=Path, default=None, help="also write the result here")
    a = p.parse_args(argv)
    if a.val_frames < 1:
        p.error(f"--val-frames must be >= 1, got {a.val_frames}")
    try:
        result = calibrate(a.model, a.seed, a.val_frames)
    except FileNotFoundError as exc:
        print(f"calibrate: error: {exc}", file=sys.stderr)
        return 2
    print(format_result(result))
    if a.json is not None:
        a.json.write_text(json.dumps(result, indent=1, default=str) + "\n", "utf-8")
    if a.write:
        command = "python -m stent_instantiation.train.calibrate " + " ".join(
            sys.argv[1:] if argv is None else list(argv)
        )
        write_thresholds(a.model, result, command.strip())
        print(f"wrote {', '.join(CALIBRATED_KEYS)} into {a.model}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
