"""Geometry of the design and the C-arm: what is known before any image arrives.

Owns the stent graft design model (``design``), fenestration and scallop shapes
(``holes``), reference meshes (``mesh``), point-to-mesh distance (``mesh_distance``) and
the C-arm projection model (``carm``).

May import: numpy, scipy, OpenCV, trimesh, PyYAML, ``stent_instantiation.errors`` and
``stent_instantiation.io``. Never imports another stage of the pipeline, nor ROS.

The public names below are importable from ``stent_instantiation.geometry``; each is
loaded from its module on first use (PEP 562), so that ``geometry.carm`` alone stays
light (the meshes need trimesh, about a second to import).
"""

from __future__ import annotations

from stent_instantiation.lazy_exports import lazy_exports

#: The public API: module of this package -> the names it exports.
_EXPORTS: dict[str, tuple[str, ...]] = {
    "carm": (
        "PAPER_PRIMARY_ANGLES_DEG",
        "CArm",
        "load_carm",
        "normalized_to_pixels",
        "paper_views",
        "pixels_to_normalized",
        "project_points",
    ),
    "design": ("Design", "MarkerSpec", "StentSegment", "load_design"),
    "holes": ("EllipticHole", "wrap_angle"),
    "mesh": (
        "EXPORT_FORMATS",
        "GraftSurface",
        "MarkerSolid",
        "StentGraftMesh",
        "StentWire",
        "build_graft_surface",
        "build_mesh",
        "export_mesh",
        "marker_boxes",
    ),
    "mesh_distance": ("MeshDistance", "closest_points_on_triangles", "point_to_mesh_distance"),
}
_MODULE_OF = {name: f"{__name__}.{module}" for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_MODULE_OF)  # derived from _EXPORTS, the one declaration

__getattr__, __dir__ = lazy_exports(__name__, _MODULE_OF)
