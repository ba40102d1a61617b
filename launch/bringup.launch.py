"""The stent_instantiation graph in one process (``stent_instantiation_bringup``).

    ros2 launch stent_instantiation bringup.launch.py namespace:=cath1

The four nodes in one process, each on its own executor thread (docs/ros.md,
"Executors"): the lowest latency, no DDS transport between the stages. It is the
package's console script ``stent_instantiation_bringup`` (``lib/stent_instantiation/``,
where ``ros2 run`` finds it), started as a ``launch_ros`` Node: the namespace pushed here
reaches it as ``-r __ns:=`` (nested namespaces included), the input remappings and
``--log-level`` as ROS arguments. The parameter file and the lifecycle mode are the
script's own options (``--params``, ``--lifecycle auto|manual``: bringup drives the
transitions itself, so ``lifecycle:=manual`` leaves the nodes unconfigured for a
lifecycle manager). The Node has no ``name``: a ``__node`` remapping would rename all
four nodes of the process. The arguments are those of ``stent_instantiation.launch.py``
(its helpers are reused), RViz and the Fast DDS profile too (docs/ros.md, "Large images
between processes": the graph's own process does not need it, a driver, ``play`` or RViz in
another process exchanging images with it does).
"""

import importlib.util
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import GroupAction, OpaqueFunction
from launch.launch_description import LaunchDescription
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace

#: The one-process graph's console script (setup.py).
EXECUTABLE = "stent_instantiation_bringup"


def _graph_launch():
    """The sibling stent_instantiation.launch.py (installed beside this file)."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "stent_instantiation.launch.py")
    spec = importlib.util.spec_from_file_location("stent_instantiation_graph_launch", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


GRAPH = _graph_launch()


def bringup_node(context) -> list:
    """``stent_instantiation_bringup`` with the launch arguments."""
    lifecycle = "auto" if GRAPH.autostart(context) else "manual"
    return [
        Node(
            package=GRAPH.PACKAGE,
            executable=EXECUTABLE,
            arguments=["--params", LaunchConfiguration("params_file"), "--lifecycle", lifecycle],
            remappings=GRAPH.input_remappings(context),
            ros_arguments=["--log-level", LaunchConfiguration("log_level")],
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
            OpaqueFunction(function=bringup_node),
            GRAPH.rviz_node(share),
        ]
    )
    # The frame-id arguments are the four-node file's: the one process takes them from
    # its params file (docs/ros.md, "Biplane").
    arguments = [a for a in GRAPH.launch_arguments(share) if a.name not in GRAPH.FRAME_PARAMETERS]
    return LaunchDescription([*arguments, group])
