"""Stage 4 of the frame path: the whole deployed graft from its segment poses.

Owns the graft-gap interpolation (``graft_gap``), the whole-graft shape (``builder``)
and the catheter robot's targets (``targets``).

May import: ``geometry``, ``pose``, ``errors``, numpy, scipy, trimesh. Never imports
``detect``, ``classify``, ``evaluation``, ``sim`` or ROS.

The public names below are importable from ``stent_instantiation.shape``; each is loaded
from its module on first use (PEP 562), so that ``shape.targets`` or ``shape.graft_gap``
alone (the ROS adapters, the simulator) do not load the builder and trimesh.
"""

from __future__ import annotations

from stent_instantiation.lazy_exports import lazy_exports

#: The public API: module of this package -> the names it exports.
_EXPORTS: dict[str, tuple[str, ...]] = {
    "builder": ("SegmentPose", "Shape", "ShapeBuilder", "ShapeConfig", "ShapeError"),
    "graft_gap": ("gap_frames", "gap_twist", "rotation_between"),
    "targets": (
        "PATH_STEP_MM",
        "Target",
        "centerline_end_height",
        "hole_center_design",
        "resample_polyline",
        "straight_path",
        "surface_point_and_normal",
    ),
}
_MODULE_OF = {name: f"{__name__}.{module}" for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_MODULE_OF)  # derived from _EXPORTS, the one declaration

__getattr__, __dir__ = lazy_exports(__name__, _MODULE_OF)
