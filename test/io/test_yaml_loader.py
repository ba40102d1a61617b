"""The bounded YAML loader: aliases, depth, duplicate keys, size, UTF-8, one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stent_instantiation.errors import CArmError, DesignError, LimitError, StentInstantiationError
from stent_instantiation.io.limits import LIMITS
from stent_instantiation.io.resources import shipped_carms, shipped_designs
from stent_instantiation.io.yaml_file import loads_yaml, read_yaml

MAX_NODES = int(LIMITS["yaml.nodes"].high)
MAX_DEPTH = int(LIMITS["yaml.depth"].high)


def _load(text: str) -> object:
    return loads_yaml(text, "x.yaml", DesignError)


def test_shipped_files_load_as_with_safe_load() -> None:
    for path in [*shipped_designs(), *shipped_carms()]:
        assert read_yaml(path, DesignError, "design") == yaml.safe_load(path.read_text())


def test_alias_bomb_is_refused_before_expansion(one_line) -> None:
    # 9 levels of 9 aliases each: 387 million nodes if expanded.
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 9)]
    with pytest.raises(DesignError) as info:
        _load("\n".join(lines) + "\nname: *a8\n")
    assert isinstance(info.value, LimitError)
    one_line(info.value, "x.yaml: line ", f"limit of {MAX_NODES} nodes", "aliases expanded")


def test_aliases_within_the_limit_are_kept() -> None:
    doc = _load("base: &b {r: 1.0, h: 2}\nsegments: [*b, *b, *b]\n")
    assert doc["segments"] == [{"r": 1.0, "h": 2}] * 3


def test_node_count_limit_is_the_expanded_count() -> None:
    n = MAX_NODES // 2  # each alias below stands for two nodes ([x])
    assert _load("a: &a [x]\nb: [" + ", ".join(["*a"] * (n - 4)) + "]\n")
    with pytest.raises(LimitError, match="nodes"):
        _load("a: &a [x]\nb: [" + ", ".join(["*a"] * (n + 4)) + "]\n")


@pytest.mark.parametrize(
    "text",
    [
        "[" * 100_000 + "]" * 100_000,
        "{a: " * 50_000 + "1" + "}" * 50_000,
        "- " * 100_000 + "x\n",
        "".join("  " * i + f"k{i}:\n" for i in range(2000)) + "  " * 2000 + "x\n",
    ],
    ids=["flow-sequence", "flow-mapping", "block-sequence", "block-mapping"],
)
def test_deep_nesting_is_a_clean_limit_error(text: str, one_line) -> None:
    with pytest.raises(DesignError) as info:
        _load(text)
    assert isinstance(info.value, LimitError)
    one_line(info.value, "x.yaml", f"nested deeper than the limit of {MAX_DEPTH} levels")


def test_nesting_up_to_the_limit_loads() -> None:
    assert _load("[" * MAX_DEPTH + "]" * MAX_DEPTH) is not None
    with pytest.raises(LimitError):
        _load("[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1))


def test_duplicate_keys_are_refused_with_both_lines(one_line) -> None:
    with pytest.raises(DesignError) as info:
        _load("name: a\nsegments: []\nname: b\n")
    one_line(info.value, "x.yaml: line 3: duplicate key 'name' (first given on line 1)")
    with pytest.raises(DesignError, match="duplicate key 'h'"):
        _load("segments:\n  - {h: 1, r: 2, h: 3}\n")
    with pytest.raises(DesignError, match="duplicate key 1"):
        _load("1: a\n1.0: b\n")  # equal keys of different spelling


def test_merge_keys_may_be_overridden() -> None:
    assert _load("d: &d {a: 1, b: 2}\ne: {<<: *d, b: 3}\n")["e"] == {"a": 1, "b": 3}


def test_overlong_integer_literal_is_a_limit_error(one_line) -> None:
    assert _load("n: " + "9" * 100)["n"] == int("9" * 100)
    with pytest.raises(LimitError) as info:
        _load("n: " + "9" * 5000)
    one_line(info.value, "x.yaml: line 1", "limit of 100 digits")


@pytest.mark.parametrize(
    ("text", "part"),
    [
        ("name: [unclosed", "not valid YAML: line 2, column 1: did not find expected"),
        ("d: 2001-13-45", "not valid YAML: month must be in 1..12"),
        ("a: !!python/object:os.system x", "could not determine a constructor"),
        ("a: *nowhere", "found undefined alias"),
        ("- a\n---\n- b\n", "expected a single document"),
        ("a: \x00", "unacceptable character #x0000"),
        ("? [1]\n: 2", "found unhashable key"),
        ("a: !!binary 'x'", "failed to decode base64"),
    ],
)
def test_invalid_yaml_gives_one_line(text: str, part: str, one_line) -> None:
    with pytest.raises(DesignError) as info:
        _load(text)
    one_line(info.value, "x.yaml: ", part)


def test_file_size_is_bounded_before_reading(tmp_path: Path, one_line) -> None:
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * int(LIMITS["yaml.file_bytes"].high) + "\nname: a\n")
    with pytest.raises(CArmError) as info:
        read_yaml(big, CArmError, "C-arm")
    assert isinstance(info.value, LimitError)
    one_line(info.value, str(big), "larger than the limit of 1048576 bytes")


def test_a_device_is_read_only_up_to_the_limit(one_line) -> None:
    with pytest.raises(DesignError) as info:
        read_yaml("/dev/zero", DesignError, "design")
    one_line(info.value, "/dev/zero", "larger than the limit")


def test_non_utf8_and_unreadable_files(tmp_path: Path, one_line) -> None:
    garbage = tmp_path / "garbage.yaml"
    garbage.write_bytes(b"name: \xff\xfe\x00binary")
    with pytest.raises(DesignError) as info:
        read_yaml(garbage, DesignError, "design")
    one_line(info.value, str(garbage), "not UTF-8 text (byte 0xff at offset 6)")
    with pytest.raises(DesignError) as info:
        read_yaml(tmp_path, DesignError, "design")
    one_line(info.value, str(tmp_path), "cannot read design file")
    bom = tmp_path / "bom.yaml"
    bom.write_bytes(b"\xef\xbb\xbfname: a\n")
    assert read_yaml(bom, DesignError, "design") == {"name": "a"}


def test_control_characters_in_a_file_name_stay_on_one_line(tmp_path: Path, one_line) -> None:
    odd = tmp_path / "a\nb.yaml"
    with pytest.raises(DesignError) as info:
        read_yaml(odd, DesignError, "design")
    one_line(info.value, "a\\nb.yaml", "cannot read")


# ----------------------------------------------------------------------------- property

SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5)
    ),
    max_leaves=40,
)


@settings(max_examples=150, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(VALUES)
def test_any_dumped_value_loads_back(value: object) -> None:
    text = yaml.safe_dump(value)
    assert loads_yaml(text, "p.yaml", DesignError) == yaml.safe_load(text)


@settings(max_examples=300, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.text(
        alphabet=st.sampled_from(list("[]{}:,-&*!?|>'\"#%@`\n\t x1.\\~") + ["\x00"]), max_size=80
    )
)
def test_arbitrary_text_loads_or_raises_only_our_errors(text: str) -> None:
    try:
        loads_yaml(text, "p.yaml", DesignError)
    except StentInstantiationError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("p.yaml: ")
