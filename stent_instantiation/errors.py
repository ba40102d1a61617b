"""Exception types of the package.

Every error raised on bad input is a subclass of :class:`StentInstantiationError` and of
``ValueError``, so callers can catch either. Messages name the offending field and value.
"""

from __future__ import annotations


class StentInstantiationError(ValueError):
    """Base class for every bad-input error raised by this package."""


class DesignError(StentInstantiationError):
    """A stent graft design file or object is invalid (names file, field path and value)."""


class CArmError(StentInstantiationError):
    """A C-arm geometry file or object is invalid."""


class PoseError(StentInstantiationError):
    """A pose problem (PnP, rigid alignment) is ill-posed or its input is invalid."""


class DetectionError(StentInstantiationError):
    """An image handed to a detector, or an image file, is unusable (shape, dtype, values)."""
