"""``launch.LaunchService`` that records the processes instead of starting them."""

from __future__ import annotations

from typing import Any

from launch.launch_context import LaunchContext, ProcessRecord


class LaunchService:
    """``include_launch_description`` then ``run``; ``processes`` holds what it started.

    Unlike the real service, an error in a launch file is raised, not logged, and
    ``run`` returns at once (nothing runs).
    """

    def __init__(self, *, argv: Any = None, environment: dict[str, str] | None = None) -> None:
        self._descriptions: list[Any] = []
        self._environment = environment
        self.context: LaunchContext | None = None

    def include_launch_description(self, launch_description: Any) -> None:
        self._descriptions.append(launch_description)

    def run(self, *, shutdown_when_idle: bool = True) -> int:
        self.context = LaunchContext(self._environment)
        todo: list[Any] = list(self._descriptions)
        while todo:
            entity = todo.pop(0)
            children = entity.visit(self.context)
            todo[:0] = children or []
        return 0

    @property
    def processes(self) -> list[ProcessRecord]:
        assert self.context is not None, "run() first"
        return self.context.processes
