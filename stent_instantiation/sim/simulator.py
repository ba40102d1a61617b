"""Simulated fluoroscopy frames with exact ground truth, as arrays or as files.

:class:`Simulator` turns a :class:`~stent_instantiation.sim.scene.Scene` (a deployed graft
in the patient) and a C-arm view into a :class:`Frame`: the 16-bit image, a per-pixel
label mask, and the ground truth in the X-ray source frame (markers with their segment,
type, pixel centre and 3D position; distractors; segment poses). Training code calls
:meth:`Simulator.frames` to generate data on the fly; ``stent-instantiation simulate``
writes them with :func:`write_dataset` in the layout of DESIGN.md.

Label mask values: 0 background; ``1 + segment * n_types + type`` for a stent marker;
``DISTRACTOR_LABEL_BASE + k`` for distractor ``k``. A pixel is a marker pixel when the
marker's chord length averaged over the pixel is > 0.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import cv2
import numpy as np

from stent_instantiation.geometry.carm import CArm, project_points
from stent_instantiation.geometry.design import Design
from stent_instantiation.geometry.marker_shapes import shape_parts
from stent_instantiation.geometry.mesh import StentGraftMesh, build_mesh, export_mesh
from stent_instantiation.progress import progress
from stent_instantiation.sim import xray
from stent_instantiation.sim.anatomy_texture import TextureOptions, add_anatomy_texture, vary_window
from stent_instantiation.sim.background import Background, BackgroundBank
from stent_instantiation.sim.clutter import (
    ClutterOptions,
    SceneClutter,
    apply_detector_artefacts,
    draw_scene_clutter,
)
from stent_instantiation.sim.procedural import procedural_background
from stent_instantiation.sim.radiograph_bank import RadiographBank
from stent_instantiation.sim.scene import (
    CATHETER_RADIUS_MM,
    DISTRACTOR_SIZE_MM,
    Scene,
    SceneOptions,
    make_scene,
)

#: First label value of distractor markers in the label mask.
DISTRACTOR_LABEL_BASE = 1000
#: Format version of the per-frame JSON.
FRAME_FORMAT_VERSION = 1
#: What :attr:`RenderOptions.marker_form` may be.
MARKER_FORMS = ("design", "sphere", "cylinder")
#: What :attr:`RenderOptions.background` may be: the CT bank, procedural anatomy, none,
#: or a real radiograph (:mod:`stent_instantiation.sim.radiograph_bank`: held out, for
#: evaluation only).
BACKGROUND_KINDS = ("bank", "procedural", "none", "radiograph")


@dataclass(frozen=True)
class RenderOptions:
    """Image formation choices (the physics itself is in :mod:`stent_instantiation.sim.xray`).

    Attributes:
        quanta_behind_patient: mean detected quanta per pixel behind the patient (the
            dose, held by automatic exposure control as on a real C-arm; a low-dose
            fluoroscopy frame has a few hundred); with no background it is the flat-field
            count.
        background: ``"bank"`` (real-anatomy projections), ``"procedural"``, ``"none"``
            or ``"radiograph"`` (a real radiograph's texture; the held-out evaluation set).
        texture: add random vessels, dots and mottle to the background
            (:func:`~stent_instantiation.sim.anatomy_texture.add_anatomy_texture`; training
            data); None for none.
        window_gain: scale the background's contrast about its median by a factor drawn
            log-uniformly in this range
            (:func:`~stent_instantiation.sim.anatomy_texture.vary_window`); None for none.
        clutter: devices, calcified plaque, contrast-filled branch vessels and detector /
            display artefacts drawn per frame
            (:class:`~stent_instantiation.sim.clutter.ClutterOptions`; training data);
            None for none. Clutter objects keep 4 mm away from the stent markers and
            distractors; their boxes are labelled ``>=``
            :data:`~stent_instantiation.sim.clutter.CLUTTER_LABEL_BASE` in the label mask.
        motion_px: length of the image-plane motion during the exposure (px), in a random
            direction; 0 for none.
        noise: add quantum noise (False: the noise-free expected image).
        contrast: fill the aorta with iodinated contrast (where the background knows the
            aorta: the real-anatomy bank and the "phantom" procedural background).
        marker_material: material of the stent markers.
        wire_material: material of the stent wires.
        marker_form: how the stent markers are drawn: ``"design"`` (the design's marker
            shapes, as boxes), ``"sphere"`` (each marker a ball of diameter
            ``marker_diameter_mm`` at its centre) or ``"cylinder"`` (a solid cylinder of
            diameter ``marker_diameter_mm`` and length ``marker_length_mm`` along the
            marker's axial axis, centred on it). Labels are ``1 + index`` in every form;
            distractors stay boxes.
        marker_diameter_mm: ball / cylinder diameter (mm, 0.3 to 5) for the
            ``"sphere"`` and ``"cylinder"`` forms.
        marker_length_mm: cylinder length (mm, 0.3 to 10) for the ``"cylinder"`` form.
    """

    quanta_behind_patient: float | None = 400.0
    background: str = "bank"
    texture: TextureOptions | None = None
    window_gain: tuple[float, float] | None = None
    clutter: ClutterOptions | None = None
    motion_px: float = 0.0
    noise: bool = True
    contrast: bool = False
    marker_material: str = "gold"
    wire_material: str = "nitinol"
    marker_form: str = "design"
    marker_diameter_mm: float = 1.0
    marker_length_mm: float = 2.0

    def __post_init__(self) -> None:
        if self.marker_form not in MARKER_FORMS:
            raise ValueError(
                f"RenderOptions.marker_form must be one of {', '.join(MARKER_FORMS)}, "
                f"got {self.marker_form!r}"
            )
        for name, hi in (("marker_diameter_mm", 5.0), ("marker_length_mm", 10.0)):
            x = getattr(self, name)
            if not (isinstance(x, int | float) and math.isfinite(x) and 0.3 <= x <= hi):
                raise ValueError(f"RenderOptions.{name} must be in [0.3, {hi:g}] mm, got {x!r}")
        if self.background not in BACKGROUND_KINDS:
            raise ValueError(
                f"RenderOptions.background must be one of {', '.join(BACKGROUND_KINDS)}, "
                f"got {self.background!r}"
            )
        if not (math.isfinite(self.motion_px) and self.motion_px >= 0.0):
            raise ValueError(f"RenderOptions.motion_px must be >= 0, got {self.motion_px!r}")
        q = self.quanta_behind_patient
        if q is not None and not (math.isfinite(q) and q > 0):
            raise ValueError(f"RenderOptions.quanta_behind_patient must be > 0, got {q!r}")


@dataclass(frozen=True)
class Frame:
    """One simulated frame and its ground truth (X-ray source frame, mm, pixels).

    Attributes:
        image: ``(H, W)`` uint16 image (brighter = more attenuation).
        label_mask: ``(H, W)`` uint16 labels (module docstring).
        carm: the view's C-arm geometry.
        marker_segment: ``(N,)`` segment of each stent marker.
        marker_type: ``(N,)`` type of each stent marker.
        marker_uv: ``(N, 2)`` exact pixel centre of each marker's 3D centre.
        marker_position_mm: ``(N, 3)`` 3D marker centres, X-ray source frame.
        distractor_uv: ``(K, 2)`` distractor pixel centres.
        distractor_position_mm: ``(K, 3)`` distractor 3D centres.
        distractor_names: the hole each distractor marks.
        segment_R: ``(n, 3, 3)`` segment poses, ``p_camera = R @ p_segment + t``.
        segment_t: ``(n, 3)`` (mm).
        camera_from_isocenter: ``(R, t)`` of the view.
        motion_px: ``(2,)`` image-plane displacement during the exposure (px).
        scene_index: which scene (deployment) the frame shows.
        view_index: which view of that scene.
    """

    image: np.ndarray
    label_mask: np.ndarray
    carm: CArm
    marker_segment: np.ndarray
    marker_type: np.ndarray
    marker_uv: np.ndarray
    marker_position_mm: np.ndarray
    distractor_uv: np.ndarray
    distractor_position_mm: np.ndarray
    distractor_names: tuple[str, ...]
    segment_R: np.ndarray
    segment_t: np.ndarray
    camera_from_isocenter: tuple[np.ndarray, np.ndarray]
    motion_px: np.ndarray
    scene_index: int = 0
    view_index: int = 0
    extras: dict[str, Any] = field(default_factory=dict, repr=False)

    def ground_truth(self, mesh_file: str | None = None, design_name: str = "") -> dict:
        """The per-frame JSON document (DESIGN.md, ``simulate`` contract)."""
        R_ci, t_ci = self.camera_from_isocenter
        return {
            "format_version": FRAME_FORMAT_VERSION,
            "design": design_name,
            "scene": self.scene_index,
            "view": self.view_index,
            "carm": self.carm.to_dict(),
            "view_angles_deg": {
                "primary": self.carm.primary_angle_deg,
                "secondary": self.carm.secondary_angle_deg,
            },
            "frame_id": "xray_source",
            "motion_px": self.motion_px.tolist(),
            "markers": [
                {
                    "segment": int(s),
                    "type": int(t),
                    "u": float(uv[0]),
                    "v": float(uv[1]),
                    "position_mm": p.tolist(),
                    "label": int(1 + s * self._n_types + t),
                }
                for s, t, uv, p in zip(
                    self.marker_segment,
                    self.marker_type,
                    self.marker_uv,
                    self.marker_position_mm,
                    strict=True,
                )
            ],
            "distractors": [
                {
                    "hole": name,
                    "u": float(uv[0]),
                    "v": float(uv[1]),
                    "position_mm": p.tolist(),
                    "label": DISTRACTOR_LABEL_BASE + k,
                }
                for k, (name, uv, p) in enumerate(
                    zip(
                        self.distractor_names,
                        self.distractor_uv,
                        self.distractor_position_mm,
                        strict=True,
                    )
                )
            ],
            "segments": [
                {"index": i, "R": self.segment_R[i].tolist(), "t_mm": self.segment_t[i].tolist()}
                for i in range(len(self.segment_R))
            ],
            "camera_from_isocenter": {"R": R_ci.tolist(), "t_mm": t_ci.tolist()},
            "mesh": {"file": mesh_file, "frame": "carm_isocenter"} if mesh_file else None,
            "label_mask": {
                "background": 0,
                "marker": "1 + segment * n_types + type",
                "n_types": self._n_types,
                "distractor_base": DISTRACTOR_LABEL_BASE,
            },
        }

    @property
    def _n_types(self) -> int:
        return int(self.marker_type.max()) + 1 if len(self.marker_type) else 0


def _shaped_boxes(
    design: Design,
    centers: np.ndarray,
    axes: np.ndarray,
    labels: np.ndarray,
    material: str,
) -> xray.Boxes:
    """The boxes of shaped markers, every box of a marker carrying that marker's label.

    Args:
        design: the design (marker shapes and sizes by type).
        centers: ``(N, 3)`` marker centres (mm), markers in (segment, type) order.
        axes: ``(N, 3, 3)`` marker axes, rows radial, circumferential, axial.
        labels: ``(N,)`` label of each marker.
        material: marker material.
    """
    n_types = len(design.markers)
    parts = [
        shape_parts(m.shape, design.marker_shape_size(j)) for j, m in enumerate(design.markers)
    ]
    c_all, a_all, h_all, l_all = [], [], [], []
    for k in range(len(centers)):
        offsets, halves = parts[k % n_types]
        # local (axial, circ, radial) -> marker axes rows (radial, circ, axial)
        c_all.append(centers[k] + offsets[:, ::-1] @ axes[k])
        a_all.append(np.repeat(axes[k][None], len(offsets), axis=0))
        h_all.append(halves[:, ::-1])
        l_all.append(np.full(len(offsets), labels[k]))
    return xray.Boxes(
        np.concatenate(c_all),
        np.concatenate(a_all),
        np.ascontiguousarray(np.concatenate(h_all)),
        material,
        np.concatenate(l_all),
    )


def _with_clutter_maps(
    background: Background | None,
    iodine: np.ndarray | None,
    clutter: SceneClutter,
    view: CArm,
) -> tuple[Background | None, np.ndarray | None]:
    """The background with the clutter's plaque (bone) and the iodine with its vessels."""
    if clutter.bone_mm is not None:
        if background is None:
            zeros = np.zeros((view.height, view.width), np.float32)
            background = Background(zeros, zeros.copy(), description="air")
        background = Background(
            background.water_mm,
            background.bone_mm + clutter.bone_mm.astype(np.float32),
            background.aorta_mm,
            background.description + " + plaque",
        )
    if clutter.iodine_mm is not None:
        extra = clutter.iodine_mm.astype(np.float32)
        iodine = extra if iodine is None else iodine + extra
    return background, iodine


class Simulator:
    """Simulated fluoroscopy of one design on one C-arm.

    Args:
        design: the stent graft design.
        carm: the C-arm geometry (its angles are the default view).
        scene_options: what each scene holds (deployment preset, distractors, catheter).
        render_options: image formation choices.
        bank: background bank for ``render_options.background == "bank"`` (default: the
            shipped bank, loaded on first use).
        radiographs: radiograph bank for ``render_options.background == "radiograph"``
            (default: the shipped one, loaded on first use).
    """

    def __init__(
        self,
        design: Design,
        carm: CArm,
        scene_options: SceneOptions | None = None,
        render_options: RenderOptions | None = None,
        bank: BackgroundBank | None = None,
        radiographs: RadiographBank | None = None,
    ) -> None:
        self.design = design
        self.carm = carm
        self.scene_options = scene_options or SceneOptions()
        self.render_options = render_options or RenderOptions()
        self._bank = bank
        self._radiographs = radiographs
        self._reference_mesh: StentGraftMesh | None = None

    @property
    def reference_mesh(self) -> StentGraftMesh:
        """The design's reference mesh (built once)."""
        if self._reference_mesh is None:
            self._reference_mesh = build_mesh(self.design)
        return self._reference_mesh

    @property
    def bank(self) -> BackgroundBank:
        """The background bank (loaded on first use)."""
        if self._bank is None:
            from stent_instantiation.sim.background import load_bank

            self._bank = load_bank()
        return self._bank

    @property
    def radiographs(self) -> RadiographBank:
        """The real-radiograph bank (loaded on first use)."""
        if self._radiographs is None:
            from stent_instantiation.sim.radiograph_bank import load_radiograph_bank

            self._radiographs = load_radiograph_bank()
        return self._radiographs

    def scene(self, rng: np.random.Generator, **kwargs: Any) -> Scene:
        """A new scene (deployment, distractors, devices); kwargs go to ``make_scene``."""
        return make_scene(
            self.design, rng, self.scene_options, reference_mesh=self.reference_mesh, **kwargs
        )

    def background(self, view: CArm, rng: np.random.Generator) -> Background | None:
        """The patient background of a view, or None for ``"none"``.

        With :attr:`RenderOptions.window_gain` or :attr:`RenderOptions.texture` set, the
        drawn background is varied (in that order) with the same ``rng``.
        """
        background = self._draw_background(view, rng)
        opts = self.render_options
        if background is not None and opts.window_gain is not None:
            background = vary_window(background, rng, opts.window_gain)
        if background is not None and opts.texture is not None:
            background = add_anatomy_texture(background, view, rng, opts.texture)
        return background

    def _draw_background(self, view: CArm, rng: np.random.Generator) -> Background | None:
        kind = self.render_options.background
        if kind == "bank":
            return self.bank.sample(view, rng)
        if kind == "procedural":
            return procedural_background(view, rng)
        if kind == "radiograph":
            return self.radiographs.sample(view, rng)
        return None

    def _boxes(
        self, scene: Scene, R_ci: np.ndarray, t_ci: np.ndarray
    ) -> tuple[list[xray.Boxes], list[xray.Balls], list[xray.Tubes], np.ndarray, np.ndarray]:
        """The marker and distractor solids of ``scene`` in the X-ray source frame.

        The stent markers are boxes, balls or labelled tubes by
        ``render_options.marker_form``; the distractors are always boxes.

        Returns:
            ``(boxes, balls, marker_tubes, markers_cam (N, 3) mm, dist_cam (K, 3) mm)``:
            the box, ball and (labelled) tube sets and the stent markers' and
            distractors' centres.
        """
        dep = scene.deployment
        opts = self.render_options
        markers_cam = dep.marker_positions.reshape(-1, 3) @ R_ci.T + t_ci
        marker_axes = np.einsum("ij,mkj->mki", R_ci, dep.marker_axes().reshape(-1, 3, 3))
        labels = 1 + np.arange(len(markers_cam))
        material = opts.marker_material
        boxes: list[xray.Boxes] = []
        balls: list[xray.Balls] = []
        marker_tubes: list[xray.Tubes] = []
        radius = opts.marker_diameter_mm / 2.0
        if opts.marker_form == "sphere":
            balls = [xray.Balls(markers_cam, radius, material, labels)]
        elif opts.marker_form == "cylinder":
            half_axis = 0.5 * opts.marker_length_mm * marker_axes[:, 2, :]  # rows: axial 2
            marker_tubes = [
                xray.Tubes(
                    markers_cam - half_axis,
                    markers_cam + half_axis,
                    radius,
                    material,
                    labels=labels,
                )
            ]
        elif self.design.plain_markers:
            length, width, thickness = self.design.marker_size_mm
            half = np.tile([thickness / 2, width / 2, length / 2], (len(markers_cam), 1))
            boxes = [xray.Boxes(markers_cam, marker_axes, half, material, labels)]
        else:
            boxes = [_shaped_boxes(self.design, markers_cam, marker_axes, labels, material)]
        dist_cam = scene.distractor_positions @ R_ci.T + t_ci
        if len(dist_cam):
            d_axes = np.einsum("ij,mkj->mki", R_ci, scene.distractor_axes)
            a, w, th = DISTRACTOR_SIZE_MM
            d_half = np.tile([th / 2, w / 2, a / 2], (len(dist_cam), 1))
            d_labels = DISTRACTOR_LABEL_BASE + np.arange(len(dist_cam))
            boxes.append(xray.Boxes(dist_cam, d_axes, d_half, "gold", d_labels))
        return boxes, balls, marker_tubes, markers_cam, dist_cam

    def _tubes(self, scene: Scene, R_ci: np.ndarray, t_ci: np.ndarray) -> list[xray.Tubes]:
        """The stent wires (and the catheter) of ``scene`` in the X-ray source frame."""
        wire_r = self.design.stent_wire_diameter_mm / 2.0
        tubes = [
            xray.Tubes.from_polyline(
                s.path @ R_ci.T + t_ci, wire_r, self.render_options.wire_material
            )
            for s in scene.mesh.stents
        ]
        if len(scene.catheter_path):
            tubes.append(
                xray.Tubes.from_polyline(
                    scene.catheter_path @ R_ci.T + t_ci,
                    CATHETER_RADIUS_MM,
                    "catheter_polymer",
                    closed=False,
                )
            )
        return tubes

    def _motion(self, rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray | None]:
        """A random motion of ``render_options.motion_px`` during the exposure.

        Returns:
            ``(motion (2,) px, shifts (S, 2) px or None)``: the displacement and the
            sub-exposure shifts (none without an rng or a motion length).
        """
        opts = self.render_options
        motion = np.zeros(2)
        shifts = None
        if rng is not None and opts.motion_px > 0.0:
            angle = rng.uniform(0.0, 2 * math.pi)
            motion = opts.motion_px * np.array([math.cos(angle), math.sin(angle)])
            shifts = np.linspace(-0.5, 0.5, max(3, math.ceil(opts.motion_px) + 1))[:, None] * motion
        return motion, shifts

    def _xray_params(self, background: Background | None) -> xray.XrayParams:
        """The renderer's parameters: the dose as a flat field (no patient) or under AEC."""
        params = xray.XrayParams()
        quanta = self.render_options.quanta_behind_patient or params.photons_per_pixel
        if background is None:
            return replace(params, photons_per_pixel=quanta)
        return replace(params, aec_quanta=quanta)

    def render(
        self,
        scene: Scene,
        view: CArm | None = None,
        rng: np.random.Generator | None = None,
        scene_index: int = 0,
        view_index: int = 0,
    ) -> Frame:
        """Render one view of a scene.

        ``rng`` None: noise-free, no random background jitter, no motion.
        """
        view = view or self.carm
        opts = self.render_options
        R_ci, t_ci = view.camera_from_isocenter()
        dep = scene.deployment
        n_seg, n_types = dep.marker_positions.shape[:2]
        boxes, balls, marker_tubes, markers_cam, dist_cam = self._boxes(scene, R_ci, t_ci)
        tubes = self._tubes(scene, R_ci, t_ci)

        background = self.background(view, rng) if rng is not None else self._still_background(view)
        motion, shifts = self._motion(rng)
        iodine = None
        if opts.contrast and background is not None:
            iodine = getattr(background, "aorta_mm", None)
        clutter = None
        keep_out = None
        if opts.clutter is not None and rng is not None:
            keep_out = project_points(np.concatenate([markers_cam, dist_cam.reshape(-1, 3)]), view)
            clutter = draw_scene_clutter(view, rng, opts.clutter, keep_out)
            boxes = [*boxes, *clutter.boxes]
            tubes = [*tubes, *clutter.tubes]
            background, iodine = _with_clutter_maps(background, iodine, clutter, view)
        result = xray.render(
            view,
            boxes=boxes,
            balls=balls,
            tubes=tubes + marker_tubes,
            background=background,
            iodine_mm=iodine,
            params=self._xray_params(background),
            rng=rng if opts.noise else None,
            motion_shifts_px=shifts,
        )
        mask = result.label_mask
        if mask.max() >= np.iinfo(np.uint16).max:
            raise ValueError("label mask values exceed uint16")
        image = result.image
        if clutter is not None:
            image, _ = apply_detector_artefacts(image, rng, opts.clutter, keep_out_uv=keep_out)

        R_seg, t_seg = dep.in_camera(R_ci, t_ci)
        return Frame(
            image=image,
            label_mask=mask.astype(np.uint16),
            carm=view,
            marker_segment=np.repeat(np.arange(n_seg), n_types),
            marker_type=np.tile([m.type for m in self.design.markers], n_seg),
            marker_uv=project_points(markers_cam, view),
            marker_position_mm=markers_cam,
            distractor_uv=project_points(dist_cam, view) if len(dist_cam) else np.zeros((0, 2)),
            distractor_position_mm=dist_cam,
            distractor_names=scene.distractor_names,
            segment_R=R_seg,
            segment_t=t_seg,
            camera_from_isocenter=(R_ci, t_ci),
            motion_px=motion,
            scene_index=scene_index,
            view_index=view_index,
            extras={"attenuation": result.attenuation},
        )

    def _still_background(self, view: CArm) -> Background | None:
        kind = self.render_options.background
        if kind == "none":
            return None
        rng = np.random.default_rng(0)
        if kind == "bank":
            return self.bank.sample(view, rng, jitter=False)
        if kind == "radiograph":
            return self.radiographs.sample(view, rng)
        return procedural_background(view, rng)

    def frames(
        self,
        rng: np.random.Generator,
        n_scenes: int,
        views: Sequence[CArm] | None = None,
    ) -> Iterator[tuple[Scene, Frame]]:
        """Generate ``n_scenes`` scenes, each seen from every view (default: this C-arm)."""
        views = list(views) if views else [self.carm]
        for k in range(n_scenes):
            scene = self.scene(rng)
            for j, view in enumerate(views):
                yield scene, self.render(scene, view, rng, scene_index=k, view_index=j)


def write_frame(frame: Frame, out_dir: Path, stem: str, mesh_file: str | None, design: str) -> dict:
    """Write ``STEM.png`` (16-bit), ``STEM_mask.png`` (uint16 labels) and ``STEM.json``."""
    if not cv2.imwrite(str(out_dir / f"{stem}.png"), frame.image):
        raise OSError(f"cannot write {out_dir / f'{stem}.png'}")
    cv2.imwrite(str(out_dir / f"{stem}_mask.png"), frame.label_mask)
    doc = frame.ground_truth(mesh_file=mesh_file, design_name=design)
    doc["image"] = f"{stem}.png"
    doc["label_mask_file"] = f"{stem}_mask.png"
    (out_dir / f"{stem}.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return doc


def preview_image(frame: Frame) -> np.ndarray:
    """An 8-bit BGR overlay for a person: markers coloured by type, distractors in red."""
    img = frame.image.astype(np.float64)
    lo, hi = np.percentile(img, [1.0, 99.9])
    gray = np.clip((img - lo) / max(hi - lo, 1.0) * 255.0, 0, 255).astype(np.uint8)
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    colours = [(255, 128, 0), (0, 200, 0), (0, 200, 255), (255, 0, 255), (255, 255, 0)]
    for (u, v), t in zip(frame.marker_uv, frame.marker_type, strict=True):
        cv2.circle(bgr, (round(u), round(v)), 5, colours[int(t) % len(colours)], 1, cv2.LINE_AA)
    for u, v in frame.distractor_uv:
        cv2.drawMarker(bgr, (round(u), round(v)), (0, 0, 255), cv2.MARKER_TILTED_CROSS, 7, 1)
    return bgr


def write_dataset(
    out_dir: str | Path,
    simulator: Simulator,
    rng: np.random.Generator,
    n_scenes: int,
    views: Sequence[CArm],
    preview: bool = False,
    log: TextIO | None = sys.stderr,
    seed: int | None = None,
) -> dict:
    """Write ``n_scenes`` x ``len(views)`` frames and ``index.json`` under ``out_dir``.

    Per scene the deployed ground-truth mesh goes to ``scene_KKK_gt.ply`` (isocenter
    frame); per frame ``scene_KKK_view_JJ.{png,json}`` and ``..._mask.png`` (and
    ``..._preview.png`` with ``preview``). Shows a progress bar on ``log`` (a terminal;
    None: quiet).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    total = n_scenes * len(views)
    entries = []
    mesh_file = None
    last_scene = -1
    frames = simulator.frames(rng, n_scenes, views)
    for scene, frame in progress(frames, desc="simulate", total=total, file=log, unit="frame"):
        if frame.scene_index != last_scene:
            last_scene = frame.scene_index
            mesh_file = f"scene_{last_scene:03d}_gt.ply"
            export_mesh(scene.mesh, out / mesh_file)
        stem = f"scene_{frame.scene_index:03d}_view_{frame.view_index:02d}"
        write_frame(frame, out, stem, mesh_file, simulator.design.name)
        if preview:
            cv2.imwrite(str(out / f"{stem}_preview.png"), preview_image(frame))
        entries.append(
            {
                "stem": stem,
                "image": f"{stem}.png",
                "json": f"{stem}.json",
                "scene": frame.scene_index,
                "view": frame.view_index,
                "primary_angle_deg": frame.carm.primary_angle_deg,
                "secondary_angle_deg": frame.carm.secondary_angle_deg,
            }
        )
    index = {
        "format_version": FRAME_FORMAT_VERSION,
        "design": simulator.design.name,
        "design_file": simulator.design.source,
        "carm": simulator.carm.to_dict(),
        "seed": seed,
        "scenes": n_scenes,
        "views": len(views),
        "scene_options": vars(simulator.scene_options),
        "render_options": vars(simulator.render_options),
        "frames": entries,
    }
    (out / "index.json").write_text(json.dumps(index, indent=1) + "\n", encoding="utf-8")
    return index
