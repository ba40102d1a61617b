"""The marker input of ``stent-instantiation solve``: 2D marker centres as JSON.

The document (DESIGN.md, "Contracts") is ``{"markers": [{"u": px, "v": px, "segment":
int|null, "type": int|null}]}``: pixel centres (column, row; ``(0, 0)`` the centre of the
top-left pixel) with an optional (segment, marker type) each; null or absent labels are
classified automatically. ``score`` and ``area`` (what ``detect --json`` prints) are
accepted and ignored, so a detector's output can be solved as it is.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from stent_instantiation.errors import StentInstantiationError

if TYPE_CHECKING:
    from stent_instantiation.geometry.design import Design

#: The keys a marker entry may have.
MARKER_KEYS = frozenset({"u", "v", "segment", "type", "score", "area"})


class MarkerInputError(StentInstantiationError):
    """The marker input of ``solve`` is malformed."""


def parse_markers_json(doc: Any, source: str = "<markers>") -> tuple[np.ndarray, np.ndarray]:
    """The marker centres and labels of a markers document (module docstring).

    Args:
        doc: the decoded JSON document.
        source: what to call the document in error messages (its file name).

    Returns:
        ``(uv (N, 2) float px, known (N, 2) int64 (segment, type))``; -1 in ``known``
        where a marker's labels are null or absent (classify automatically).

    Raises:
        MarkerInputError: not an object with a ``markers`` list, or an entry that is not
            an object, has an unknown key, non-numeric or non-finite ``u``/``v``, a label
            that is not null or an int >= 0, or only one of ``segment`` and ``type``.
    """
    if not isinstance(doc, Mapping) or not isinstance(doc.get("markers"), list):
        raise MarkerInputError(f"{source}: expected an object with a 'markers' list")
    uv, known = [], []
    for i, m in enumerate(doc["markers"]):
        where = f"{source}: markers[{i}]"
        if not isinstance(m, Mapping):
            raise MarkerInputError(f"{where}: must be an object, got {m!r}")
        unknown_keys = set(m) - MARKER_KEYS
        if unknown_keys:
            raise MarkerInputError(f"{where}: unknown key {sorted(unknown_keys)[0]!r}")
        uv.append(_centre(m, where))
        known.append(_labels(m, where))
    return np.array(uv, dtype=float).reshape(-1, 2), np.array(known, dtype=np.int64).reshape(-1, 2)


def _centre(m: Mapping, where: str) -> tuple[float, float]:
    """``(u, v)`` px of one marker entry, finite floats."""
    try:
        u, v = float(m["u"]), float(m["v"])
    except (KeyError, TypeError, ValueError):
        raise MarkerInputError(
            f"{where}: 'u' and 'v' must be numbers (pixels), got {m!r}"
        ) from None
    if not (np.isfinite(u) and np.isfinite(v)):
        raise MarkerInputError(f"{where}: u, v must be finite, got {u!r}, {v!r}")
    return u, v


def _labels(m: Mapping, where: str) -> list[int]:
    """``[segment, type]`` of one marker entry, ``[-1, -1]`` when both are null or absent."""
    labels = []
    for key in ("segment", "type"):
        value = m.get(key)
        if value is None:
            labels.append(-1)
        elif isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise MarkerInputError(f"{where}.{key}: must be null or an int >= 0, got {value!r}")
        else:
            labels.append(value)
    if (labels[0] < 0) != (labels[1] < 0):
        raise MarkerInputError(f"{where}: give both 'segment' and 'type', or neither")
    return labels


def read_markers_file(path: str | Path, design: Design) -> tuple[np.ndarray, np.ndarray]:
    """Read a markers JSON file for ``design`` (:func:`parse_markers_json` of its content).

    Every given (segment, type) is checked against the design.

    Args:
        path: the markers JSON file.
        design: the design the markers belong to (its segment and marker-type counts).

    Returns:
        ``(uv (N, 2) px, known (N, 2) int64)``, as :func:`parse_markers_json`.

    Raises:
        MarkerInputError: the file cannot be read, is not JSON, is malformed, or names a
            segment or type the design does not have.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise MarkerInputError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    except json.JSONDecodeError as exc:
        raise MarkerInputError(f"{path}: not valid JSON ({exc})") from exc
    uv, known = parse_markers_json(doc, str(path))
    n_seg, n_types = len(design.segments), len(design.markers)
    bad = (known[:, 0] >= n_seg) | (known[:, 1] >= n_types)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise MarkerInputError(
            f"{path}: markers[{i}]: (segment, type) = {tuple(known[i])} outside the "
            f"design ({n_seg} segments, {n_types} types)"
        )
    return uv, known
