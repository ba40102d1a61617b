"""``launch.actions`` used by the launch files, recording processes instead of starting them."""

from __future__ import annotations

from typing import Any

from launch.action import Action
from launch.launch_context import ProcessRecord
from launch.utilities import normalize_to_list_of_substitutions, perform_substitutions

#: Keyword arguments of the real ExecuteProcess (Jazzy) besides ``cmd``; others are errors.
EXECUTE_PROCESS_KWARGS = frozenset(
    {
        "prefix",
        "name",
        "cwd",
        "env",
        "additional_env",
        "shell",
        "sigterm_timeout",
        "sigkill_timeout",
        "emulate_tty",
        "output",
        "output_format",
        "cached_output",
        "log_cmd",
        "on_exit",
        "respawn",
        "respawn_delay",
        "respawn_max_retries",
        "condition",
    }
)


class DeclareLaunchArgument(Action):
    """A launch argument: its value, or its default, becomes a launch configuration."""

    def __init__(
        self,
        name: str,
        *,
        default_value: Any = None,
        description: str | None = None,
        choices: list[str] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.name = name
        self.default_value = (
            None if default_value is None else normalize_to_list_of_substitutions(default_value)
        )
        self.description = "no description given" if description is None else description
        self.choices = choices

    def execute(self, context: Any) -> None:
        if self.name not in context.launch_configurations:
            if self.default_value is None:
                raise RuntimeError(f"required launch argument '{self.name}' was not provided")
            value = perform_substitutions(context, self.default_value)
            context.launch_configurations[self.name] = value
        value = context.launch_configurations[self.name]
        if self.choices is not None and value not in self.choices:
            raise RuntimeError(f"argument '{self.name}': {value!r} not in {self.choices}")


class SetLaunchConfiguration(Action):
    """Set a launch configuration in the current scope."""

    def __init__(self, name: Any, value: Any, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.name = normalize_to_list_of_substitutions(name)
        self.value = normalize_to_list_of_substitutions(value)

    def execute(self, context: Any) -> None:
        name = perform_substitutions(context, self.name)
        context.launch_configurations[name] = perform_substitutions(context, self.value)


class SetEnvironmentVariable(Action):
    """Set an environment variable for the processes launched after it (in its scope)."""

    def __init__(self, name: Any, value: Any, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.name = normalize_to_list_of_substitutions(name)
        self.value = normalize_to_list_of_substitutions(value)

    def execute(self, context: Any) -> None:
        name = perform_substitutions(context, self.name)
        context.environment[name] = perform_substitutions(context, self.value)


class LogInfo(Action):
    """Log ``msg`` at info level (stand-in: appended to the context's ``log``)."""

    def __init__(self, *, msg: Any, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.msg = normalize_to_list_of_substitutions(msg)

    def execute(self, context: Any) -> None:
        context.log.append(perform_substitutions(context, self.msg))


class PushLaunchConfigurations(Action):
    def execute(self, context: Any) -> None:
        context._push_launch_configurations()


class PopLaunchConfigurations(Action):
    def execute(self, context: Any) -> None:
        context._pop_launch_configurations()


class PushEnvironment(Action):
    def execute(self, context: Any) -> None:
        context._push_environment()


class PopEnvironment(Action):
    def execute(self, context: Any) -> None:
        context._pop_environment()


class GroupAction(Action):
    """Actions visited together; ``scoped`` (default) keeps their configurations and
    environment (and the ROS namespace pushed inside) from leaking out."""

    def __init__(
        self,
        actions: Any,
        *,
        scoped: bool = True,
        forwarding: bool = True,
        launch_configurations: dict[Any, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        if not forwarding or launch_configurations:
            raise NotImplementedError("stand-in: forwarding=False / launch_configurations")
        self.actions = list(actions)
        self.scoped = scoped

    def execute(self, context: Any) -> list[Any]:
        if not self.scoped:
            return list(self.actions)
        return [
            PushLaunchConfigurations(),
            PushEnvironment(),
            *self.actions,
            PopEnvironment(),
            PopLaunchConfigurations(),
        ]


class OpaqueFunction(Action):
    """Call ``function(context, *args, **kwargs)``; the actions it returns are visited."""

    def __init__(
        self,
        *,
        function: Any,
        args: list[Any] | None = None,
        kwargs: dict[str, Any] | None = None,
        **action_kwargs: Any,
    ) -> None:
        super().__init__(**action_kwargs)
        self.function = function
        self.args = list(args or [])
        self.kwargs = dict(kwargs or {})

    def execute(self, context: Any) -> list[Any] | None:
        return self.function(context, *self.args, **self.kwargs)


class IncludeLaunchDescription(Action):
    """Set ``launch_arguments`` as launch configurations, then visit the included file."""

    def __init__(
        self, launch_description_source: Any, *, launch_arguments: Any = None, **kwargs: Any
    ) -> None:
        super().__init__(**kwargs)
        self.launch_description_source = launch_description_source
        self.launch_arguments = [
            (normalize_to_list_of_substitutions(k), normalize_to_list_of_substitutions(v))
            for k, v in (launch_arguments or [])
        ]

    def execute(self, context: Any) -> list[Any]:
        description = self.launch_description_source.get_launch_description(context)
        settings = [SetLaunchConfiguration(k, v) for k, v in self.launch_arguments]
        return [*settings, description]


class ExecuteProcess(Action):
    """A process: recorded (``context.processes``) with its performed command line."""

    def __init__(self, *, cmd: Any, **kwargs: Any) -> None:
        unknown = set(kwargs) - EXECUTE_PROCESS_KWARGS
        if unknown:
            raise TypeError(f"ExecuteProcess: unexpected keyword arguments {sorted(unknown)}")
        super().__init__(condition=kwargs.pop("condition", None))
        self.cmd = [normalize_to_list_of_substitutions(part) for part in cmd]
        self.name = kwargs.get("name")
        self.additional_env = kwargs.get("additional_env") or {}
        self.env = kwargs.get("env")
        self.kwargs = kwargs

    def _environment(self, context: Any) -> dict[str, str]:
        env = dict(context.environment) if self.env is None else {}
        for source in (self.env or {}, self.additional_env):
            for key, value in source.items():
                env[perform_substitutions(context, key)] = perform_substitutions(context, value)
        return env

    def _record(self, context: Any, cmd: list[str], **node: Any) -> ProcessRecord:
        name = None if self.name is None else perform_substitutions(context, self.name)
        record = ProcessRecord(cmd=cmd, env=self._environment(context), name=name, **node)
        context.processes.append(record)
        return record

    def execute(self, context: Any) -> None:
        self._record(context, [perform_substitutions(context, part) for part in self.cmd])
