"""Typed field readers: numbers, integers, counts, text and names; short quoted values."""

from __future__ import annotations

import numpy as np
import pytest

from stent_instantiation.errors import DesignError, LimitError
from stent_instantiation.io import fields
from stent_instantiation.io.limits import Bound
from stent_instantiation.io.messages import MAX_VALUE_CHARS, one_line, quote

MM = Bound(0, 50, "mm", "why", low_exclusive=True)


@pytest.mark.parametrize("value", [1, 2.5, np.float32(3.5), np.int64(7), 50])
def test_numbers_in_range(value: object) -> None:
    assert fields.number(value, "f.yaml: r", DesignError, MM) == float(value)


@pytest.mark.parametrize(
    ("value", "problem", "limit"),
    [
        (True, "must be a number, got True", False),
        (np.bool_(True), "must be a number", False),
        ("12", "must be a number, got '12'", False),
        (None, "must be a number, got None", False),
        (float("nan"), "must be finite, got nan", False),
        (-1.0, "must be > 0, got -1.0", False),
        (0, "must be > 0, got 0", False),
        (1e308, "must be within (0, 50] mm (why), got 1e+308", True),
        (10**30, "must be within (0, 50] mm (why), got 1e+30", True),
        (10**400, "must be within (0, 50] mm (why), got <an integer of about", True),
    ],
)
def test_number_refusals(value: object, problem: str, limit: bool) -> None:
    with pytest.raises(DesignError) as info:
        fields.number(value, "f.yaml: r", DesignError, MM)
    assert str(info.value).startswith(f"f.yaml: r: {problem}")
    assert isinstance(info.value, LimitError) == limit


def test_unbounded_number_overflow_is_not_finite() -> None:
    with pytest.raises(DesignError, match="must be finite"):
        fields.number(10**400, "f.yaml: x", DesignError)


@pytest.mark.parametrize("value", [2.0, True, "3", None])
def test_integers_are_ints(value: object) -> None:
    with pytest.raises(DesignError, match="must be an integer"):
        fields.integer(value, "f.yaml: n", DesignError, Bound(1, 10, "", "w"))


def test_integer_and_count_limits() -> None:
    assert fields.integer(np.int32(3), "f: n", DesignError, Bound(1, 10, "", "w")) == 3
    with pytest.raises(LimitError, match=r"f: n: must be within \[1, 10\] \(w\), got 11"):
        fields.integer(11, "f: n", DesignError, Bound(1, 10, "", "w"))
    assert fields.count([0] * 10, "f: l", DesignError, Bound(None, 10, "", "w")) == 10
    with pytest.raises(LimitError, match=r"f: l: 11 entries, more than the limit of 10 \(w\)"):
        fields.count([0] * 11, "f: l", DesignError, Bound(None, 10, "", "w"))


@pytest.mark.parametrize("name", ["renal_left", "SMA", "a", "f1", "a_b_c_", "x" * 63])
def test_valid_names(name: str) -> None:
    assert fields.name(name, "f: name", DesignError) == name


@pytest.mark.parametrize(
    "name",
    ["../../x", "renal/left", "renal left", "a\nb", "1st", "_x", "a__b", "ré", "a.ply", "", " "],
)
def test_names_are_topic_and_file_safe(name: str) -> None:
    with pytest.raises(DesignError) as info:
        fields.name(name, "f: name", DesignError)
    assert "\n" not in str(info.value) and str(info.value).startswith("f: name: must be")


def test_overlong_name_and_text_are_limit_errors() -> None:
    with pytest.raises(LimitError, match="64 characters, longer than the limit of 63"):
        fields.name("x" * 64, "f: name", DesignError)
    with pytest.raises(LimitError, match="longer than the limit of 5"):
        fields.text("abcdef", "f: d", DesignError, 5)
    with pytest.raises(DesignError, match="must be a string, got 5"):
        fields.text(5, "f: d", DesignError, 5)


def test_quote_is_short_and_one_line() -> None:
    nested: list = []
    for _ in range(1000):
        nested = [nested, nested]  # 2**1000 leaves if walked
    for value in (nested, "x" * 10**6, list(range(10**6)), {"a\nb": "\x00"}, 10**5000):
        text = quote(value)
        assert len(text) <= MAX_VALUE_CHARS and text.isprintable(), text
    assert quote("renal/left") == "'renal/left'"
    assert one_line("a\nb\tc", 10) == "a\\nb\\tc"
    assert one_line("x" * 20, 10) == "xxxxxxx..."
