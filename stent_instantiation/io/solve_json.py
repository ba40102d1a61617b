"""The result document of ``stent-instantiation solve`` (DESIGN.md, "Contracts").

One frame's :class:`~stent_instantiation.pipeline.Instantiation` as JSON, everything in
the X-ray source frame (``xray_source``), mm::

    {"format_version", "frame_id",
     "segments": [{"index", "R": 3x3, "t_mm": [3], "markers_mm": [[x, y, z] ...],
                   "reprojection_rms_px" (null if none), "status", "confidence",
                   "n_markers", "radial_scale"}],
     "markers": [{"segment", "type"}],   # the classification, input order
     "mesh_path", "centerline_mm": [[x, y, z] ...],
     "targets": [{"name", "kind", "center_mm", "normal", "path_mm": [[x, y, z] ...]}],
     "timings_ms": {stage: ms}}
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from stent_instantiation.pipeline import Instantiation

#: Format version of the solve JSON.
SOLVE_FORMAT_VERSION = 1


def solve_document(result: Instantiation, mesh_path: str | None = None) -> dict[str, Any]:
    """The ``solve`` output document of one instantiation (module docstring).

    Args:
        result: the frame's instantiation (camera frame, mm).
        mesh_path: where its mesh was written (``mesh_path`` of the document; None: null).
    """
    return {
        "format_version": SOLVE_FORMAT_VERSION,
        "frame_id": "xray_source",
        "segments": [
            {
                "index": s.index,
                "R": s.R.tolist(),
                "t_mm": s.t.tolist(),
                "markers_mm": s.markers_mm.tolist(),
                "reprojection_rms_px": _finite_or_none(s.reprojection_rms_px),
                "status": s.status.value,
                "confidence": s.confidence,
                "n_markers": s.n_markers,
                "radial_scale": s.radial_scale,
            }
            for s in result.segments
        ],
        "markers": [
            {"segment": int(seg), "type": int(typ)} for seg, typ in result.classification.labels
        ],
        "mesh_path": mesh_path,
        "centerline_mm": result.shape.centerline_mm.tolist(),
        "targets": [
            {
                "name": tg.name,
                "kind": tg.kind,
                "center_mm": tg.center_mm.tolist(),
                "normal": tg.normal.tolist(),
                "path_mm": tg.path_mm.tolist(),
            }
            for tg in result.shape.targets
        ],
        "timings_ms": result.timings_ms,
    }


def _finite_or_none(x: float) -> float | None:
    """``x`` as a float, or None (JSON null) when it is NaN or infinite."""
    return float(x) if np.isfinite(x) else None


def write_solve_json(doc: dict[str, Any], path: str | Path) -> Path:
    """Write a :func:`solve_document` to ``path`` (one-space indent, final newline).

    The folder must exist. Returns the path written.
    """
    path = Path(path)
    path.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return path
