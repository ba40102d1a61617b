"""Shared checks of the input-limit tests: one-line messages that name the file."""

from __future__ import annotations

from collections.abc import Callable

import pytest


def _check_message(exc: BaseException, *parts: str) -> str:
    """``str(exc)``, asserted to be one short line containing every one of ``parts``."""
    message = str(exc)
    assert "\n" not in message and "\r" not in message, repr(message)
    assert len(message) < 600, f"{len(message)} characters: {message[:200]!r}"
    for part in parts:
        assert part in message, f"{part!r} not in {message!r}"
    return message


@pytest.fixture
def one_line() -> Callable[..., str]:
    """``one_line(exc, *parts)``: the message, checked to be one line naming ``parts``."""
    return _check_message
