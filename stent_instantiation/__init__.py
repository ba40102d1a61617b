"""Real-time 3D shape instantiation of fenestrated stent grafts from one fluoroscopy frame.

The packages follow the frame's path (DESIGN.md, "Package map"): ``geometry`` (the design
and the C-arm), ``detect`` (marker centres in the image), ``classify`` (which marker is
which), ``pose`` (RPnP and refinement per stent segment), ``shape`` (the whole graft and
the robot's targets), tied together per frame by ``pipeline.Instantiator``; around them
``io``, ``evaluation``, ``sim``, ``train``, ``cli`` and the ROS 2 ``nodes``.

The core (everything here except ``nodes/``) depends on numpy, scipy, OpenCV, trimesh,
PyYAML and onnxruntime only; it never imports ROS. Lengths are millimetres and angles
radians inside the code.

The entry points a user imports are available from the top level, loaded on first use::

    from stent_instantiation import Instantiator, MarkerDetector, load_carm, load_design, rpnp
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from stent_instantiation.lazy_exports import lazy_exports

__version__ = "0.1.0"

#: Top-level name -> the module that defines it (imported lazily, PEP 562).
_ENTRY_POINTS = {
    "load_design": "stent_instantiation.geometry.design",
    "load_carm": "stent_instantiation.geometry.carm",
    "Instantiator": "stent_instantiation.pipeline",
    "MarkerDetector": "stent_instantiation.detect",
    "rpnp": "stent_instantiation.pose",
}

__all__ = ["Instantiator", "MarkerDetector", "__version__", "load_carm", "load_design", "rpnp"]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from stent_instantiation.detect import MarkerDetector
    from stent_instantiation.geometry.carm import load_carm
    from stent_instantiation.geometry.design import load_design
    from stent_instantiation.pipeline import Instantiator
    from stent_instantiation.pose import rpnp

__getattr__, __dir__ = lazy_exports(__name__, _ENTRY_POINTS)
