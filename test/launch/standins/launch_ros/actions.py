"""``launch_ros.actions``: Node and PushRosNamespace, namespaces handled as in Jazzy."""

from __future__ import annotations

from typing import Any

from launch.action import Action
from launch.actions import ExecuteProcess
from launch.utilities import normalize_to_list_of_substitutions, perform_substitutions
from launch_ros.substitutions import ExecutableInPackage


class PushRosNamespace(Action):
    """Push a ROS namespace (relative to the current one) for the nodes after it."""

    def __init__(self, namespace: Any, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.namespace = normalize_to_list_of_substitutions(namespace)

    def execute(self, context: Any) -> None:
        pushed = perform_substitutions(context, self.namespace)
        previous = context.launch_configurations.get("ros_namespace", "")
        namespace = pushed if pushed.startswith("/") else previous + "/" + pushed
        context.launch_configurations["ros_namespace"] = namespace.rstrip("/")


def _yaml_value(value: Any) -> str:
    """A parameter value as YAML text (what ``-p name:=value`` parses back)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, str)):
        return str(value)
    raise NotImplementedError(f"stand-in: parameter value {value!r}")


def _performed(context: Any, items: Any) -> list[str]:
    return [perform_substitutions(context, item) for item in items or []]


class Node(ExecuteProcess):
    """A ROS node process: ``--ros-args`` built as launch_ros builds them."""

    def __init__(
        self,
        *,
        executable: Any,
        package: Any = None,
        name: Any = None,
        namespace: Any = "",
        exec_name: Any = None,
        parameters: list[Any] | None = None,
        remappings: Any = None,
        ros_arguments: Any = None,
        arguments: Any = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(cmd=[], name=exec_name, **kwargs)
        self.package = package
        self.executable = executable
        self.node_name = name
        self.node_namespace = namespace
        for item in parameters or []:
            if isinstance(item, dict) and not all(isinstance(k, str) for k in item):
                raise NotImplementedError("stand-in: parameter dictionaries with non-str keys")
        self.parameters = list(parameters or [])
        self.remappings = list(remappings or [])
        self.ros_arguments = list(ros_arguments or [])
        self.arguments = list(arguments or [])

    def _namespace(self, context: Any) -> str:
        namespace = perform_substitutions(context, self.node_namespace)
        if not namespace.startswith("/"):
            base = context.launch_configurations.get("ros_namespace", "")
            namespace = (base + "/" + namespace).rstrip("/")
            if namespace and not namespace.startswith("/"):
                namespace = "/" + namespace
        return namespace

    def execute(self, context: Any) -> None:
        if self.package is None:
            exe = perform_substitutions(context, self.executable)
        else:
            exe = ExecutableInPackage(self.executable, self.package).perform(context)
        name = None if self.node_name is None else perform_substitutions(context, self.node_name)
        namespace = self._namespace(context)
        params = [
            item if isinstance(item, dict) else perform_substitutions(context, item)
            for item in self.parameters
        ]
        remaps = [
            (perform_substitutions(context, k), perform_substitutions(context, v))
            for k, v in self.remappings
        ]
        ros_args = _performed(context, self.ros_arguments)
        args = _performed(context, self.arguments)
        cmd = [exe, *args, "--ros-args", *ros_args]
        cmd += ["-r", f"__node:={name}"] if name is not None else []
        for item in params:  # in order: a later file or dictionary wins, as in launch_ros
            if isinstance(item, dict):  # launch_ros writes a temporary file; recorded as -p
                for key, value in item.items():
                    cmd += ["-p", f"{key}:={_yaml_value(value)}"]
            else:
                cmd += ["--params-file", item]
        for k, v in remaps:
            cmd += ["-r", f"{k}:={v}"]
        cmd += ["-r", f"__ns:={namespace}"] if namespace else []
        self._record(
            context,
            cmd,
            package=None if self.package is None else perform_substitutions(context, self.package),
            executable=perform_substitutions(context, self.executable),
            node_name=name,
            namespace=namespace,
            parameters=params,
            remappings=remaps,
            ros_arguments=ros_args,
            arguments=args,
        )
