"""``launch.Substitution``: a value performed in a launch context."""

from __future__ import annotations

from typing import Any


class Substitution:
    """Base class: ``perform(context)`` returns the text."""

    def perform(self, context: Any) -> str:
        raise NotImplementedError
