"""Deployment model: from a design's straight reference state to a deployed graft.

The deformation follows the reference paper's observation (§I, §II-C): stent segments are
stiff and move (nearly) rigidly, the graft gaps (fabric only) bend, twist and compress.
On top of that come the paper's non-rigid effects: markers drifted from their designed
positions, segments ovalised and radially compressed by the vessel.

Construction, in a *deployment frame* D (then placed in the patient/isocenter frame):

1. A smooth centreline ``c(s)`` from arc length ``s``: its tangent
   ``T(s) = [sin b(s) cos a(s), sin b(s) sin a(s), cos b(s)]`` turns from +z by the
   bending angle ``b(s) = bend * smoothstep(s / L)`` in a bend plane of azimuth
   ``a(s) = azimuth + plane_turn * s / L`` (a non-planar bend when ``plane_turn != 0``).
   The angle between the first and last tangent is exactly ``bend``.
2. Each stent segment is placed rigidly with its centre on the curve at its deployed arc
   length (gaps shortened by ``gap_compression``), its axis along the tangent there, its
   x axis from a parallel-transported (twist-free) frame turned by the twist ``T(s)``
   (linear from 0 to ``twist``) plus a small random per-segment tilt and twist.
3. In its own frame, each segment is scaled radially (``radial_scale``) and ovalised
   (``x' = (1 + e) x``, ``y' = (1 - e) y`` along a random axis); its markers drift from the
   design: along the graft axis by ``marker_drift_axial_mm`` (standard deviation, mm) and
   around it by ``marker_drift_circ_deg`` (standard deviation of the marker's angle, deg),
   plus an isotropic surface drift ``marker_drift_mm`` (standard deviation in each of the
   circumferential and axial directions, mm; the ``"harsh_drift"`` stress preset).
   A sewn marker is held by the fabric's weave: it can slide a little along the axis, but
   moving it around the circumference by the same arc on a 3 mm iliac radius would be a
   15-30 degree turn of the pattern, which the paper's measured angle errors rule out
   (docs/evaluation.md, "Marker drift").
4. A graft gap joins the proximal circle of one segment to the distal circle of the next:
   its circle centres follow a cubic Hermite curve with the two segments' axes as end
   tangents, its circle orientation is the spherical interpolation (slerp) of the two
   segment rotations and its in-plane deformation the linear blend of theirs. A rigid
   deployment (no bend, twist or deformation) makes every gap exactly the straight,
   linearly interpolated tube of the paper's §II-C.
5. The deployed graft is placed in the isocenter frame (DICOM LPS: x patient left, y
   posterior, z head) with its axis toward the head, its design angle 0 toward the
   patient's anterior (turned by ``roll_deg``), tilted by ``tilt_deg`` and centred at
   ``position_iso_mm``.

All ground truth (segment poses, markers, meshes, centreline) is exact: it is computed, not
estimated. Lengths in mm, angles in radians inside the code (degrees in the parameters).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from stent_instantiation.geometry.design import Design
from stent_instantiation.geometry.mesh import (
    MarkerSolid,
    StentGraftMesh,
    StentWire,
    local_marker_corners,
    marker_boxes,
)
from stent_instantiation.shape.graft_gap import rotation_between

#: Largest total bending accepted (deg): "up to about 60 degrees in total" plus margin.
MAX_BEND_DEG = 90.0
#: The ``"paper"`` preset's marker drift: per deployment, the axial standard deviation
#: (mm) and the circumferential one (deg) are drawn uniformly from these ranges.
#: Calibrated so that the true-pose angle floor of every shipped graft is below the
#: paper's measured manual angle errors (docs/evaluation.md, "Marker drift").
PAPER_DRIFT_AXIAL_MM = (0.25, 0.75)
PAPER_DRIFT_CIRC_DEG = (1.5, 3.5)
#: The ``"harsh_drift"`` stress preset: isotropic surface drift sigma range (mm).
HARSH_DRIFT_MM = (0.5, 1.5)
#: Names accepted by :meth:`DeploymentParams.random`.
DEPLOYMENT_PRESETS = ("rigid", "paper", "harsh_drift", "mild")
#: Centreline samples per mm of deployed length.
_CURVE_SAMPLES_PER_MM = 2.0


@dataclass(frozen=True)
class DeploymentParams:
    """Parameters of one deployment (degrees and mm; see the module docstring).

    Attributes:
        bend_deg: total bending, angle between the first and last segment axes' curve
            tangents.
        bend_azimuth_deg: azimuth of the bend plane at the distal end (design frame).
        bend_plane_turn_deg: how far the bend plane turns from distal to proximal.
        twist_deg: total twist of the proximal end relative to the distal end.
        gap_compression: deployed gap length / design gap length (0 < c <= 1.5).
        radial_scale: segment radius scale in the vessel (< 1: compressed by the wall).
        radial_scale_jitter: per-segment random variation of ``radial_scale`` (std).
        ovalisation: largest ovalisation ``e`` per segment (drawn uniformly in [-e, e]).
        marker_drift_mm: isotropic marker drift, standard deviation per surface direction
            (mm; the stress preset's model).
        marker_drift_axial_mm: marker drift along the segment axis, standard deviation (mm).
        marker_drift_circ_deg: marker drift around the segment axis, standard deviation of
            the marker's angle (deg).
        segment_tilt_jitter_deg: std of a random extra tilt of each segment (deg).
        segment_twist_jitter_deg: std of a random extra twist of each segment (deg).
        position_iso_mm: where the graft's middle goes in the isocenter frame (mm).
        tilt_deg: tilt of the graft axis away from the patient's head-foot axis (deg).
        tilt_azimuth_deg: direction of that tilt (deg, 0 = toward the patient's left).
        roll_deg: rotation about the graft axis of design angle 0 from anterior (deg).
    """

    bend_deg: float = 0.0
    bend_azimuth_deg: float = 0.0
    bend_plane_turn_deg: float = 0.0
    twist_deg: float = 0.0
    gap_compression: float = 1.0
    radial_scale: float = 1.0
    radial_scale_jitter: float = 0.0
    ovalisation: float = 0.0
    marker_drift_mm: float = 0.0
    marker_drift_axial_mm: float = 0.0
    marker_drift_circ_deg: float = 0.0
    segment_tilt_jitter_deg: float = 0.0
    segment_twist_jitter_deg: float = 0.0
    position_iso_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tilt_deg: float = 0.0
    tilt_azimuth_deg: float = 0.0
    roll_deg: float = 0.0

    def __post_init__(self) -> None:
        checks = {
            "bend_deg": 0.0 <= self.bend_deg <= MAX_BEND_DEG,
            "gap_compression": 0.0 < self.gap_compression <= 1.5,
            "radial_scale": 0.5 <= self.radial_scale <= 1.5,
            "radial_scale_jitter": 0.0 <= self.radial_scale_jitter <= 0.2,
            "ovalisation": 0.0 <= self.ovalisation <= 0.3,
            "marker_drift_mm": 0.0 <= self.marker_drift_mm <= 5.0,
            "marker_drift_axial_mm": 0.0 <= self.marker_drift_axial_mm <= 5.0,
            "marker_drift_circ_deg": 0.0 <= self.marker_drift_circ_deg <= 45.0,
            "segment_tilt_jitter_deg": 0.0 <= self.segment_tilt_jitter_deg <= 20.0,
            "segment_twist_jitter_deg": 0.0 <= self.segment_twist_jitter_deg <= 45.0,
            "tilt_deg": 0.0 <= self.tilt_deg <= 90.0,
        }
        ranges = {
            "bend_deg": f"[0, {MAX_BEND_DEG}]",
            "gap_compression": "(0, 1.5]",
            "radial_scale": "[0.5, 1.5]",
            "radial_scale_jitter": "[0, 0.2]",
            "ovalisation": "[0, 0.3]",
            "marker_drift_mm": "[0, 5]",
            "marker_drift_axial_mm": "[0, 5]",
            "marker_drift_circ_deg": "[0, 45]",
            "segment_tilt_jitter_deg": "[0, 20]",
            "segment_twist_jitter_deg": "[0, 45]",
            "tilt_deg": "[0, 90]",
        }
        values = [float(v) for v in self.position_iso_mm] + [
            float(getattr(self, k)) for k in self.__dataclass_fields__ if k != "position_iso_mm"
        ]
        if not np.all(np.isfinite(values)) or len(self.position_iso_mm) != 3:
            raise ValueError(f"DeploymentParams: every value must be finite, got {self!r}")
        for key, ok in checks.items():
            if not ok:
                raise ValueError(
                    f"DeploymentParams.{key} must be in {ranges[key]}, got {getattr(self, key)!r}"
                )

    @classmethod
    def rigid(cls, **overrides: Any) -> DeploymentParams:
        """A rigid deployment: straight, untwisted, undeformed (placement only)."""
        return cls(**overrides)

    @classmethod
    def random(cls, rng: np.random.Generator, preset: str = "paper") -> DeploymentParams:
        """Random deployment parameters.

        Presets:
            ``"rigid"``: straight and undeformed, random placement only;
            ``"paper"``: the paper's conditions: bending up to 60 degrees, twist, gap
            compression, ovalisation and compression, and marker drift calibrated
            against the paper's measured angle errors (:data:`PAPER_DRIFT_AXIAL_MM`,
            :data:`PAPER_DRIFT_CIRC_DEG`; docs/evaluation.md, "Marker drift");
            ``"harsh_drift"``: the paper's deformation with an isotropic marker drift of
            sigma 0.5-1.5 mm per surface direction (the model of earlier versions, kept
            as a stress preset: 15-30 degrees of pattern turn on the iliac graft);
            ``"mild"``: half the paper's deformation, no marker drift.
        """
        placement = {
            "position_iso_mm": tuple(rng.uniform(-15.0, 15.0, 3)),
            "tilt_deg": float(rng.uniform(0.0, 15.0)),
            "tilt_azimuth_deg": float(rng.uniform(0.0, 360.0)),
            "roll_deg": float(rng.uniform(-30.0, 30.0)),
        }
        if preset == "rigid":
            return cls(**placement)
        if preset not in DEPLOYMENT_PRESETS:
            raise ValueError(
                f"preset must be one of {', '.join(map(repr, DEPLOYMENT_PRESETS))}, got {preset!r}"
            )
        k = 0.5 if preset == "mild" else 1.0
        # The draws keep the order of earlier versions: "harsh_drift" reproduces the
        # deployments that the "paper" preset drew before the drift was calibrated.
        shape = {
            "bend_deg": float(rng.uniform(0.0, 60.0 * k)),
            "bend_azimuth_deg": float(rng.uniform(0.0, 360.0)),
            "bend_plane_turn_deg": float(rng.uniform(-60.0, 60.0) * k),
            "twist_deg": float(rng.uniform(-20.0, 20.0) * k),
            "gap_compression": float(rng.uniform(1.0 - 0.3 * k, 1.0)),
            "radial_scale": float(rng.uniform(1.0 - 0.12 * k, 1.0)),
        }
        drift: dict[str, float] = {}
        if preset == "paper":
            drift = {
                "marker_drift_axial_mm": float(rng.uniform(*PAPER_DRIFT_AXIAL_MM)),
                "marker_drift_circ_deg": float(rng.uniform(*PAPER_DRIFT_CIRC_DEG)),
            }
        elif preset == "harsh_drift":
            drift = {"marker_drift_mm": float(rng.uniform(*HARSH_DRIFT_MM))}
        return cls(
            **shape,
            radial_scale_jitter=0.02 * k,
            ovalisation=0.08 * k,
            **drift,
            segment_tilt_jitter_deg=2.0 * k,
            segment_twist_jitter_deg=3.0 * k,
            **placement,
        )


@dataclass(frozen=True)
class SegmentDeformation:
    """The realised non-rigid state of one segment, in its own frame.

    Attributes:
        in_plane: ``(2, 2)`` matrix applied to the (x, y) of points in the segment frame
            (radial scale times ovalisation).
        radial_scale: the realised radial scale.
        ovalisation: the realised ovalisation ``e``.
        ovalisation_axis_rad: direction of the stretched axis in the segment frame.
    """

    in_plane: np.ndarray
    radial_scale: float
    ovalisation: float
    ovalisation_axis_rad: float


@dataclass(frozen=True)
class Deployment:
    """A deployed stent graft with exact ground truth in the isocenter frame (mm).

    Attributes:
        design: the design deployed.
        params: the parameters it was made with.
        segment_R: ``(n, 3, 3)`` rotations, segment frame -> isocenter frame.
        segment_t: ``(n, 3)`` translations (mm): ``p_iso = R @ p_segment + t``.
        deformations: per-segment non-rigid state.
        marker_local_mm: ``(n, m, 3)`` drifted, deformed marker positions in each
            segment's frame (before the segment pose).
        marker_drift_mm: ``(n, m, 2)`` the realised drift (circumferential, axial), mm.
    """

    design: Design
    params: DeploymentParams
    segment_R: np.ndarray
    segment_t: np.ndarray
    deformations: tuple[SegmentDeformation, ...]
    marker_local_mm: np.ndarray
    marker_drift_mm: np.ndarray
    _slerps: tuple[Slerp, ...] = field(repr=False, default=())

    # ----------------------------------------------------------------- ground truth
    @property
    def marker_positions(self) -> np.ndarray:
        """``(n, m, 3)`` deployed marker centres in the isocenter frame (mm)."""
        return (
            np.einsum("nij,nmj->nmi", self.segment_R, self.marker_local_mm)
            + (self.segment_t[:, None, :])
        )

    @property
    def segment_axes(self) -> np.ndarray:
        """``(n, 3)`` unit axes (segment z) in the isocenter frame."""
        return self.segment_R[:, :, 2]

    def marker_axes(self) -> np.ndarray:
        """``(n, m, 3, 3)`` marker box axes (rows: radial, circumferential, axial), iso."""
        local = self.marker_local_mm
        theta = np.arctan2(local[..., 1], local[..., 0])
        e_r = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=-1)
        e_t = np.stack([-np.sin(theta), np.cos(theta), np.zeros_like(theta)], axis=-1)
        e_z = np.broadcast_to([0.0, 0.0, 1.0], e_r.shape)
        axes_local = np.stack([e_r, e_t, e_z], axis=-2)  # (n, m, 3 rows, 3)
        return np.einsum("nij,nmkj->nmki", self.segment_R, axes_local)

    def deform_design_points(self, points_graft: np.ndarray) -> np.ndarray:
        """Map design (straight, graft frame) points to the deployed graft (iso frame).

        A point belongs to the segment whose height span (margins included for the end
        segments) holds its height, or to the gap between two segments; see the module
        docstring for each case.

        Args:
            points_graft: ``(N, 3)`` points in the graft frame (mm).

        Returns:
            ``(N, 3)`` points in the isocenter frame (mm).
        """
        pts = np.asarray(points_graft, dtype=float)
        design = self.design
        segs = design.segments
        z = pts[:, 2]
        out = np.empty_like(pts)
        owner, gap_f = design.locate_heights(z)
        in_seg = owner >= 0
        for i, seg in enumerate(segs):
            sel = owner == i
            if sel.any():
                local = pts[sel] - [0.0, 0.0, seg.center_height_mm]
                out[sel] = self._segment_to_iso(i, local)
        gap_idx = np.flatnonzero(~in_seg)
        if len(gap_idx):
            gap = -owner[gap_idx] - 1  # gap g joins segments g and g + 1
            for g in np.unique(gap):
                sel = gap_idx[gap == g]
                out[sel] = self._gap_to_iso(int(g), pts[sel], gap_f[sel])
        return out

    def deformed_mesh(self, mesh: StentGraftMesh) -> StentGraftMesh:
        """The mesh (same topology) in its deployed state, isocenter frame (mm).

        Graft and stent vertices follow :meth:`deform_design_points`; each marker solid
        (one box, or its shape's boxes on a shape-coded design) is rebuilt around its
        drifted, deployed centre with the segment's orientation.
        """
        g = mesh.graft
        graft = replace(g, vertices=self.deform_design_points(g.vertices))
        stents = []
        for s in mesh.stents:
            stents.append(
                StentWire(
                    s.segment,
                    self._segment_points(s.segment, s.path),
                    s.moved,
                    self._segment_points(s.segment, s.vertices),
                    s.faces,
                )
            )
        centers = self.marker_positions.reshape(-1, 3)
        axes = self.marker_axes().reshape(-1, 3, 3)
        size = self.design.marker_size_mm
        unit = marker_boxes(np.zeros((1, 3)), size)[0]  # box at the origin, x radial
        # unit corners are expressed along (radial, tangential, axial) = world x, y, z at
        # theta = 0; re-express them in each marker's axes.
        if self.design.plain_markers:
            corners = list(centers[:, None, :] + np.einsum("vk,mkd->mvd", unit, axes))
        else:  # shape-coded: each type's union of boxes (geometry/marker_shapes.py)
            local = local_marker_corners(self.design)
            corners = [centers[k] + local[m.type] @ axes[k] for k, m in enumerate(mesh.markers)]
        markers = tuple(
            MarkerSolid(m.segment, m.type, centers[k], corners[k], m.faces)
            for k, m in enumerate(mesh.markers)
        )
        return StentGraftMesh(mesh.design_name, graft, tuple(stents), markers, mesh.resolution)

    def centerline(self, step_mm: float = 1.0) -> np.ndarray:
        """``(K, 3)`` deployed graft centreline (iso, mm): the design axis every step."""
        z = np.linspace(0.0, self.design.height_mm, round(self.design.height_mm / step_mm) + 1)
        return self.deform_design_points(np.column_stack([np.zeros_like(z), np.zeros_like(z), z]))

    def in_camera(
        self, R_cam_iso: np.ndarray, t_cam_iso: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Segment poses in a camera frame given ``p_cam = R_cam_iso @ p_iso + t_cam_iso``.

        Returns ``(R (n,3,3), t (n,3))`` with ``p_cam = R_i @ p_segment + t_i``.
        """
        R = np.einsum("ij,njk->nik", R_cam_iso, self.segment_R)
        t = self.segment_t @ R_cam_iso.T + t_cam_iso
        return R, t

    # ----------------------------------------------------------------- internals
    def _deform_local(self, i: int, local: np.ndarray) -> np.ndarray:
        out = local.copy()
        out[:, :2] = local[:, :2] @ self.deformations[i].in_plane.T
        return out

    def _segment_to_iso(self, i: int, local: np.ndarray) -> np.ndarray:
        return self._deform_local(i, local) @ self.segment_R[i].T + self.segment_t[i]

    def _segment_points(self, i: int, points_graft: np.ndarray) -> np.ndarray:
        local = points_graft - [0.0, 0.0, self.design.segments[i].center_height_mm]
        return self._segment_to_iso(i, local)

    def _gap_to_iso(self, g: int, pts: np.ndarray, f: np.ndarray) -> np.ndarray:
        segs = self.design.segments
        a, b = segs[g], segs[g + 1]
        p_a = self.segment_R[g] @ [0.0, 0.0, a.height_mm / 2.0] + self.segment_t[g]
        p_b = self.segment_R[g + 1] @ [0.0, 0.0, -b.height_mm / 2.0] + self.segment_t[g + 1]
        chord = np.linalg.norm(p_b - p_a)
        m_a = self.segment_R[g][:, 2] * chord
        m_b = self.segment_R[g + 1][:, 2] * chord
        f2, f3 = f * f, f * f * f
        h00 = 2 * f3 - 3 * f2 + 1
        h10 = f3 - 2 * f2 + f
        h01 = -2 * f3 + 3 * f2
        h11 = f3 - f2
        centre = h00[:, None] * p_a + h10[:, None] * m_a + h01[:, None] * p_b + h11[:, None] * m_b
        R_f = self._slerps[g](f).as_matrix()  # (N, 3, 3)
        D = (1.0 - f)[:, None, None] * self.deformations[g].in_plane + f[:, None, None] * (
            self.deformations[g + 1].in_plane
        )
        xy = np.einsum("nij,nj->ni", D, pts[:, :2])
        ring = np.column_stack([xy, np.zeros(len(pts))])
        return centre + np.einsum("nij,nj->ni", R_f, ring)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _centreline(params: DeploymentParams, length_mm: float) -> tuple[np.ndarray, ...]:
    """The deployment-frame centreline, sampled along its length.

    Returns:
        Arc lengths ``(K,)``, points ``(K, 3)`` and twist-free frames ``(K, 3, 3)``
        (columns x, y, z = tangent).
    """
    n = max(int(length_mm * _CURVE_SAMPLES_PER_MM), 16) + 1
    s = np.linspace(0.0, length_mm, n)
    u = s / length_mm
    bend = np.radians(params.bend_deg) * _smoothstep(u)
    azim = np.radians(params.bend_azimuth_deg + params.bend_plane_turn_deg * u)
    tangent = np.column_stack(
        [np.sin(bend) * np.cos(azim), np.sin(bend) * np.sin(azim), np.cos(bend)]
    )
    # Points: trapezoidal integration of the tangent.
    ds = np.diff(s)[:, None]
    steps = 0.5 * (tangent[1:] + tangent[:-1]) * ds
    points = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
    # Parallel transport of the frame along the tangents (no twist).
    step_rot = rotation_between(tangent[:-1], tangent[1:])
    frames = np.empty((n, 3, 3))
    frames[0] = np.eye(3)
    for k in range(n - 1):
        frames[k + 1] = step_rot[k] @ frames[k]
    return s, points, frames


def _placement_rotation(params: DeploymentParams) -> np.ndarray:
    """Deployment frame -> isocenter frame: z to the head, x (design angle 0) anterior."""
    base = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # columns x,y,z
    roll = Rotation.from_euler("z", params.roll_deg, degrees=True).as_matrix()
    tilt_axis_angle = np.radians(params.tilt_azimuth_deg)
    axis = np.array([-np.sin(tilt_axis_angle), np.cos(tilt_axis_angle), 0.0])
    tilt = Rotation.from_rotvec(axis * np.radians(params.tilt_deg)).as_matrix()
    return tilt @ base @ roll


def deploy(
    design: Design, params: DeploymentParams, rng: np.random.Generator | None = None
) -> Deployment:
    """Deploy ``design`` with ``params``; random per-segment effects drawn from ``rng``.

    ``rng`` may be None only when no random effect is asked for (jitters, ovalisation,
    drift and radial-scale jitter all zero).
    """
    random_asked = any(
        getattr(params, k) > 0.0
        for k in (
            "radial_scale_jitter",
            "ovalisation",
            "marker_drift_mm",
            "marker_drift_axial_mm",
            "marker_drift_circ_deg",
            "segment_tilt_jitter_deg",
            "segment_twist_jitter_deg",
        )
    )
    if random_asked and rng is None:
        raise ValueError("deploy: params ask for random effects, so rng must be given")
    rng = rng if rng is not None else np.random.default_rng(0)
    segs = design.segments
    n = len(segs)

    # Deployed arc length of each segment centre (gaps compressed).
    centres_s = np.empty(n)
    s = 0.0
    for i, seg in enumerate(segs):
        centres_s[i] = s + seg.height_mm / 2.0
        s += seg.height_mm + (design.gaps_mm[i] * params.gap_compression if i < n - 1 else 0.0)
    length = s
    s_grid, points, frames = _centreline(params, length)

    twist = np.radians(params.twist_deg) * centres_s / length
    R_d = np.empty((n, 3, 3))
    t_d = np.empty((n, 3))
    for i in range(n):
        k = np.searchsorted(s_grid, centres_s[i])
        k = int(np.clip(k, 1, len(s_grid) - 1))
        w = (centres_s[i] - s_grid[k - 1]) / (s_grid[k] - s_grid[k - 1])
        t_d[i] = (1 - w) * points[k - 1] + w * points[k]
        frame = Rotation.from_matrix(frames[k - 1 : k + 1])
        F = Slerp([0.0, 1.0], frame)([w]).as_matrix()[0]
        jitter_twist = rng.normal(0.0, np.radians(params.segment_twist_jitter_deg))
        tilt_dir = rng.uniform(0.0, 2 * np.pi)
        tilt_mag = rng.normal(0.0, np.radians(params.segment_tilt_jitter_deg))
        tilt = Rotation.from_rotvec(tilt_mag * np.array([np.cos(tilt_dir), np.sin(tilt_dir), 0.0]))
        spin = Rotation.from_euler("z", twist[i] + jitter_twist)
        R_d[i] = F @ (tilt * spin).as_matrix()

    # Place in the isocenter frame: middle of the segment centres at position_iso_mm.
    R_p = _placement_rotation(params)
    mid = 0.5 * (t_d.min(axis=0) + t_d.max(axis=0)) if n > 1 else t_d[0]
    t_p = np.asarray(params.position_iso_mm, float) - R_p @ mid
    segment_R = np.einsum("ij,njk->nik", R_p, R_d)
    segment_t = t_d @ R_p.T + t_p

    deformations = []
    for _ in range(n):
        scale = params.radial_scale * (1.0 + rng.normal(0.0, params.radial_scale_jitter))
        e = rng.uniform(-params.ovalisation, params.ovalisation)
        phi = rng.uniform(0.0, np.pi)
        c, s_ = np.cos(phi), np.sin(phi)
        rot = np.array([[c, -s_], [s_, c]])
        in_plane = scale * rot @ np.diag([1.0 + e, 1.0 - e]) @ rot.T
        deformations.append(SegmentDeformation(in_plane, float(scale), float(e), float(phi)))

    # Markers: design positions, drifted along the surface, then deformed in-plane.
    m = len(design.markers)
    drift = np.zeros((n, m, 2))  # (circumferential arc, axial), mm
    iso = rng.normal(0.0, params.marker_drift_mm, size=(n, m, 2)) if params.marker_drift_mm else 0.0
    circ = (
        rng.normal(0.0, np.radians(params.marker_drift_circ_deg), size=(n, m))
        if params.marker_drift_circ_deg
        else np.zeros((n, m))
    )
    axial = (
        rng.normal(0.0, params.marker_drift_axial_mm, size=(n, m))
        if params.marker_drift_axial_mm
        else np.zeros((n, m))
    )
    local = np.empty((n, m, 3))
    for i, seg in enumerate(segs):
        ref = design.segment_markers_local(i)
        r = np.hypot(ref[:, 0], ref[:, 1])
        drift[i, :, 0] = circ[i] * r
        drift[i, :, 1] = axial[i]
        drift[i] += iso[i] if params.marker_drift_mm else 0.0
        theta = np.arctan2(ref[:, 1], ref[:, 0]) + drift[i, :, 0] / r
        h = ref[:, 2] + drift[i, :, 1]
        r_new = design.graft_radius(seg.center_height_mm + h)
        pts = np.column_stack([r_new * np.cos(theta), r_new * np.sin(theta), h])
        pts[:, :2] = pts[:, :2] @ deformations[i].in_plane.T
        local[i] = pts

    slerps = tuple(
        Slerp([0.0, 1.0], Rotation.from_matrix(segment_R[g : g + 2])) for g in range(n - 1)
    )
    return Deployment(
        design=design,
        params=params,
        segment_R=segment_R,
        segment_t=segment_t,
        deformations=tuple(deformations),
        marker_local_mm=local,
        marker_drift_mm=drift,
        _slerps=slerps,
    )


__all__ = [
    "DEPLOYMENT_PRESETS",
    "HARSH_DRIFT_MM",
    "PAPER_DRIFT_AXIAL_MM",
    "PAPER_DRIFT_CIRC_DEG",
    "Deployment",
    "DeploymentParams",
    "SegmentDeformation",
    "deploy",
]
