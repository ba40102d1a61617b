"""``launch.substitutions`` used by the launch files."""

from __future__ import annotations

import os
from typing import Any

from launch.substitution import Substitution
from launch.utilities import normalize_to_list_of_substitutions, perform_substitutions


class SubstitutionFailure(Exception):  # noqa: N818 (the real launch's name)
    """A substitution could not be performed."""


class TextSubstitution(Substitution):
    """Literal text."""

    def __init__(self, *, text: str) -> None:
        self.text = text

    def perform(self, context: Any) -> str:
        return self.text


class LaunchConfiguration(Substitution):
    """The value of a launch configuration (a declared or included argument)."""

    def __init__(self, variable_name: Any, *, default: Any = None) -> None:
        self.variable_name = normalize_to_list_of_substitutions(variable_name)
        self.default = None if default is None else normalize_to_list_of_substitutions(default)

    def perform(self, context: Any) -> str:
        name = perform_substitutions(context, self.variable_name)
        if name in context.launch_configurations:
            return context.launch_configurations[name]
        if self.default is not None:
            return perform_substitutions(context, self.default)
        raise SubstitutionFailure(f"launch configuration '{name}' does not exist")


class EnvironmentVariable(Substitution):
    """The value of an environment variable of the launch, or ``default_value``."""

    def __init__(self, name: Any, *, default_value: Any = "") -> None:
        self.name = normalize_to_list_of_substitutions(name)
        self.default_value = normalize_to_list_of_substitutions(default_value)

    def perform(self, context: Any) -> str:
        name = perform_substitutions(context, self.name)
        if name in context.environment:
            return context.environment[name]
        return perform_substitutions(context, self.default_value)


class PathJoinSubstitution(Substitution):
    """``os.path.join`` of the performed parts."""

    def __init__(self, substitutions: Any) -> None:
        self.substitutions = [normalize_to_list_of_substitutions(s) for s in substitutions]

    def perform(self, context: Any) -> str:
        return os.path.join(*(perform_substitutions(context, s) for s in self.substitutions))
