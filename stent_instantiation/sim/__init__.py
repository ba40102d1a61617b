"""Fluoroscopy simulator with exact ground truth (deployment, C-arm, X-ray image formation).

No public data set of marked stent grafts exists; this package makes the marker network's
training data, the evaluation protocol, the demo and the recorded bags.

Owns, in the order a simulated frame is made:

- :mod:`.deployment`: the deployed graft (bend, twist, gap compression, ovalisation,
  radial compression, marker drift, placement);
- :mod:`.scene`: a scene: the deployed graft, commercial distractor markers at the holes,
  a catheter;
- :mod:`.background` (the real-anatomy bank and its sampling), :mod:`.procedural`
  (synthetic anatomy) and :mod:`.ct_bank` (the offline bank build from a CT): what lies
  in the beam besides the graft;
- :mod:`.materials` and :mod:`.xray`: the X-ray physics (attenuation, spectrum, analytic
  chords, noise, scatter, blur, motion);
- :mod:`.simulator`: frames with ground truth, files, previews; :mod:`.stream`: moving
  fluoroscopy streams; :mod:`.detections`: synthetic detections for the classifier and
  the evaluation; :mod:`.shape_evidence`: their synthetic shape probabilities (what the
  shape-coded detector says about a detection of a shape-coded design); :mod:`.figures`: the
  documentation figures.

May import: ``geometry``, ``shape.graft_gap``, ``io.resources``, ``errors``,
``progress``, ``stopwatch``, numpy, scipy, OpenCV, trimesh. Never imports ``detect``,
``classify``, ``pose``, ``evaluation``, ``train`` or ROS.

The names below are loaded on first use (PEP 562): importing one module of the package
(``sim.deployment`` for a test) does not load the renderer and the background bank.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from stent_instantiation.lazy_exports import lazy_exports

#: Public name -> the module that defines it (imported lazily).
_EXPORTS = {
    "Deployment": "stent_instantiation.sim.deployment",
    "DeploymentParams": "stent_instantiation.sim.deployment",
    "SegmentDeformation": "stent_instantiation.sim.deployment",
    "deploy": "stent_instantiation.sim.deployment",
    "Scene": "stent_instantiation.sim.scene",
    "SceneOptions": "stent_instantiation.sim.scene",
    "make_scene": "stent_instantiation.sim.scene",
    "Background": "stent_instantiation.sim.background",
    "BackgroundBank": "stent_instantiation.sim.background",
    "DEFAULT_BANK_PATH": "stent_instantiation.sim.background",
    "load_bank": "stent_instantiation.sim.background",
    "rescale_carm": "stent_instantiation.sim.background",
    "PROCEDURAL_KINDS": "stent_instantiation.sim.procedural",
    "procedural_background": "stent_instantiation.sim.procedural",
    "MATERIALS": "stent_instantiation.sim.materials",
    "Spectrum": "stent_instantiation.sim.materials",
    "get_material": "stent_instantiation.sim.materials",
    "mu_per_mm": "stent_instantiation.sim.materials",
    "DISTRACTOR_LABEL_BASE": "stent_instantiation.sim.simulator",
    "Frame": "stent_instantiation.sim.simulator",
    "RenderOptions": "stent_instantiation.sim.simulator",
    "Simulator": "stent_instantiation.sim.simulator",
    "preview_image": "stent_instantiation.sim.simulator",
    "write_dataset": "stent_instantiation.sim.simulator",
    "write_frame": "stent_instantiation.sim.simulator",
    "DEFAULT_FPS": "stent_instantiation.sim.stream",
    "FluoroStream": "stent_instantiation.sim.stream",
    "MotionParams": "stent_instantiation.sim.stream",
    "StreamFrame": "stent_instantiation.sim.stream",
    "move_scene": "stent_instantiation.sim.stream",
    "SyntheticDetections": "stent_instantiation.sim.detections",
    "match_detections": "stent_instantiation.sim.detections",
    "segments_correct": "stent_instantiation.sim.detections",
    "synthetic_detections": "stent_instantiation.sim.detections",
    "DEFAULT_SHAPE_CONFUSION": "stent_instantiation.sim.shape_evidence",
    "synthetic_shape_probs": "stent_instantiation.sim.shape_evidence",
}

__all__ = [
    "DEFAULT_BANK_PATH",
    "DEFAULT_FPS",
    "DEFAULT_SHAPE_CONFUSION",
    "DISTRACTOR_LABEL_BASE",
    "MATERIALS",
    "PROCEDURAL_KINDS",
    "Background",
    "BackgroundBank",
    "Deployment",
    "DeploymentParams",
    "FluoroStream",
    "Frame",
    "MotionParams",
    "RenderOptions",
    "Scene",
    "SceneOptions",
    "SegmentDeformation",
    "Simulator",
    "Spectrum",
    "StreamFrame",
    "SyntheticDetections",
    "deploy",
    "get_material",
    "load_bank",
    "make_scene",
    "match_detections",
    "move_scene",
    "mu_per_mm",
    "preview_image",
    "procedural_background",
    "rescale_carm",
    "segments_correct",
    "synthetic_detections",
    "synthetic_shape_probs",
    "write_dataset",
    "write_frame",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from stent_instantiation.sim.background import (
        DEFAULT_BANK_PATH,
        Background,
        BackgroundBank,
        load_bank,
        rescale_carm,
    )
    from stent_instantiation.sim.deployment import (
        Deployment,
        DeploymentParams,
        SegmentDeformation,
        deploy,
    )
    from stent_instantiation.sim.detections import (
        SyntheticDetections,
        match_detections,
        segments_correct,
        synthetic_detections,
    )
    from stent_instantiation.sim.materials import MATERIALS, Spectrum, get_material, mu_per_mm
    from stent_instantiation.sim.procedural import PROCEDURAL_KINDS, procedural_background
    from stent_instantiation.sim.scene import Scene, SceneOptions, make_scene
    from stent_instantiation.sim.shape_evidence import (
        DEFAULT_SHAPE_CONFUSION,
        synthetic_shape_probs,
    )
    from stent_instantiation.sim.simulator import (
        DISTRACTOR_LABEL_BASE,
        Frame,
        RenderOptions,
        Simulator,
        preview_image,
        write_dataset,
        write_frame,
    )
    from stent_instantiation.sim.stream import (
        DEFAULT_FPS,
        FluoroStream,
        MotionParams,
        StreamFrame,
        move_scene,
    )

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
