"""``launch.LaunchDescription``: the entities of a launch file."""

from __future__ import annotations

from typing import Any


class LaunchDescription:
    """A list of entities, visited in order."""

    def __init__(self, initial_entities: Any = None, **kwargs: Any) -> None:
        self.entities = list(initial_entities or [])

    def add_action(self, action: Any) -> None:
        self.entities.append(action)

    def visit(self, context: Any) -> list[Any]:
        return list(self.entities)

    def get_launch_arguments(self) -> list[Any]:
        """Every DeclareLaunchArgument, in groups too (not inside includes or functions)."""
        from launch.actions import DeclareLaunchArgument, GroupAction

        found: list[Any] = []
        todo = list(self.entities)
        while todo:
            entity = todo.pop(0)
            if isinstance(entity, DeclareLaunchArgument):
                found.append(entity)
            elif isinstance(entity, GroupAction):
                todo[:0] = entity.actions
            elif isinstance(entity, LaunchDescription):
                todo[:0] = entity.entities
        return found
