"""The stent_instantiation graph in one process (``stent-instantiation bringup``).

    ros2 launch stent_instantiation bringup.launch.py namespace:=cath1

The four nodes in one process, each on its own executor thread (docs/ros.md,
"Executors"): the lowest latency, no DDS transport between the stages. The package has
no console script of its own for this graph, so the ``stent-instantiation`` command's
``bringup`` subcommand runs as a process (``lib/stent_instantiation/stent-instantiation``,
where ``ros2 run`` finds it), with the ROS arguments that ``launch_ros`` would give a
node: ``-r __ns:=`` (the namespace pushed here, nested namespaces included), the
remappings and ``--log-level``. The arguments are those of ``stent_instantiation.launch.py``
(its helpers are reused), RViz and the Fast DDS profile too (one process needs no
profile, but ``play`` or RViz in another process does, docs/ros.md).
"""

import importlib.util
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import ExecuteProcess, GroupAction, OpaqueFunction
from launch.launch_description import LaunchDescription
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import PushRosNamespace
from launch_ros.substitutions import ExecutableInPackage


def _graph_launch():
    """The sibling stent_instantiation.launch.py (installed beside this file)."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "stent_instantiation.launch.py")
    spec = importlib.util.spec_from_file_location("stent_instantiation_graph_launch", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


GRAPH = _graph_launch()


def bringup_process(context) -> list:
    """``stent-instantiation bringup`` with the launch arguments as ROS arguments."""
    ros_args = ["--log-level", LaunchConfiguration("log_level").perform(context)]
    for topic, target in GRAPH.input_remappings():
        ros_args += ["-r", f"{topic}:={target.perform(context)}"]
    namespace = context.launch_configurations.get("ros_namespace", "")
    if namespace:
        ros_args += ["-r", f"__ns:={namespace}"]
    return [
        ExecuteProcess(
            cmd=[
                ExecutableInPackage(executable="stent-instantiation", package=GRAPH.PACKAGE),
                "bringup",
                "--params",
                LaunchConfiguration("params_file"),
                "--ros-args",
                *ros_args,
            ],
            name="bringup",
            output="screen",
        )
    ]


def generate_launch_description() -> LaunchDescription:
    """The one-process graph and optional RViz in one namespace."""
    share = get_package_share_directory(GRAPH.PACKAGE)
    group = GroupAction(
        [
            PushRosNamespace(LaunchConfiguration("namespace")),
            GRAPH.dds_environment(share),
            OpaqueFunction(function=bringup_process),
            GRAPH.rviz_node(share),
        ]
    )
    return LaunchDescription([*GRAPH.launch_arguments(share), group])
