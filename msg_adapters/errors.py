"""Errors raised by the message adapters.

Every one is a :class:`stent_instantiation.errors.StentInstantiationError` and therefore a
``ValueError``; the message names the message field (or argument) and the offending value.
"""

from __future__ import annotations

from stent_instantiation.errors import StentInstantiationError


class MessageConversionError(StentInstantiationError):
    """Base class: a ROS message or a core array could not be converted."""


class HeaderConversionError(MessageConversionError):
    """A stamp or frame id is invalid."""


class ImageConversionError(MessageConversionError):
    """A ``sensor_msgs/Image`` is malformed, or an array does not fit the encoding."""


class PoseConversionError(MessageConversionError):
    """A pose (rotation, translation, quaternion) is malformed."""


class PointCloudConversionError(MessageConversionError):
    """A ``sensor_msgs/PointCloud2`` lacks a field, has a wrong datatype or a bad layout."""


class MeshConversionError(MessageConversionError):
    """A mesh, a ``visualization_msgs/Marker`` or a ``shape_msgs/Mesh`` is malformed."""


class PathConversionError(MessageConversionError):
    """A polyline or a ``nav_msgs/Path`` is malformed."""


class DiagnosticsConversionError(MessageConversionError):
    """A diagnostic level, name or key/value is invalid."""
