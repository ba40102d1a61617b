"""The one table of input limits: its bounds, its error types, and the docs that list it."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from stent_instantiation.errors import (
    CArmError,
    DesignError,
    DetectionError,
    LimitError,
    StentInstantiationError,
)
from stent_instantiation.io.limits import LIMITS, Bound, limit_error, limits_markdown
from stent_instantiation.io.markers_json import MarkerInputError

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs" / "design-format.md"


def test_docs_list_every_limit_with_its_value() -> None:
    """docs/design-format.md carries the table generated from LIMITS, row for row."""
    text = DOCS.read_text(encoding="utf-8")
    section = text.split("## Limits", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("|")]
    assert rows == limits_markdown().splitlines()
    assert len(rows) == len(LIMITS) + 2


def test_every_limit_is_used_by_the_package() -> None:
    """No row of the table is dead: each key is read somewhere in the package source."""
    source = "\n".join(
        p.read_text(encoding="utf-8")
        for p in (ROOT / "stent_instantiation").rglob("*.py")
        if p.name != "limits.py"
    )
    used = set(re.findall(r'"((?:yaml|json|text|image|design|carm|markers)\.[a-z_]+)"', source))
    used |= {f"design.{k}" for k in ("sine_cycles", "vertices")}  # read as f"design.{key}"
    assert set(LIMITS) - used == set()


@pytest.mark.parametrize(
    ("bound", "value", "problem"),
    [
        (Bound(0, 5, "mm", "w", low_exclusive=True), 0.0, "must be > 0"),
        (Bound(0, 5, "mm", "w", low_exclusive=True), -1.0, "must be > 0"),
        (Bound(0, 5, "mm", "w"), -1.0, "must be >= 0"),
        (Bound(100, 5000, "mm", "w"), 0.0, "must be > 0"),
        (Bound(100, 5000, "mm", "w"), 50.0, "must be within [100, 5000] mm (w)"),
        (Bound(0, 5, "mm", "w", low_exclusive=True), 1e308, "must be within (0, 5] mm (w)"),
        (Bound(-360, 360, "deg", "w"), -1e30, "must be within [-360, 360] deg (w)"),
        (Bound(None, 32, "", "w"), 33, "must be within <= 32 (w)"),
        (Bound(0, 63, "", "w"), 2**63, "must be within [0, 63] (w)"),
        (Bound(0, 63, "", "w"), 10**400, "must be within [0, 63] (w)"),
        (Bound(0, 5, "mm", "w"), math.inf, "must be finite"),
        (Bound(0, 5, "mm", "w"), math.nan, "must be finite"),
    ],
)
def test_bound_problems(bound: Bound, value: float, problem: str) -> None:
    assert bound.problem(value) == problem


@pytest.mark.parametrize("value", [1e-9, 2.5, 5.0])
def test_bound_accepts_values_inside(value: float) -> None:
    assert Bound(0, 5, "mm", "w", low_exclusive=True).problem(value) is None


@pytest.mark.parametrize(
    "kind", [DesignError, CArmError, DetectionError, MarkerInputError, StentInstantiationError]
)
def test_limit_errors_are_both_kinds(kind: type[StentInstantiationError]) -> None:
    cls = limit_error(kind)
    assert issubclass(cls, kind) and issubclass(cls, LimitError)
    assert issubclass(cls, ValueError)
    assert limit_error(kind) is cls  # made once
    assert limit_error(cls) is cls


def test_every_bound_is_well_formed() -> None:
    for key, bound in LIMITS.items():
        assert bound.why and "\n" not in bound.why, key
        assert bound.high is not None, key
        if bound.low is not None:
            assert bound.low < bound.high, key
