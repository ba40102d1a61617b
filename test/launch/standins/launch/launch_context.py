"""``launch.LaunchContext`` and the record of a process the stand-in did not start."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any


@dataclass
class ProcessRecord:
    """One process the launch would start (stand-in only; the real one starts it).

    ``cmd`` is the performed command line. For a ``launch_ros`` Node, ``package``,
    ``executable``, ``node_name`` (None: the code's own), ``namespace`` ("" = root),
    ``parameters`` (file paths), ``remappings`` and ``ros_arguments`` as the Node action
    expanded them; for a plain ExecuteProcess they stay empty.
    """

    cmd: list[str]
    env: dict[str, str]
    name: str | None = None
    package: str | None = None
    executable: str | None = None
    node_name: str | None = None
    namespace: str = ""
    parameters: list[str] = field(default_factory=list)
    remappings: list[tuple[str, str]] = field(default_factory=list)
    ros_arguments: list[str] = field(default_factory=list)
    arguments: list[str] = field(default_factory=list)


class LaunchContext:
    """Launch configurations and environment, with the stacks scoped groups push and pop."""

    def __init__(self, environment: dict[str, str] | None = None) -> None:
        self._launch_configurations: dict[str, str] = {}
        self._environment = dict(os.environ if environment is None else environment)
        self._configuration_stack: list[dict[str, str]] = []
        self._environment_stack: list[dict[str, str]] = []
        #: Every process "started", in launch order (stand-in only).
        self.processes: list[ProcessRecord] = []
        #: Every LogInfo message, in order (stand-in only).
        self.log: list[str] = []

    @property
    def launch_configurations(self) -> dict[str, str]:
        return self._launch_configurations

    @property
    def environment(self) -> dict[str, str]:
        return self._environment

    def perform_substitution(self, substitution: Any) -> str:
        return substitution.perform(self)

    def _push_launch_configurations(self) -> None:
        self._configuration_stack.append(dict(self._launch_configurations))

    def _pop_launch_configurations(self) -> None:
        self._launch_configurations = self._configuration_stack.pop()

    def _push_environment(self) -> None:
        self._environment_stack.append(dict(self._environment))

    def _pop_environment(self) -> None:
        self._environment = self._environment_stack.pop()
