"""The stent_instantiation graph: the four nodes, one process each, optionally RViz.

    ros2 launch stent_instantiation stent_instantiation.launch.py namespace:=cath1 use_rviz:=true

``fluoro_ingest``, ``marker_segmentation``, ``segment_pose`` and ``graft_mesh`` (the
package's console scripts), each with the shipped ``config/pipeline.yaml`` (or
``params_file``), all under ``namespace``. The node topics are relative names
(``fluoro/image_raw``, ``stent/...``), so the namespace applies to every one of them:
``namespace:=cath1`` gives ``/cath1/stent/graft_mesh``. ``image_topic`` / ``carm_topic``
remap the two inputs (a relative name resolves in the namespace, an absolute one does not);
``camera_info_topic`` remaps the ingest node's CameraInfo input, which is otherwise the
image's sibling as image_transport names it (``/carm/camera_info`` for
``image_topic:=/carm/image_raw``). ``lifecycle:=manual`` sets every node's ``autostart``
parameter to false (the nodes wait, unconfigured, for a lifecycle manager); ``auto`` (the
default) lets each configure and activate itself.

Several processes exchanging 512 x 512 mono16 images need the Fast DDS profile of
docs/ros.md, "Large images between processes" (``config/fastdds_large_images.xml``: such a
frame does not fit Fast DDS's default shared-memory segment); it is set here, with a log
line, unless ``FASTRTPS_DEFAULT_PROFILES_FILE``, ``FASTDDS_DEFAULT_PROFILES_FILE`` or
``FASTDDS_BUILTIN_TRANSPORTS`` is already set (or ``RMW_IMPLEMENTATION`` names another
middleware). The one-process graph is ``bringup.launch.py``. Arguments:
``ros2 launch stent_instantiation stent_instantiation.launch.py --show-args``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import (
    DeclareLaunchArgument,
    GroupAction,
    LogInfo,
    OpaqueFunction,
    SetEnvironmentVariable,
)
from launch.conditions import IfCondition
from launch.launch_description import LaunchDescription
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace

PACKAGE = "stent_instantiation"
#: The console scripts of setup.py, upstream first.
NODES = ("fluoro_ingest", "marker_segmentation", "segment_pose", "graft_mesh")
#: The inputs the nodes subscribe to (relative names) and the argument remapping each.
INPUTS = (("fluoro/image_raw", "image_topic"), ("fluoro/carm", "carm_topic"))
#: The ingest node's CameraInfo input (the sibling of ``fluoro/image_raw``).
CAMERA_INFO = "fluoro/camera_info"
#: ``lifecycle`` argument -> the nodes' ``autostart`` parameter.
LIFECYCLE_AUTOSTART = {"auto": True, "manual": False}
#: Parameters of every node a launch argument may set (when not empty).
FRAME_PARAMETERS = ("source_frame", "isocenter_frame", "hardware_id")
#: docs/ros.md, "Large images between processes": the variable and the shipped profile
#: (the same as ``stent_instantiation.nodes.bringup``'s, which this file cannot import).
DDS_PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
DDS_PROFILE = os.path.join("config", "fastdds_large_images.xml")
#: Any of these set (the user's own DDS configuration): the profile is not set.
DDS_USER_VARIABLES = (
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "FASTDDS_DEFAULT_PROFILES_FILE",
    "FASTDDS_BUILTIN_TRANSPORTS",
)
#: RMW implementations the profile is for ("": unset, Jazzy's default Fast DDS).
FASTDDS_RMWS = ("", "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")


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
            "camera_info_topic",
            default_value="",
            description="input sensor_msgs/CameraInfo topic of the ingest node; empty: the "
            "image's sibling, <image_topic's namespace>/camera_info (image_transport's rule)",
        ),
        DeclareLaunchArgument(
            "lifecycle",
            default_value="auto",
            choices=list(LIFECYCLE_AUTOSTART),
            description="auto: every node configures and activates itself (autostart); "
            "manual: the nodes stay unconfigured for a lifecycle manager",
        ),
        *(
            DeclareLaunchArgument(
                name,
                default_value="",
                description=f"the nodes' {name} parameter (empty: as the params file says); "
                "give each plane of a biplane system its own, since /tf_static and "
                "/diagnostics are global",
            )
            for name in FRAME_PARAMETERS
        ),
        DeclareLaunchArgument(
            "log_level",
            default_value="info",
            description="log level of the nodes: debug, info, warn, error or fatal",
        ),
    ]


def dds_environment(share: str) -> OpaqueFunction:
    """The Fast DDS profile of docs/ros.md for the launched processes, with a log line.

    Set unless the user's environment has one of :data:`DDS_USER_VARIABLES` (their
    value stays; the log line says the profile is not used) or names another RMW. Only
    this variable is set (``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE`` are the
    user's choice).
    """
    return OpaqueFunction(function=_dds_actions, args=[share])


def _dds_actions(context, share: str) -> list:
    env = context.environment
    if env.get("RMW_IMPLEMENTATION", "") not in FASTDDS_RMWS:
        return []
    user = [name for name in DDS_USER_VARIABLES if env.get(name)]
    if user:
        return [LogInfo(msg=f"DDS: {user[0]} is set; the shipped large-image profile is not used")]
    profile = os.path.join(share, DDS_PROFILE)
    return [
        SetEnvironmentVariable(DDS_PROFILE_VARIABLE, profile),
        LogInfo(
            msg=f"DDS: {DDS_PROFILE_VARIABLE}={profile} for the launched processes (large "
            "images between processes, docs/ros.md; set it yourself to choose another)"
        ),
    ]


def camera_info_sibling(image_topic: str) -> str:
    """The CameraInfo topic beside ``image_topic`` (image_transport: same namespace)."""
    parent = image_topic.rstrip("/").rpartition("/")[0]
    if not parent:
        return "/camera_info" if image_topic.startswith("/") else "camera_info"
    return parent + "/camera_info"


def input_remappings(context) -> list[tuple[str, str]]:
    """``image_topic`` / ``carm_topic`` / ``camera_info_topic`` applied to the inputs.

    A ``camera_info_topic`` remaps both ``fluoro/camera_info`` and the sibling of a
    remapped image (the name the ingest node then asks for); empty, neither.
    """
    remaps = [(topic, LaunchConfiguration(arg).perform(context)) for topic, arg in INPUTS]
    camera_info = LaunchConfiguration("camera_info_topic").perform(context)
    if camera_info:
        remaps.append((CAMERA_INFO, camera_info))
        sibling = camera_info_sibling(remaps[0][1])
        if sibling != CAMERA_INFO:
            remaps.append((sibling, camera_info))
    return remaps


def autostart(context) -> bool:
    """The nodes' ``autostart`` for the ``lifecycle`` argument."""
    value = LaunchConfiguration("lifecycle").perform(context)
    if value not in LIFECYCLE_AUTOSTART:
        known = ", ".join(LIFECYCLE_AUTOSTART)
        raise RuntimeError(f"lifecycle must be one of {known}, got {value!r}")
    return LIFECYCLE_AUTOSTART[value]


def graph_nodes(context) -> list[Node]:
    """The four nodes with the parameter file, ``autostart`` and the input remappings."""
    remappings = input_remappings(context)
    overrides = {"autostart": autostart(context)}
    for name in FRAME_PARAMETERS:
        value = LaunchConfiguration(name).perform(context)
        if value:
            overrides[name] = value
    parameters = [LaunchConfiguration("params_file"), overrides]
    return [
        Node(
            package=PACKAGE,
            executable=name,
            name=name,
            parameters=parameters,
            remappings=remappings,
            ros_arguments=["--log-level", LaunchConfiguration("log_level")],
            output="screen",
        )
        for name in NODES
    ]


def rviz_node(share: str) -> Node:
    """rviz2 with the shipped config, in the namespace of the graph.

    The config names the graph's topics relatively (``stent/graft_mesh``, ...), so RViz
    resolves them in its own namespace, the graph's; only the image follows
    ``image_topic``.
    """
    remappings = [("fluoro/image_raw", LaunchConfiguration("image_topic"))]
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
    group = GroupAction(
        [
            PushRosNamespace(LaunchConfiguration("namespace")),
            dds_environment(share),
            OpaqueFunction(function=graph_nodes),
            rviz_node(share),
        ]
    )
    return LaunchDescription([*launch_arguments(share), group])
