"""Fixtures shared by the whole suite: the shipped default C-arm and the fenestrated design.

Module-scoped, as each test module had them before: a test that changes a loaded object
cannot leak into another module.
"""

from __future__ import annotations

import pytest

from stent_instantiation.geometry.carm import CArm, load_carm
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design


@pytest.fixture(scope="module")
def carm() -> CArm:
    """The shipped default C-arm (``flat_panel_512``: 512 x 512 flat panel)."""
    return load_carm(resolve_carm(DEFAULT_CARM))


@pytest.fixture(scope="module")
def design() -> Design:
    """The shipped fenestrated design."""
    return load_design(resolve_design("fenestrated"))
