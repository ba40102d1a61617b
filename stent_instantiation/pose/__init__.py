"""Stage 3 of the frame path: the pose of every stent segment from its classified markers.

Owns RPnP (Li, Xu & Xie 2012; ``rpnp`` batched, with the scalar fast path
``rpnp_scalar``), the rotation-vector maths (``so3``, the package's one Rodrigues), the
one Gauss-Newton / Levenberg-Marquardt pose refinement (``refine``, used by RPnP, the
classifier's warm start and the radial-scale fit), the radial compression of the
segments (``radial_scale``), the neighbours' check of four-marker segments
(``neighbour_prior``), pose smoothing over a stream (``smoothing``), Umeyama rigid
alignment (``rigid_align``), pose metrics (``metrics``), the physical plausibility of a
segment pose for the C-arm (``plausibility``) and the status enums
(``solver_status``: per PnP problem; ``status``: per segment).

May import: ``geometry``, ``errors`` (the foundation), numpy, scipy. Never imports
``detect``, ``classify``, ``shape``, ``sim`` or ROS.

Poses follow DESIGN.md: ``p_camera = R @ p_object + t`` with lengths in mm; image points
given to the PnP solvers are normalised image coordinates (focal length 1, principal
point 0). See ``docs/pose.md`` for the algorithms and their accuracy.

``rpnp`` (the function, a DESIGN.md contract) and the light modules are imported here;
the names of ``radial_scale``, ``neighbour_prior`` and ``smoothing``
are loaded on first use (PEP 562).
"""

from __future__ import annotations

from stent_instantiation.lazy_exports import lazy_exports
from stent_instantiation.pose import so3
from stent_instantiation.pose.metrics import (
    reprojection_error_px,
    reprojection_errors_normalized,
    rms,
    rotation_error_rad,
    translation_error,
)
from stent_instantiation.pose.refine import LMOptions, RefineResult, ScalePrior, refine_poses
from stent_instantiation.pose.rigid_align import rigid_align

# Last of the eager imports: binds ``rpnp`` to the function, not its module.
from stent_instantiation.pose.rpnp import (
    SCALAR_MAX_POINTS,
    PnPStatus,
    RPnPBatchResult,
    rpnp,
    rpnp_batch,
    rpnp_each,
)
from stent_instantiation.pose.status import AMBIGUOUS_CONFIDENCE_MAX, SegmentStatus, cap_ambiguous

#: Names loaded on first use: module of this package -> the names it exports.
_LAZY: dict[str, tuple[str, ...]] = {
    "radial_scale": (
        "RadialScaleConfig",
        "RadialScaleError",
        "RadialScaleResult",
        "estimate_radial_scale",
    ),
    "neighbour_prior": ("NeighbourPriorConfig", "NeighbourPriorError", "check_weak_segments"),
    "smoothing": ("PoseSmoother", "SmoothedPoses"),
}
_MODULE_OF = {name: f"{__name__}.{module}" for module, names in _LAZY.items() for name in names}

__all__ = [
    "AMBIGUOUS_CONFIDENCE_MAX",
    "SCALAR_MAX_POINTS",
    "LMOptions",
    "NeighbourPriorConfig",
    "NeighbourPriorError",
    "PnPStatus",
    "PoseSmoother",
    "RPnPBatchResult",
    "RadialScaleConfig",
    "RadialScaleError",
    "RadialScaleResult",
    "RefineResult",
    "ScalePrior",
    "SegmentStatus",
    "SmoothedPoses",
    "cap_ambiguous",
    "check_weak_segments",
    "estimate_radial_scale",
    "refine_poses",
    "reprojection_error_px",
    "reprojection_errors_normalized",
    "rigid_align",
    "rms",
    "rotation_error_rad",
    "rpnp",
    "rpnp_batch",
    "rpnp_each",
    "so3",
    "translation_error",
]

__getattr__, __dir__ = lazy_exports(__name__, _MODULE_OF)
