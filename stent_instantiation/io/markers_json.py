"""The marker input of ``stent-instantiation solve``: 2D marker centres as JSON.

The document (DESIGN.md, "Contracts") is ``{"markers": [{"u": px, "v": px, "segment":
int|null, "type": int|null}]}``: pixel centres (column, row; ``(0, 0)`` the centre of the
top-left pixel) with an optional (segment, marker type) each; null or absent labels are
classified automatically. ``score`` and ``area`` (what ``detect --json`` prints) are
accepted and ignored, so a detector's output can be solved as it is.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.io import fields
from stent_instantiation.io.json_file import read_json
from stent_instantiation.io.limits import LIMITS
from stent_instantiation.io.messages import quote, source_name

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
            an object, has an unknown key, ``u``/``v`` that are not finite numbers on an
            image within the image bound (``true`` and ``"123.5"`` are not numbers), a
            label that is not null or an int within ``markers.label``, only one of
            ``segment`` and ``type``, or ``score``/``area`` that are not numbers; more
            entries than ``markers.count`` (a LimitError too, checked first).
    """
    source = source_name(source)
    if not isinstance(doc, Mapping) or not isinstance(doc.get("markers"), list):
        raise MarkerInputError(f"{source}: expected an object with a 'markers' list")
    entries = doc["markers"]
    fields.count(entries, f"{source}: markers", MarkerInputError, LIMITS["markers.count"])
    uv, known = [], []
    for i, m in enumerate(entries):
        where = f"{source}: markers[{i}]"
        if not isinstance(m, Mapping):
            raise MarkerInputError(f"{where}: must be an object, got {quote(m)}")
        unknown_keys = set(m) - MARKER_KEYS
        if unknown_keys:
            raise MarkerInputError(
                f"{where}: unknown key {quote(sorted(map(str, unknown_keys))[0])}"
            )
        uv.append(_centre(m, where))
        known.append(_labels(m, where))
        _ignored(m, where)
    return np.array(uv, dtype=float).reshape(-1, 2), np.array(known, dtype=np.int64).reshape(-1, 2)


def _centre(m: Mapping, where: str) -> tuple[float, float]:
    """``(u, v)`` px of one marker entry: finite numbers within ``markers.uv_px``."""
    if not ("u" in m and "v" in m and fields.is_number(m["u"]) and fields.is_number(m["v"])):
        key = next((k for k in "uv" if k in m and not fields.is_number(m[k])), None)
        got = quote(m) if key is None else quote(m[key])
        at = where if key is None else f"{where}.{key}"
        raise MarkerInputError(f"{at}: 'u' and 'v' must be numbers (pixels), got {got}")
    bound = LIMITS["markers.uv_px"]
    u = fields.number(m["u"], f"{where}.u", MarkerInputError, bound)
    v = fields.number(m["v"], f"{where}.v", MarkerInputError, bound)
    return u, v


def _labels(m: Mapping, where: str) -> list[int]:
    """``[segment, type]`` of one marker entry, ``[-1, -1]`` when both are null or absent."""
    bound = LIMITS["markers.label"]
    labels = []
    for key in ("segment", "type"):
        value = m.get(key)
        if value is None:
            labels.append(-1)
        elif isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise MarkerInputError(
                f"{where}.{key}: must be null or an int >= 0, got {quote(value)}"
            )
        else:
            labels.append(fields.integer(value, f"{where}.{key}", MarkerInputError, bound))
    if (labels[0] < 0) != (labels[1] < 0):
        raise MarkerInputError(f"{where}: give both 'segment' and 'type', or neither")
    return labels


def _ignored(m: Mapping, where: str) -> None:
    """``score`` and ``area`` (a detector's output, not used): null or finite numbers."""
    for key in ("score", "area"):
        if m.get(key) is not None:
            fields.number(m[key], f"{where}.{key}", MarkerInputError, LIMITS["markers.score_area"])


def read_markers_file(path: str | Path, design: Design) -> tuple[np.ndarray, np.ndarray]:
    """Read a markers JSON file for ``design`` (:func:`parse_markers_json` of its content).

    The file is read with the bounded JSON loader
    (:func:`~stent_instantiation.io.json_file.read_json`: size, nesting, finite numbers,
    no duplicate keys). Every given (segment, type) is checked against the design.

    Args:
        path: the markers JSON file.
        design: the design the markers belong to (its segment and marker-type counts).

    Returns:
        ``(uv (N, 2) px, known (N, 2) int64)``, as :func:`parse_markers_json`.

    Raises:
        MarkerInputError: the file cannot be read, is not UTF-8 JSON, is over a limit,
            is malformed, or names a segment or type the design does not have.
    """
    doc = read_json(path, MarkerInputError, "markers JSON")
    uv, known = parse_markers_json(doc, str(path))
    n_seg, n_types = len(design.segments), len(design.markers)
    bad = (known[:, 0] >= n_seg) | (known[:, 1] >= n_types)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        labels = (int(known[i, 0]), int(known[i, 1]))
        raise MarkerInputError(
            f"{source_name(path)}: markers[{i}]: (segment, type) = {labels} outside "
            f"the design ({n_seg} segments, {n_types} types)"
        )
    return uv, known
