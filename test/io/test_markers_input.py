"""The markers JSON of ``solve``: typed fields, bounds, counts, labels against the design."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from stent_instantiation.errors import LimitError
from stent_instantiation.io.limits import LIMITS
from stent_instantiation.io.markers_json import (
    MarkerInputError,
    parse_markers_json,
    read_markers_file,
)

MAX_MARKERS = int(LIMITS["markers.count"].high)


def _doc(**entry: object) -> dict:
    return {"markers": [{"u": 10.0, "v": 20.0, **entry}]}


def test_valid_document() -> None:
    doc = {
        "markers": [
            {"u": 1, "v": 2.5, "segment": 0, "type": 4, "score": 0.9, "area": 12},
            {"u": 8191.5, "v": -0.5, "segment": None, "type": None},
            {"u": 3.0, "v": 4.0},
        ],
        "detector": "classical",
    }
    uv, known = parse_markers_json(doc, "m.json")
    np.testing.assert_array_equal(uv, [[1, 2.5], [8191.5, -0.5], [3, 4]])
    np.testing.assert_array_equal(known, [[0, 4], [-1, -1], [-1, -1]])


@pytest.mark.parametrize(
    ("entry", "parts", "limit"),
    [
        ({"u": True}, ["markers[0].u", "must be numbers (pixels)", "True"], False),
        ({"v": "123.5"}, ["markers[0].v", "must be numbers (pixels)", "'123.5'"], False),
        ({"u": None}, ["markers[0].u", "must be numbers", "None"], False),
        ({"u": [1.0]}, ["markers[0].u", "must be numbers", "[1.0]"], False),
        ({"u": float("inf")}, ["markers[0].u", "must be finite", "inf"], False),
        ({"u": 1e30}, ["markers[0].u", "[-0.5, 8191.5] px", "1e+30"], True),
        ({"v": -3.0}, ["markers[0].v", "[-0.5, 8191.5] px", "-3.0"], True),
        ({"u": 10**400}, ["markers[0].u", "[-0.5, 8191.5] px", "digits"], True),
        ({"segment": 2**63, "type": 0}, ["markers[0].segment", "[0, 63]", str(2**63)], True),
        ({"segment": 0, "type": 10**30}, ["markers[0].type", "[0, 63]", str(10**30)], True),
        ({"segment": True, "type": 0}, ["markers[0].segment", "must be null or an int"], False),
        ({"segment": 1.0, "type": 0}, ["markers[0].segment", "must be null or an int"], False),
        ({"segment": "1", "type": 0}, ["markers[0].segment", "must be null or an int"], False),
        ({"score": True}, ["markers[0].score", "must be a number", "True"], False),
        ({"area": "big"}, ["markers[0].area", "must be a number"], False),
        ({"area": 1e12}, ["markers[0].area", "must be within"], True),
        ({"colour\n": 1}, ["markers[0]", "unknown key 'colour\\n'"], False),
    ],
)
def test_bad_fields_are_refused_with_field_and_value(
    entry: dict, parts: list[str], limit: bool, one_line
) -> None:
    with pytest.raises(MarkerInputError) as info:
        parse_markers_json(_doc(**entry), "m.json")
    assert isinstance(info.value, LimitError) == limit
    one_line(info.value, "m.json: ", *parts)


def test_count_is_checked_before_the_entries(one_line) -> None:
    # The entries are not even objects: the count is refused first.
    with pytest.raises(MarkerInputError) as info:
        parse_markers_json({"markers": [None] * (MAX_MARKERS + 1)}, "m.json")
    assert isinstance(info.value, LimitError)
    one_line(info.value, "m.json: markers: 4097 entries", "limit of 4096")
    uv, _ = parse_markers_json({"markers": [{"u": 1, "v": 1}] * MAX_MARKERS}, "m.json")
    assert len(uv) == MAX_MARKERS


def test_a_huge_entry_is_quoted_short(one_line) -> None:
    with pytest.raises(MarkerInputError) as info:
        parse_markers_json({"markers": [list(range(10**6))]}, "m.json")
    message = one_line(info.value, "m.json: markers[0]: must be an object")
    assert len(message) < 150


def test_read_markers_file(tmp_path: Path, design, one_line) -> None:
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"markers": [{"u": 1, "v": 2, "segment": 4, "type": 4}]}))
    uv, known = read_markers_file(path, design)
    assert uv.tolist() == [[1.0, 2.0]] and known.tolist() == [[4, 4]]
    path.write_text(json.dumps({"markers": [{"u": 1, "v": 2, "segment": 5, "type": 0}]}))
    with pytest.raises(MarkerInputError) as info:
        read_markers_file(path, design)
    one_line(info.value, str(path), "markers[0]: (segment, type) = (5, 0) outside the design")
    path.write_text('{"markers": [{"u": 1e400, "v": 2}]}')
    with pytest.raises(LimitError) as info:
        read_markers_file(path, design)
    one_line(info.value, str(path), "1e400")
    path.write_text('{"markers": [{"u": 1, "v": 2, "u": 3}]}')
    with pytest.raises(MarkerInputError, match="duplicate key 'u'"):
        read_markers_file(path, design)
    path.write_text("[" * 100_000)
    with pytest.raises(LimitError, match="nested 100000 levels deep"):
        read_markers_file(path, design)
