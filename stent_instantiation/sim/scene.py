"""A simulated FEVAR scene: a deployed graft, its distractors and devices, in the patient.

A scene is everything that stays put while the C-arm turns: the deployed stent graft
(:mod:`stent_instantiation.sim.deployment`), the extra commercial gold markers around
fenestrations and scallops (distractors, as on the paper's graft S2), and an optional
delivery catheter. Everything is in the isocenter (patient, LPS) frame, mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stent_instantiation.geometry.design import Design
from stent_instantiation.geometry.mesh import StentGraftMesh, build_mesh
from stent_instantiation.sim.deployment import Deployment, DeploymentParams, deploy

#: Size of a commercial distractor marker (axial, circumferential, radial), mm.
DISTRACTOR_SIZE_MM = (1.5, 1.5, 0.3)
#: Shape of a commercial distractor marker: a flat square "dot" (one box of
#: :data:`DISTRACTOR_SIZE_MM`, the gold marker sewn at a fenestration's rim). Its shape
#: class is that of ``"dot"``; it is thinner (0.3 mm) than a design's dot (0.5 mm), so
#: fainter in the image.
DISTRACTOR_SHAPE = "dot"
#: Catheter radius (6 Fr = 2 mm outer diameter), mm.
CATHETER_RADIUS_MM = 1.0


@dataclass(frozen=True)
class SceneOptions:
    """What a scene holds beyond the graft.

    Attributes:
        deployment_preset: ``"rigid"``, ``"mild"`` or ``"paper"`` (DeploymentParams.random).
        distractors: add commercial gold markers around every fenestration and scallop.
        catheter: add a delivery catheter running up the graft's lumen.
    """

    deployment_preset: str = "paper"
    distractors: bool = False
    catheter: bool = False


@dataclass(frozen=True)
class Scene:
    """One deployed graft with its surroundings (isocenter frame, mm).

    Attributes:
        design: the design.
        deployment: the deployed graft with exact ground truth.
        mesh: the deployed ground-truth mesh (graft, stents, markers).
        distractor_positions: ``(k, 3)`` centres of distractor markers.
        distractor_axes: ``(k, 3, 3)`` their box axes (rows: radial, circumferential,
            axial).
        distractor_names: which hole each distractor marks.
        catheter_path: ``(p, 3)`` catheter centreline, or ``(0, 3)`` when absent.
    """

    design: Design
    deployment: Deployment
    mesh: StentGraftMesh
    distractor_positions: np.ndarray
    distractor_axes: np.ndarray
    distractor_names: tuple[str, ...]
    catheter_path: np.ndarray


def _distractors_design(design: Design) -> tuple[np.ndarray, list[str]]:
    """Distractor centres in the graft frame, on the graft surface, with their hole names.

    Four on each fenestration's rim (around its edge, 1 mm outside), three along a
    scallop's edge.
    """
    points, names = [], []
    for hole in design.holes:
        if hole.kind == "fenestration":
            phis = np.radians([0.0, 90.0, 180.0, 270.0])
        else:
            phis = np.radians([200.0, 270.0, 340.0])
        a, b = hole.semi_width_mm + 1.0, hole.semi_height_mm + 1.0
        s, w = a * np.cos(phis), b * np.sin(phis)
        z = hole.center_height_mm + w
        r = design.graft_radius(z)
        theta = hole.center_angle_rad + s / r
        points.append(np.column_stack([r * np.cos(theta), r * np.sin(theta), z]))
        names += [hole.name] * len(phis)
    if not points:
        return np.zeros((0, 3)), []
    return np.concatenate(points), names


def _surface_axes(points_graft: np.ndarray) -> np.ndarray:
    """``(k, 3, 3)`` box axes (rows radial, circumferential, axial) of surface points."""
    theta = np.arctan2(points_graft[:, 1], points_graft[:, 0])
    e_r = np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)])
    e_t = np.column_stack([-np.sin(theta), np.cos(theta), np.zeros_like(theta)])
    e_z = np.tile([0.0, 0.0, 1.0], (len(theta), 1))
    return np.stack([e_r, e_t, e_z], axis=1)


def make_scene(
    design: Design,
    rng: np.random.Generator,
    options: SceneOptions | None = None,
    params: DeploymentParams | None = None,
    reference_mesh: StentGraftMesh | None = None,
) -> Scene:
    """Deploy ``design`` and add distractors and devices.

    Args:
        design: the stent graft design.
        rng: random generator (deployment, drift, placement).
        options: what to add (default :class:`SceneOptions`).
        params: deployment parameters; default drawn from ``options.deployment_preset``.
        reference_mesh: the design's reference mesh, to avoid rebuilding it per scene.
    """
    options = options or SceneOptions()
    if params is None:
        params = DeploymentParams.random(rng, options.deployment_preset)
    deployment = deploy(design, params, rng)
    mesh = deployment.deformed_mesh(reference_mesh or build_mesh(design))

    if options.distractors:
        pts_design, names = _distractors_design(design)
        positions = deployment.deform_design_points(pts_design)
        # Orient each with the local surface: push the design axes through the map.
        eps = 0.5
        axes_design = _surface_axes(pts_design)
        axes = np.empty_like(axes_design)
        for k in range(3):
            tip = deployment.deform_design_points(pts_design + eps * axes_design[:, k])
            vec = tip - positions
            axes[:, k] = vec / np.linalg.norm(vec, axis=1, keepdims=True)
        # Re-orthonormalise (the map is locally a rotation up to small strain).
        u, _, vt = np.linalg.svd(axes)
        axes = u @ vt
    else:
        positions, axes, names = np.zeros((0, 3)), np.zeros((0, 3, 3)), []

    if options.catheter:
        centre = deployment.centerline(step_mm=2.0)
        axis0 = deployment.segment_axes[0]
        below = centre[0] - axis0 * np.linspace(120.0, 2.0, 60)[:, None]
        path = np.vstack([below, centre[: int(0.7 * len(centre))]])
        # Off the axis, resting against the wall on a random side.
        side = rng.normal(size=3)
        side -= side.dot(axis0) * axis0
        side /= np.linalg.norm(side)
        radius = float(design.graft_radius(0.0)) * 0.5
        path = path + side * radius
    else:
        path = np.zeros((0, 3))
    return Scene(design, deployment, mesh, positions, axes, tuple(names), path)
