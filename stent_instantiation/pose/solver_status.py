"""Status codes of the PnP solvers (re-exported by :mod:`stent_instantiation.pose`)."""

from __future__ import annotations

from enum import IntEnum

__all__ = ["PnPStatus"]


class PnPStatus(IntEnum):
    """Outcome of one PnP problem in :func:`rpnp_batch`."""

    OK = 0
    #: fewer than 4 correspondences.
    TOO_FEW_POINTS = 1
    #: NaN or inf in the object or image points.
    NON_FINITE = 2
    #: the best pose puts a point at or behind the focal spot (z <= 0).
    BEHIND_CAMERA = 3
    #: image points coincident or (near-)collinear.
    DEGENERATE_IMAGE = 4
    #: object points coincident or (near-)collinear.
    DEGENERATE_OBJECT = 5
    #: no real local minimum of the cost, or no candidate gave a usable pose.
    NO_SOLUTION = 6
