"""The stent_instantiation graph: the four nodes, one process each, optionally RViz.

    ros2 launch stent_instantiation stent_instantiation.launch.py namespace:=cath1 use_rviz:=true

``fluoro_ingest``, ``marker_segmentation``, ``segment_pose`` and ``graft_mesh`` (the
package's console scripts), each with the shipped ``config/pipeline.yaml`` (or
``params_file``), all under ``namespace``. The node topics are relative names
(``fluoro/image_raw``, ``stent/...``), so the namespace applies to every one of them:
``namespace:=cath1`` gives ``/cath1/stent/graft_mesh``. ``image_topic`` / ``carm_topic``
remap the two inputs (a relative name resolves in the namespace, an absolute one does not).

Several processes on one host need the Fast DDS profile that docs/ros.md prescribes
(``config/fastdds_large_messages.xml``: a 512 x 512 mono16 frame does not fit Fast DDS's
default shared-memory segment); it is set here unless ``FASTRTPS_DEFAULT_PROFILES_FILE``
is already set. The one-process graph is ``bringup.launch.py``. Arguments:
``ros2 launch stent_instantiation stent_instantiation.launch.py --show-args``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, GroupAction, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.launch_description import LaunchDescription
from launch.substitutions import EnvironmentVariable, LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace

PACKAGE = "stent_instantiation"
#: The console scripts of setup.py, upstream first.
NODES = ("fluoro_ingest", "marker_segmentation", "segment_pose", "graft_mesh")
#: The inputs the nodes subscribe to (relative names) and the argument remapping each.
INPUTS = (("fluoro/image_raw", "image_topic"), ("fluoro/carm", "carm_topic"))
#: Topics of config/stent_instantiation.rviz besides the image, as the graph names them.
RVIZ_TOPICS = (
    "stent/graft_mesh",
    "stent/target_paths",
    "stent/stent_wires",
    "stent/centerline",
    "stent/segment_poses",
)
#: docs/ros.md, "Several processes on one host": the variable and the shipped profile.
DDS_PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
DDS_PROFILE = os.path.join("config", "fastdds_large_messages.xml")


def launch_arguments(share: str) -> list[DeclareLaunchArgument]:
    """The arguments, each with its default and a description."""
    return [
        DeclareLaunchArgument(
            "namespace",
            default_value="",
            description="ROS namespace of every node and topic (cath1, carm_a, ...); "
            "empty: the root namespace",
        ),
        DeclareLaunchArgument(
            "params_file",
            default_value=os.path.join(share, "config", "pipeline.yaml"),
            description="ROS 2 parameter file of the nodes (default: the shipped "
            "config/pipeline.yaml; its /** keys match in any namespace)",
        ),
        DeclareLaunchArgument(
            "use_rviz",
            default_value="false",
            description="also start rviz2 with config/stent_instantiation.rviz, in the "
            "same namespace",
        ),
        DeclareLaunchArgument(
            "image_topic",
            default_value="fluoro/image_raw",
            description="input sensor_msgs/Image topic (relative: in the namespace)",
        ),
        DeclareLaunchArgument(
            "carm_topic",
            default_value="fluoro/carm",
            description="input C-arm geometry topic, std_msgs/String JSON (relative: in "
            "the namespace)",
        ),
        DeclareLaunchArgument(
            "log_level",
            default_value="info",
            description="log level of the nodes: debug, info, warn, error or fatal",
        ),
    ]


def dds_environment(share: str) -> SetEnvironmentVariable:
    """The Fast DDS profile of docs/ros.md, unless the user's environment sets one.

    Only this variable is set: docs/ros.md documents no other DDS setting for the graph
    (``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE`` are the user's choice). Other
    RMW implementations ignore it.
    """
    return SetEnvironmentVariable(
        DDS_PROFILE_VARIABLE,
        EnvironmentVariable(DDS_PROFILE_VARIABLE, default_value=os.path.join(share, DDS_PROFILE)),
    )


def input_remappings() -> list[tuple[str, LaunchConfiguration]]:
    """``image_topic`` / ``carm_topic`` applied to the inputs' names."""
    return [(topic, LaunchConfiguration(argument)) for topic, argument in INPUTS]


def rviz_node(share: str) -> Node:
    """rviz2 with the shipped config, its absolute topics mapped into the namespace.

    The config names ``/fluoro/image_raw`` and ``/stent/...``; each is remapped to the
    graph's relative name (the image to ``image_topic``), so RViz shows the graph of its
    namespace. With relative names in the config these rules match nothing and do no harm.
    """
    remappings = [("/fluoro/image_raw", LaunchConfiguration("image_topic"))]
    remappings += [("/" + topic, topic) for topic in RVIZ_TOPICS]
    return Node(
        package="rviz2",
        executable="rviz2",
        name="rviz2",
        arguments=["-d", os.path.join(share, "config", "stent_instantiation.rviz")],
        remappings=remappings,
        output="screen",
        condition=IfCondition(LaunchConfiguration("use_rviz")),
    )


def generate_launch_description() -> LaunchDescription:
    """The four nodes and optional RViz in one namespace, with the DDS profile."""
    share = get_package_share_directory(PACKAGE)
    nodes = [
        Node(
            package=PACKAGE,
            executable=name,
            name=name,
            parameters=[LaunchConfiguration("params_file")],
            remappings=input_remappings(),
            ros_arguments=["--log-level", LaunchConfiguration("log_level")],
            output="screen",
        )
        for name in NODES
    ]
    group = GroupAction(
        [
            PushRosNamespace(LaunchConfiguration("namespace")),
            dds_environment(share),
            *nodes,
            rviz_node(share),
        ]
    )
    return LaunchDescription([*launch_arguments(share), group])
