"""The graph's frame ids and the one map between them.

Two frames (DESIGN.md, "Units, frames, arrays"):

- :data:`XRAY_SOURCE_FRAME` (``xray_source``), the C-arm camera frame: the core works
  there, and every message is in it unless a node is told otherwise;
- :data:`CARM_ISOCENTER_FRAME` (``carm_isocenter``), the isocenter / patient frame of the
  current view.

The C-arm gives ``(R_ci, t_ci) = carm.camera_from_isocenter()`` with ``p_camera = R_ci
p_iso + t_ci``. :class:`FrameMap` applies that rigid map, or its inverse, to points,
directions and segment poses, so that ``segment_pose`` (poses out),
``graft_mesh`` (poses in, shape out) and the graph's accuracy check agree to the last
bit. It tolerates NaN (failed segments keep NaN poses), unlike the core's validated
``CArm.isocenter_to_camera``. Lengths in mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from stent_instantiation.geometry.carm import CArm

XRAY_SOURCE_FRAME = "xray_source"
"""Frame id of the C-arm camera frame (origin at the focal spot, z toward the detector)."""

CARM_ISOCENTER_FRAME = "carm_isocenter"
"""Frame id of the isocenter / patient frame (DICOM LPS, origin at the isocenter)."""

GRAPH_FRAMES = (XRAY_SOURCE_FRAME, CARM_ISOCENTER_FRAME)
"""The frames the graph's poses, paths and meshes can be in."""


@dataclass(frozen=True)
class FrameMap:
    """The rigid map from the X-ray source frame to ``frame_id`` (and back).

    Build one with :meth:`for_frame`. For ``xray_source`` it is the identity (no
    arithmetic at all); for ``carm_isocenter`` it holds the view's camera-from-isocenter
    transform.

    Attributes:
        frame_id: the target frame, one of :data:`GRAPH_FRAMES`.
        R_ci: ``(3, 3)`` rotation of ``p_camera = R_ci p_iso + t_ci``; None: identity.
        t_ci: ``(3,)`` mm, the translation of that map; None: identity.
    """

    frame_id: str
    R_ci: np.ndarray | None = None
    t_ci: np.ndarray | None = None

    @classmethod
    def for_frame(cls, frame_id: str, carm: CArm) -> FrameMap:
        """The map from the X-ray source frame to ``frame_id`` in the view of ``carm``.

        Raises:
            ValueError: ``frame_id`` is not one of :data:`GRAPH_FRAMES`.
        """
        if frame_id == XRAY_SOURCE_FRAME:
            return cls(frame_id)
        if frame_id == CARM_ISOCENTER_FRAME:
            R_ci, t_ci = carm.camera_from_isocenter()
            return cls(frame_id, R_ci, t_ci)
        raise ValueError(f"frame {frame_id!r}: expected one of {', '.join(GRAPH_FRAMES)}")

    @property
    def is_identity(self) -> bool:
        """True for the X-ray source frame itself."""
        return self.R_ci is None

    def points(self, points_mm: np.ndarray, direction: bool = False) -> np.ndarray:
        """``(k, 3)`` X-ray-source-frame points (or unit directions) in ``frame_id``.

        Points: ``R_ci^T (p - t_ci)``, row-wise ``(p - t_ci) @ R_ci``; directions (normals):
        ``d @ R_ci``. Returns float64 (a new array unless the input already is one and the
        map is the identity).
        """
        p = np.asarray(points_mm, dtype=float)
        if self.R_ci is None:
            return p
        return p @ self.R_ci if direction else (p - self.t_ci) @ self.R_ci

    def poses(self, R: np.ndarray, t_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Object-to-X-ray-source poses as object-to-``frame_id`` poses.

        ``R (n, 3, 3)``, ``t_mm (n, 3)`` become ``R_ci^T R`` and ``R_ci^T (t - t_ci)``
        (row-wise ``(t - t_ci) @ R_ci``). NaN poses stay NaN; the identity returns the
        arrays given.
        """
        if self.R_ci is None:
            return R, t_mm
        return np.einsum("ji,njk->nik", self.R_ci, R), (t_mm - self.t_ci) @ self.R_ci

    def poses_to_source(self, R: np.ndarray, t_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The inverse of :meth:`poses`: object-to-``frame_id`` poses as object to X-ray source.

        ``R (n, 3, 3)``, ``t_mm (n, 3)`` become ``R_ci R`` and ``R_ci t + t_ci`` (row-wise
        ``t @ R_ci.T + t_ci``). NaN poses stay NaN; the identity returns the arrays given.
        """
        if self.R_ci is None:
            return R, t_mm
        return np.einsum("ij,njk->nik", self.R_ci, R), t_mm @ self.R_ci.T + self.t_ci
