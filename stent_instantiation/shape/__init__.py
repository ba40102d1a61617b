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

import importlib
from typing import Any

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
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_MODULE_OF)  # derived from _EXPORTS, the one declaration


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first use."""
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The package's names, the lazily loaded ones included."""
    return sorted(set(globals()) | set(_MODULE_OF))
