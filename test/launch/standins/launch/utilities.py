"""``launch.utilities``: the two helpers every action uses."""

from __future__ import annotations

from typing import Any

from launch.substitution import Substitution


def normalize_to_list_of_substitutions(subs: Any) -> list[Any]:
    """A str, a Substitution, or an iterable of them -> a list (concatenated when performed)."""
    if isinstance(subs, (str, Substitution)):
        return [subs]
    items = list(subs)
    for item in items:
        if not isinstance(item, (str, Substitution)):
            raise TypeError(f"not a substitution: {item!r} ({type(item).__name__})")
    return items


def perform_substitutions(context: Any, subs: Any) -> str:
    """Perform ``subs`` (any of the forms above) and concatenate the results."""
    return "".join(
        s if isinstance(s, str) else s.perform(context)
        for s in normalize_to_list_of_substitutions(subs)
    )
