"""A fluoroscopy stream: one deployed graft, one C-arm, frames at a frame rate, with motion.

A :class:`FluoroStream` draws ONE scene (a deployed graft with its surroundings, see
:mod:`stent_instantiation.sim.scene`) from its seed and renders it at times
``t_k = k / fps`` (seconds from the start of the stream) with the existing
:class:`~stent_instantiation.sim.simulator.Simulator`. Between frames the graft moves
slowly, as in a live sequence:

- **respiratory motion**: a sinusoid of period ``respiratory_period_s`` (≈ 4 s) and a
  peak displacement of a few mm along ``respiratory_direction`` (mostly cranio-caudal,
  patient z), with a small in-phase rotation about the patient's left-right axis;
- **cardiac motion**: a smaller sinusoid (≈ 0.4 mm, ≈ 0.8 s) along
  ``cardiac_direction`` (the aorta's pulsatile displacement, mostly antero-posterior);
- optionally a **slow C-arm rotation**: the primary and secondary angles change at a
  constant rate (degrees per second).

The motion is a rigid transform of the whole scene in the patient (isocenter, LPS) frame
about the graft's centre: ``p(t) = R(t) @ (p - c) + c + d(t)``, which :func:`move_scene`
applies to the deployment, the mesh, the distractors and the catheter (a :class:`Scene`
is immutable; the simulator renders whatever scene it is given, so no rendering code is
repeated here). The patient background stays still between frames (the spine, which
dominates it, does not move with breathing); quantum noise is new in every frame.

Every random choice comes from the stream's seed through :class:`numpy.random.SeedSequence`
children (scene, motion phases, background, one per frame), so frame ``k`` is the same
whether it is rendered alone or in a sequence. Lengths in mm, angles in degrees in the
parameters (radians inside), times in seconds.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from stent_instantiation.geometry.carm import CArm
from stent_instantiation.geometry.design import Design
from stent_instantiation.geometry.mesh import MarkerSolid, StentGraftMesh, StentWire
from stent_instantiation.sim.background import Background, BackgroundBank
from stent_instantiation.sim.scene import Scene, SceneOptions
from stent_instantiation.sim.simulator import Frame, RenderOptions, Simulator

__all__ = [
    "DEFAULT_FPS",
    "FluoroStream",
    "MotionParams",
    "RigidMotion",
    "StreamFrame",
    "move_scene",
]

#: Default frame rate of a stream (frames per second): a common pulsed-fluoroscopy rate.
DEFAULT_FPS = 15.0

# SeedSequence spawn keys of the stream's random streams.
_KEY_SCENE, _KEY_PHASES, _KEY_BACKGROUND, _KEY_FRAME = 0, 1, 2, 3


def _unit(vector: tuple[float, float, float], name: str) -> np.ndarray:
    v = np.asarray(vector, dtype=float)
    n = float(np.linalg.norm(v)) if v.shape == (3,) else 0.0
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError(f"MotionParams.{name} must be a non-zero finite 3-vector, got {vector!r}")
    return v / n


@dataclass(frozen=True)
class MotionParams:
    """Motion of the graft between frames (patient/isocenter frame, DICOM LPS).

    Attributes:
        respiratory_amplitude_mm: peak displacement of the respiratory sinusoid (half the
            peak-to-peak excursion), mm.
        respiratory_period_s: breathing period, s.
        respiratory_direction: ``(3,)`` direction of the respiratory displacement in the
            patient frame (normalised on use): mostly cranio-caudal (z), a little
            antero-posterior (y).
        respiratory_rotation_deg: peak rotation about the patient's left-right axis (x)
            through the graft centre, in phase with the displacement, degrees.
        cardiac_amplitude_mm: peak displacement of the cardiac sinusoid, mm.
        cardiac_period_s: heart period, s (0.8 s = 75 beats per minute).
        cardiac_direction: ``(3,)`` direction of the cardiac displacement (normalised).
        primary_rate_deg_per_s: rate of change of the C-arm's primary angle (LAO +), deg/s.
        secondary_rate_deg_per_s: rate of change of the secondary angle (CRAN +), deg/s.
        respiratory_phase_rad: phase of the respiratory sinusoid at ``t = 0``; None draws
            it uniformly from the stream's seed.
        cardiac_phase_rad: the same for the cardiac sinusoid.
    """

    respiratory_amplitude_mm: float = 2.5
    respiratory_period_s: float = 4.0
    respiratory_direction: tuple[float, float, float] = (0.0, 0.25, 1.0)
    respiratory_rotation_deg: float = 0.5
    cardiac_amplitude_mm: float = 0.4
    cardiac_period_s: float = 0.8
    cardiac_direction: tuple[float, float, float] = (0.3, 1.0, 0.2)
    primary_rate_deg_per_s: float = 0.0
    secondary_rate_deg_per_s: float = 0.0
    respiratory_phase_rad: float | None = None
    cardiac_phase_rad: float | None = None

    def __post_init__(self) -> None:
        for name in (
            "respiratory_amplitude_mm",
            "respiratory_rotation_deg",
            "cardiac_amplitude_mm",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"MotionParams.{name} must be >= 0, got {value!r}")
        for name in ("respiratory_period_s", "cardiac_period_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"MotionParams.{name} must be > 0, got {value!r}")
        for name in ("primary_rate_deg_per_s", "secondary_rate_deg_per_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"MotionParams.{name} must be finite, got {getattr(self, name)!r}")
        _unit(self.respiratory_direction, "respiratory_direction")
        _unit(self.cardiac_direction, "cardiac_direction")

    @classmethod
    def still(cls) -> MotionParams:
        """No motion at all (every frame shows the same geometry; only the noise differs)."""
        return cls(
            respiratory_amplitude_mm=0.0, respiratory_rotation_deg=0.0, cardiac_amplitude_mm=0.0
        )


@dataclass(frozen=True)
class RigidMotion:
    """A rigid motion of the scene in the patient frame: ``p' = R @ p + t``.

    Attributes:
        R: ``(3, 3)`` rotation.
        t_mm: ``(3,)`` translation, mm.
        displacement_mm: ``(3,)`` displacement of the graft centre (the pivot), mm.
        rotation_deg: the rotation angle about the patient's x axis, degrees.
    """

    R: np.ndarray
    t_mm: np.ndarray
    displacement_mm: np.ndarray
    rotation_deg: float

    def apply(self, points_mm: np.ndarray) -> np.ndarray:
        """``(..., 3)`` points moved by the motion (mm)."""
        return np.asarray(points_mm, dtype=float) @ self.R.T + self.t_mm

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values."""
        return {
            "R": self.R.tolist(),
            "t_mm": self.t_mm.tolist(),
            "displacement_mm": self.displacement_mm.tolist(),
            "rotation_deg": self.rotation_deg,
        }


