"""``launch.Action``: an entity that runs when visited, unless its condition says not."""

from __future__ import annotations

from typing import Any


class Action:
    """Base class of every action; ``condition=`` as in the real one."""

    def __init__(self, *, condition: Any = None) -> None:
        self.condition = condition

    def visit(self, context: Any) -> list[Any] | None:
        """Run the action if its condition holds; returns the entities to visit next."""
        if self.condition is not None and not self.condition.evaluate(context):
            return None
        return self.execute(context)

    def execute(self, context: Any) -> list[Any] | None:
        """What the action does (subclasses)."""
        return None
