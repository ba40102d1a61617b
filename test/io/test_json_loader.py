"""The bounded JSON loader: depth, non-finite numbers, huge integers, duplicates, size."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stent_instantiation.errors import LimitError, StentInstantiationError
from stent_instantiation.io.json_file import loads_json, nesting_depth, read_json
from stent_instantiation.io.limits import LIMITS
from stent_instantiation.io.markers_json import MarkerInputError

MAX_DEPTH = int(LIMITS["json.depth"].high)


def _load(text: str) -> object:
    return loads_json(text, "m.json", MarkerInputError)


def test_valid_documents_load_as_with_json_loads() -> None:
    text = '{"markers": [{"u": 1.5, "v": -0.5, "segment": null, "s": "[{\\"]"}], "n": 3}'
    assert _load(text) == json.loads(text)


@pytest.mark.parametrize("depth", [MAX_DEPTH + 1, 1000, 100_000])
def test_deep_nesting_is_refused_without_recursion(depth: int, one_line) -> None:
    for text in ("[" * depth + "]" * depth, '{"a":' * depth + "1" + "}" * depth):
        with pytest.raises(MarkerInputError) as info:
            _load(text)
        assert isinstance(info.value, LimitError)
        one_line(info.value, "m.json: nested", f"deeper than the limit of {MAX_DEPTH}")


def test_nesting_up_to_the_limit_loads() -> None:
    assert _load("[" * MAX_DEPTH + "]" * MAX_DEPTH) is not None


def test_brackets_in_strings_do_not_count() -> None:
    assert _load(json.dumps({"s": "[" * 10_000, "t": '\\"[[[', "u": "]]]"})) is not None
    assert nesting_depth('["\\\\", ["[\\"]"]]') == 2


@pytest.mark.parametrize(
    ("text", "part", "limit"),
    [
        ('{"u": NaN}', "NaN is not a JSON number", False),
        ('{"u": Infinity}', "Infinity is not a JSON number", False),
        ('{"u": -Infinity}', "-Infinity is not a JSON number", False),
        ('{"u": 1e400}', "number '1e400' is out of the float range", True),
        ('{"u": -1e400}', "number '-1e400' is out of the float range", True),
        ('{"u": 1' + "0" * 200 + "}", "integer literal of 201 digits", True),
        ('{"u": 1, "u": 2}', "duplicate key 'u'", False),
        ('{"u": ', "not valid JSON (Expecting value at line 1, column 7)", False),
        ("", "not valid JSON", False),
        ("[1] [2]", "not valid JSON (Extra data", False),
    ],
)
def test_refusals_are_one_line(text: str, part: str, limit: bool, one_line) -> None:
    with pytest.raises(MarkerInputError) as info:
        _load(text)
    assert isinstance(info.value, LimitError) == limit
    one_line(info.value, "m.json: ", part)


def test_big_integers_are_left_to_the_field_readers() -> None:
    # 2**63 and 10**30 are exact Python ints here; the markers reader names the field.
    assert _load(f'{{"s": {2**63}, "t": {10**30}}}') == {"s": 2**63, "t": 10**30}


def test_file_size_utf8_and_unreadable(tmp_path: Path, one_line) -> None:
    big = tmp_path / "big.json"
    big.write_text("[" + "0," * int(LIMITS["json.file_bytes"].high // 2) + "0]")
    with pytest.raises(MarkerInputError) as info:
        read_json(big, MarkerInputError, "markers JSON")
    assert isinstance(info.value, LimitError)
    one_line(info.value, str(big), "larger than the limit")
    small = tmp_path / "small.json"
    small.write_text('{"markers": []}')
    with pytest.raises(LimitError):
        read_json(small, MarkerInputError, "markers JSON", max_bytes=8)
    garbage = tmp_path / "garbage.json"
    garbage.write_bytes(b'{"u": "\x80\x81"}')
    with pytest.raises(MarkerInputError) as info:
        read_json(garbage, MarkerInputError, "markers JSON")
    one_line(info.value, str(garbage), "not UTF-8 text (byte 0x80 at offset 7)")
    with pytest.raises(MarkerInputError) as info:
        read_json(tmp_path / "absent.json", MarkerInputError, "markers JSON")
    one_line(info.value, "absent.json: cannot read markers JSON file")


# ----------------------------------------------------------------------------- property

JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=12),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=30,
)


def _depth(x: object) -> int:
    if isinstance(x, list):
        return 1 + max((_depth(v) for v in x), default=0)
    if isinstance(x, dict):
        return 1 + max((_depth(v) for v in x.values()), default=0)
    return 0


@settings(max_examples=200, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(JSON_VALUES)
def test_nesting_depth_matches_the_document(value: object) -> None:
    assert nesting_depth(json.dumps(value)) == _depth(value)


@settings(max_examples=200, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(JSON_VALUES)
def test_any_json_value_loads_back(value: object) -> None:
    assert _load(json.dumps(value)) == value


@settings(max_examples=300, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(alphabet=st.sampled_from(list('[]{}:,"\\-+.eE0123456789 ntrufalsNIy')), max_size=60))
def test_arbitrary_text_loads_or_raises_only_our_errors(text: str) -> None:
    try:
        _load(text)
    except StentInstantiationError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("m.json: ")
