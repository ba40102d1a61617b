"""Pose estimation: RPnP (Li, Xu & Xie 2012), Umeyama rigid alignment and pose metrics.

Poses follow DESIGN.md: ``p_camera = R @ p_object + t`` with lengths in mm; image points
given to the PnP solvers are normalised image coordinates (focal length 1, principal
point 0). See ``docs/pose.md`` for the algorithm and its accuracy.
"""

from __future__ import annotations

from stent_instantiation.pose.metrics import (
    reprojection_error_px,
    reprojection_errors_normalized,
    rms,
    rotation_error_rad,
    translation_error,
)
from stent_instantiation.pose.rigid_align import rigid_align
from stent_instantiation.pose.rpnp import PnPStatus, RPnPBatchResult, rpnp, rpnp_batch

__all__ = [
    "PnPStatus",
    "RPnPBatchResult",
    "reprojection_error_px",
    "reprojection_errors_normalized",
    "rigid_align",
    "rms",
    "rotation_error_rad",
    "rpnp",
    "rpnp_batch",
    "translation_error",
]
