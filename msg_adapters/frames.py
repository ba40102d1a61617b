"""The graph's frame ids and the one map between them.

Two frames (DESIGN.md, "Units, frames, arrays"), their ids configurable (every node's
``source_frame`` and ``isocenter_frame`` parameters; these are the defaults):

- :data:`XRAY_SOURCE_FRAME` (``xray_source``), the C-arm camera frame, an *optical*
  frame in the sense of REP 103: origin at the focal spot, z forward from the focal spot
  toward the detector centre, x right along the image columns (u increasing), y down
  along the image rows (v increasing). The core works there. A real driver's image
  ``header.frame_id`` names this frame (its camera frame), so a non-empty one is
  propagated as the source frame instead of the default id;
- :data:`CARM_ISOCENTER_FRAME` (``carm_isocenter``), the isocenter / patient frame of
  the current view (DICOM LPS axes, origin at the isocenter): the fixed frame of the
  graph (REP 105's role of a world-fixed frame such as ``map``), with the source frame
  its child through the C-arm's angles and source-to-isocenter distance.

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
"""The default ids of the two frames the graph's poses, paths and meshes can be in."""


@dataclass(frozen=True)
class FrameMap:
    """The rigid map from the X-ray source frame to ``frame_id`` (and back).

    Build one with :meth:`source` (the identity: no arithmetic at all), :meth:`isocenter`
    (the view's camera-from-isocenter transform) or :meth:`for_frame` (by frame id).

    Attributes:
        frame_id: the target frame's id.
        R_ci: ``(3, 3)`` rotation of ``p_camera = R_ci p_iso + t_ci``; None: identity.
        t_ci: ``(3,)`` mm, the translation of that map; None: identity.
    """

    frame_id: str
    R_ci: np.ndarray | None = None
    t_ci: np.ndarray | None = None

    @classmethod
    def source(cls, frame_id: str = XRAY_SOURCE_FRAME) -> FrameMap:
        """The identity: outputs stay in the X-ray source frame, named ``frame_id``."""
        return cls(frame_id)

    @classmethod
    def isocenter(cls, carm: CArm, frame_id: str = CARM_ISOCENTER_FRAME) -> FrameMap:
        """The map to the isocenter frame (named ``frame_id``) in the view of ``carm``."""
        R_ci, t_ci = carm.camera_from_isocenter()
        return cls(frame_id, R_ci, t_ci)

    @classmethod
    def for_frame(
        cls,
        frame_id: str,
        carm: CArm,
        *,
        source_frame: str = XRAY_SOURCE_FRAME,
        isocenter_frame: str = CARM_ISOCENTER_FRAME,
    ) -> FrameMap:
        """The map from the X-ray source frame to ``frame_id`` in the view of ``carm``.

        Args:
            frame_id: the target frame's id: ``source_frame`` or ``isocenter_frame``.
            carm: the view (used for the isocenter frame only).
            source_frame: the id of the X-ray source frame.
            isocenter_frame: the id of the isocenter frame.

        Raises:
            ValueError: ``frame_id`` is neither of the two ids.
        """
        if frame_id == source_frame:
            return cls.source(frame_id)
        if frame_id == isocenter_frame:
            return cls.isocenter(carm, frame_id)
        raise ValueError(
            f"frame {frame_id!r}: expected one of {source_frame!r}, {isocenter_frame!r}"
        )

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
