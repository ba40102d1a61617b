"""``launch.conditions``: IfCondition / UnlessCondition on a "true"/"false" expression."""

from __future__ import annotations

from typing import Any

from launch.utilities import normalize_to_list_of_substitutions, perform_substitutions


class InvalidConditionExpressionError(Exception):
    """The expression is not one of true / false / 1 / 0 (any case)."""


class Condition:
    """Base class: ``evaluate(context) -> bool``."""

    def evaluate(self, context: Any) -> bool:
        raise NotImplementedError


def _truth(context: Any, expression: list[Any]) -> bool:
    text = perform_substitutions(context, expression).strip().lower()
    if text in ("true", "1"):
        return True
    if text in ("false", "0"):
        return False
    raise InvalidConditionExpressionError(f"expected true/false/1/0, got {text!r}")


class IfCondition(Condition):
    """True when the expression is true/1."""

    def __init__(self, predicate_expression: Any) -> None:
        self.predicate_expression = normalize_to_list_of_substitutions(predicate_expression)

    def evaluate(self, context: Any) -> bool:
        return _truth(context, self.predicate_expression)


class UnlessCondition(IfCondition):
    """True when the expression is false/0."""

    def evaluate(self, context: Any) -> bool:
        return not _truth(context, self.predicate_expression)
