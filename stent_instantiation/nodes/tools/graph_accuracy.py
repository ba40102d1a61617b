"""Accuracy of the graph's outputs for one frame against a ``record-sim`` bag's truth.

One rule, shared by the graph tests and the demo report:

- **rotation**: geodesic angle (deg) between each published segment pose and the true
  one (valid segments; the PoseArray read through its statuses' ``pose_index`` map);
- **mesh distance**: mean cloud-to-mesh distance (mm) from the published graft mesh's
  vertices to the graft built from the *true* segment poses (same design and
  resolution), after aligning the two centres — the paper's correction of the
  position displacement;
- **target error**: distance (mm) between each published target path's end (the hole
  centre) and the true hole centre, with the same alignment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msg_adapters import (
    XRAY_SOURCE_FRAME,
    FrameMap,
    marker_to_triangles,
    msg_to_poses,
    path_to_polyline,
)
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.geometry.mesh_distance import MeshDistance
from stent_instantiation.nodes.tools.graph_run import BagFrame, FrameOutputs
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.shape.builder import ShapeBuilder


@dataclass(frozen=True)
class FrameAccuracy:
    """Errors of one frame (module docstring).

    Attributes:
        rotation_deg: ``(k,)`` per valid segment.
        mesh_distance_mm: mean aligned cloud-to-mesh distance.
        target_error_mm: ``(T,)`` per target with a published path.
        valid_segments: segments with a published pose.
        shift_mm: ``(3,)`` the centre alignment applied (the raw displacement).
    """

    rotation_deg: np.ndarray
    mesh_distance_mm: float
    target_error_mm: np.ndarray
    valid_segments: int
    shift_mm: np.ndarray


def rotation_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angles (deg) between rotations ``(n, 3, 3)``."""
    c = (np.einsum("nij,nij->n", Ra, Rb) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def frame_accuracy(
    out: FrameOutputs, truth: BagFrame, builder: ShapeBuilder, carm: CArm | None = None
) -> FrameAccuracy:
    """Errors of one frame's outputs (module docstring).

    Args:
        out: what the graph published for the frame (poses, mesh and target paths).
        truth: the bag frame (its ground-truth poses, X-ray source frame).
        builder: a shape builder of the design at the published mesh's resolution.
        carm: the view, when the outputs are in the ``carm_isocenter`` frame.

    Raises:
        ValueError: the frame lacks poses, a mesh or the truth.
    """
    if out.poses is None or out.mesh is None or truth.gt_poses is None:
        raise ValueError("frame_accuracy needs published poses and mesh and the true poses")
    est = out.segment_poses()
    gt = msg_to_poses(truth.gt_poses)
    to_out = FrameMap.source(XRAY_SOURCE_FRAME) if carm is None else FrameMap.isocenter(carm)
    R_est, _ = to_out.poses_to_source(est.R, est.t_mm)
    ok = est.valid
    truth_shape = builder.build(gt.R, gt.t_mm, [SegmentStatus.OK] * len(gt.valid))
    gv = to_out.points(truth_shape.mesh.graft.vertices)
    verts, _ = marker_to_triangles(out.mesh)
    shift = gv.mean(axis=0) - verts.mean(axis=0)
    mesh_mm = float(MeshDistance(gv, truth_shape.mesh.graft.faces)(verts + shift).mean())
    errors = [
        np.linalg.norm(
            path_to_polyline(out.targets[t.name])[-1] + shift - to_out.points(t.center_mm)
        )
        for t in truth_shape.targets
        if t.name in out.targets
    ]
    return FrameAccuracy(
        rotation_deg(R_est[ok], gt.R[ok]),
        mesh_mm,
        np.array(errors),
        int(ok.sum()),
        shift,
    )
