"""Conversions between core types and ROS 2 messages (metres at the ROS side, mm in the core).

Owns every conversion between the core's arrays (mm, the X-ray source frame) and ROS 2
messages (metres, REP 103): stamps and headers (``header``), the graph's frame ids and
the map from the X-ray source frame to the isocenter frame (``frames``), unit conversion
(``units``), images (``image``), segment poses (``poses``), 2D markers as PointCloud2
(``markers_2d``), meshes (``mesh``), paths (``path``), RViz markers (``rviz``),
diagnostics (``diagnostics``), the per-segment statuses (``segment_status``), a
CameraInfo's intrinsics (``camera_info``), the C-arm pose as a ``/tf_static`` transform
(``transforms``) and their errors (``errors``). docs/msg_adapters.md.

May import: numpy, the ROS message packages (``*_msgs``, ``builtin_interfaces``) and the
core's types and errors (``stent_instantiation.errors``, ``geometry``, ``shape``).
Never imports rclpy's node machinery (no node, context or clock), nor
``stent_instantiation.nodes``. Only this package and ``stent_instantiation.nodes`` may
import ROS message packages.
"""

from __future__ import annotations

from msg_adapters.camera_info import (
    CameraInfoConversionError,
    Intrinsics,
    camera_info_to_intrinsics,
    carm_with_intrinsics,
    intrinsics_differences,
    intrinsics_to_camera_info,
)
from msg_adapters.diagnostics import (
    DiagnosticLevel,
    as_level,
    diagnostic_array,
    diagnostic_status,
    format_value,
    status_level,
    status_values,
)
from msg_adapters.errors import (
    DiagnosticsConversionError,
    HeaderConversionError,
    ImageConversionError,
    MeshConversionError,
    MessageConversionError,
    PathConversionError,
    PointCloudConversionError,
    PoseConversionError,
)
from msg_adapters.frames import CARM_ISOCENTER_FRAME, GRAPH_FRAMES, XRAY_SOURCE_FRAME, FrameMap
from msg_adapters.header import StampLike, make_header, make_stamp, stamp_to_seconds
from msg_adapters.image import ENCODING_DTYPES, image_to_msg, msg_to_image
from msg_adapters.markers_2d import (
    MARKER_FIELDS,
    UNKNOWN,
    MarkerDetections,
    cloud_to_markers,
    markers_to_cloud,
)
from msg_adapters.mesh import (
    DEFAULT_MESH_COLOR,
    DEFAULT_MESH_NS,
    MeshSerializer,
    marker_to_triangles,
    mesh_to_marker,
    mesh_to_marker_bytes,
    mesh_to_shape_msg,
    mesh_to_shape_msg_bytes,
    shape_msg_to_mesh,
)
from msg_adapters.path import (
    path_to_polyline,
    polyline_to_path,
    polyline_to_path_bytes,
    tangent_quaternions,
)
from msg_adapters.poses import (
    FAILED_ENCODINGS,
    SegmentPoses,
    msg_to_pose,
    msg_to_poses,
    pose_indices,
    pose_to_msg,
    poses_to_msg,
    quaternion_to_rotation,
    rotation_to_quaternion,
)
from msg_adapters.rviz import (
    delete_all_marker,
    polylines_to_marker_array,
    polylines_to_marker_array_bytes,
    targets_to_marker_array,
    targets_to_marker_array_bytes,
)
from msg_adapters.segment_status import (
    SegmentReport,
    msg_to_segment_statuses,
    segment_level,
    segment_report,
    segment_status_msg,
)
from msg_adapters.transforms import (
    TF_STATIC_TOPIC,
    TransformConversionError,
    carm_to_transform,
    tf_message_class,
    transform_to_carm,
)
from msg_adapters.units import MM_PER_M, m_to_mm, mm_to_m

__all__ = [
    "CARM_ISOCENTER_FRAME",
    "DEFAULT_MESH_COLOR",
    "DEFAULT_MESH_NS",
    "ENCODING_DTYPES",
    "FAILED_ENCODINGS",
    "GRAPH_FRAMES",
    "MARKER_FIELDS",
    "MM_PER_M",
    "TF_STATIC_TOPIC",
    "UNKNOWN",
    "XRAY_SOURCE_FRAME",
    "CameraInfoConversionError",
    "DiagnosticLevel",
    "DiagnosticsConversionError",
    "FrameMap",
    "HeaderConversionError",
    "ImageConversionError",
    "Intrinsics",
    "MarkerDetections",
    "MeshConversionError",
    "MeshSerializer",
    "MessageConversionError",
    "PathConversionError",
    "PointCloudConversionError",
    "PoseConversionError",
    "SegmentPoses",
    "SegmentReport",
    "StampLike",
    "TransformConversionError",
    "as_level",
    "camera_info_to_intrinsics",
    "carm_to_transform",
    "carm_with_intrinsics",
    "cloud_to_markers",
    "delete_all_marker",
    "diagnostic_array",
    "diagnostic_status",
    "format_value",
    "image_to_msg",
    "intrinsics_differences",
    "intrinsics_to_camera_info",
    "m_to_mm",
    "make_header",
    "make_stamp",
    "marker_to_triangles",
    "markers_to_cloud",
    "mesh_to_marker",
    "mesh_to_marker_bytes",
    "mesh_to_shape_msg",
    "mesh_to_shape_msg_bytes",
    "mm_to_m",
    "msg_to_image",
    "msg_to_pose",
    "msg_to_poses",
    "msg_to_segment_statuses",
    "path_to_polyline",
    "polyline_to_path",
    "polyline_to_path_bytes",
    "polylines_to_marker_array",
    "polylines_to_marker_array_bytes",
    "pose_indices",
    "pose_to_msg",
    "poses_to_msg",
    "quaternion_to_rotation",
    "rotation_to_quaternion",
    "segment_level",
    "segment_report",
    "segment_status_msg",
    "shape_msg_to_mesh",
    "stamp_to_seconds",
    "status_level",
    "status_values",
    "tangent_quaternions",
    "targets_to_marker_array",
    "targets_to_marker_array_bytes",
    "tf_message_class",
    "transform_to_carm",
]