def move_scene(scene: Scene, R: np.ndarray, t_mm: np.ndarray) -> Scene:
    """The scene moved rigidly in the patient frame, ``p' = R @ p + t_mm``.

    The deployment's segment poses (so its markers, axes, gaps and centreline), every mesh
    part, the distractors (centres and box axes) and the catheter path move; the in-segment
    deformation (drift, ovalisation, radial scale) is unchanged. The deployment's
    ``params.position_iso_mm`` is left as it was drawn (it describes the unmoved
    placement).

    Args:
        scene: the scene (isocenter frame, mm).
        R: ``(3, 3)`` rotation.
        t_mm: ``(3,)`` translation, mm.

    Returns:
        A new :class:`Scene`; ``scene`` is not modified.
    """
    R = np.asarray(R, dtype=float)
    t = np.asarray(t_mm, dtype=float)
    if R.shape != (3, 3) or t.shape != (3,):
        raise ValueError(f"move_scene: R must be (3, 3) and t_mm (3,), got {R.shape}, {t.shape}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) <= 0.0:
        raise ValueError("move_scene: R must be a rotation matrix")

    def move(points: np.ndarray) -> np.ndarray:
        return points @ R.T + t

    dep = scene.deployment
    seg_R = np.einsum("ij,njk->nik", R, dep.segment_R)
    slerps = tuple(
        Slerp([0.0, 1.0], Rotation.from_matrix(seg_R[g : g + 2])) for g in range(len(seg_R) - 1)
    )
    deployment = replace(dep, segment_R=seg_R, segment_t=move(dep.segment_t), _slerps=slerps)

    mesh = scene.mesh
    moved_mesh = StentGraftMesh(
        mesh.design_name,
        replace(mesh.graft, vertices=move(mesh.graft.vertices)),
        tuple(
            StentWire(s.segment, move(s.path), s.moved, move(s.vertices), s.faces)
            for s in mesh.stents
        ),
        tuple(
            MarkerSolid(m.segment, m.type, move(m.center), move(m.vertices), m.faces)
            for m in mesh.markers
        ),
        mesh.resolution,
    )
    return replace(
        scene,
        deployment=deployment,
        mesh=moved_mesh,
        distractor_positions=move(scene.distractor_positions),
        # rows are the box axes (radial, circumferential, axial): rotate each row
        distractor_axes=scene.distractor_axes @ R.T,
        catheter_path=move(scene.catheter_path),
    )


@dataclass(frozen=True)
class StreamFrame:
    """One frame of a stream.

    Attributes:
        index: frame number ``k`` from 0.
        time_s: time from the start of the stream, ``k / fps`` seconds.
        frame: the simulated frame (image ``(H, W)`` uint16 and ground truth in the X-ray
            source frame, mm and pixels); its ``view_index`` is ``index``.
        view: the C-arm at this frame (angles change with the C-arm rates).
        motion: the rigid motion of the scene from the stream's base scene (patient frame).
        scene: the moved scene that was rendered (isocenter frame, mm).
    """

    index: int
    time_s: float
    frame: Frame
    view: CArm
    motion: RigidMotion
    scene: Scene = field(repr=False)

    def ground_truth(self, design_name: str = "") -> dict[str, Any]:
        """The simulator's per-frame JSON plus a ``stream`` entry (index, time, motion)."""
        doc = self.frame.ground_truth(design_name=design_name)
        doc["stream"] = {
            "index": self.index,
            "time_s": self.time_s,
            "motion": self.motion.to_dict(),
        }
        return doc


class _StreamSimulator(Simulator):
    """A simulator whose patient background is the same in every frame of one view.

    The background is drawn from a fixed seed for each requested view (the last one is
    cached), so the anatomy does not jump between frames; everything else (noise) still
    comes from the per-frame generator.
    """

    def __init__(self, *args: Any, background_seed: np.random.SeedSequence, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._background_seed = background_seed
        self._cached: tuple[tuple[float, float], Background | None] | None = None

    def background(self, view: CArm, rng: np.random.Generator) -> Background | None:
        """The still background of ``view`` (``rng`` is not used)."""
        key = (view.primary_angle_deg, view.secondary_angle_deg)
        if self._cached is None or self._cached[0] != key:
            fixed = np.random.default_rng(self._background_seed)
            self._cached = (key, super().background(view, fixed))
        return self._cached[1]


class FluoroStream:
    """Frames of one deployed graft seen by one C-arm at ``fps`` frames per second.

    Args:
        design: the stent graft design.
        carm: the C-arm (its angles are the view at ``t = 0``).
        scene_options: what the scene holds (default :class:`SceneOptions`: paper preset).
        render_options: image formation (default :class:`RenderOptions`). Its
            ``motion_px`` blur has a random direction per frame, unrelated to the stream's
            motion; leave it at 0 for streams.
        fps: frame rate, frames per second (> 0).
        motion: the motion model (default :class:`MotionParams`).
        seed: the seed of every random choice (recorded in :meth:`parameters`).
        bank: background bank (default: the shipped one, loaded on first use).

    Raises:
        ValueError: ``fps`` not > 0; CArmError when the C-arm rates move an angle out of its
            range (raised by the frame that would need it).
    """

    def __init__(
        self,
        design: Design,
        carm: CArm,
        scene_options: SceneOptions | None = None,
        render_options: RenderOptions | None = None,
        fps: float = DEFAULT_FPS,
        motion: MotionParams | None = None,
        seed: int = 0,
        bank: BackgroundBank | None = None,
    ) -> None:
        if not (math.isfinite(fps) and fps > 0.0):
            raise ValueError(f"fps must be > 0, got {fps!r}")
        self.design = design
        self.carm = carm
        self.fps = float(fps)
        self.motion = motion or MotionParams()
        self.seed = int(seed)
        self.simulator = _StreamSimulator(
            design,
            carm,
            scene_options,
            render_options,
            bank,
            background_seed=self._seed_sequence(_KEY_BACKGROUND),
        )
        self.base_scene: Scene = self.simulator.scene(self._rng(_KEY_SCENE))
        phases = self._rng(_KEY_PHASES).uniform(0.0, 2.0 * math.pi, size=2)
        m = self.motion
        self.respiratory_phase_rad = (
            float(phases[0]) if m.respiratory_phase_rad is None else float(m.respiratory_phase_rad)
        )
        self.cardiac_phase_rad = (
            float(phases[1]) if m.cardiac_phase_rad is None else float(m.cardiac_phase_rad)
        )
        #: ``(3,)`` the pivot of the motion: the centre of the segment centres (iso, mm).
        self.pivot_mm = self.base_scene.deployment.segment_t.mean(axis=0)

    # -------------------------------------------------------------- randomness
    def _seed_sequence(self, *key: int) -> np.random.SeedSequence:
        return np.random.SeedSequence(self.seed, spawn_key=key)

    def _rng(self, *key: int) -> np.random.Generator:
        return np.random.default_rng(self._seed_sequence(*key))

    # -------------------------------------------------------------- model
    def time_s(self, index: int) -> float:
        """Time of frame ``index`` from the start of the stream, ``index / fps`` seconds."""
        return index / self.fps

    def motion_at(self, time_s: float) -> RigidMotion:
        """The rigid motion of the scene at ``time_s`` seconds (patient frame, mm)."""
        m = self.motion
        resp = math.sin(
            2.0 * math.pi * time_s / m.respiratory_period_s + self.respiratory_phase_rad
        )
        card = math.sin(2.0 * math.pi * time_s / m.cardiac_period_s + self.cardiac_phase_rad)
        d = m.respiratory_amplitude_mm * resp * _unit(m.respiratory_direction, "")
        d = d + m.cardiac_amplitude_mm * card * _unit(m.cardiac_direction, "")
        angle_deg = m.respiratory_rotation_deg * resp
        R = Rotation.from_euler("x", angle_deg, degrees=True).as_matrix()
        c = self.pivot_mm
        return RigidMotion(R=R, t_mm=c + d - R @ c, displacement_mm=d, rotation_deg=angle_deg)

    def view_at(self, time_s: float) -> CArm:
        """The C-arm at ``time_s`` (angles moved by the rates; the C-arm itself when 0)."""
        m = self.motion
        if m.primary_rate_deg_per_s == 0.0 and m.secondary_rate_deg_per_s == 0.0:
            return self.carm
        return self.carm.with_angles(
            self.carm.primary_angle_deg + m.primary_rate_deg_per_s * time_s,
            self.carm.secondary_angle_deg + m.secondary_rate_deg_per_s * time_s,
        )

    # -------------------------------------------------------------- frames
    def frame(self, index: int) -> StreamFrame:
        """Render frame ``index`` (>= 0); deterministic for a given seed."""
        if index < 0:
            raise ValueError(f"frame index must be >= 0, got {index}")
        t = self.time_s(index)
        motion = self.motion_at(t)
        scene = move_scene(self.base_scene, motion.R, motion.t_mm)
        view = self.view_at(t)
        frame = self.simulator.render(
            scene, view, self._rng(_KEY_FRAME, index), scene_index=0, view_index=index
        )
        return StreamFrame(
            index=index, time_s=t, frame=frame, view=view, motion=motion, scene=scene
        )

    def frames(self, n_frames: int, start: int = 0) -> Iterator[StreamFrame]:
        """Frames ``start .. start + n_frames - 1`` in order."""
        if n_frames < 0:
            raise ValueError(f"n_frames must be >= 0, got {n_frames}")
        for k in range(start, start + n_frames):
            yield self.frame(k)

    def parameters(self) -> dict[str, Any]:
        """The generator parameters as plain JSON-able values (seed, rates, options)."""
        return {
            "generator": "stent_instantiation.sim.stream.FluoroStream",
            "seed": self.seed,
            "fps": self.fps,
            "design": self.design.name,
            "carm": self.carm.to_dict(),
            "motion": asdict(self.motion),
            "respiratory_phase_rad": self.respiratory_phase_rad,
            "cardiac_phase_rad": self.cardiac_phase_rad,
            "pivot_mm": self.pivot_mm.tolist(),
            "scene_options": asdict(self.simulator.scene_options),
            "render_options": asdict(self.simulator.render_options),
            "deployment_params": asdict(self.base_scene.deployment.params),
        }
