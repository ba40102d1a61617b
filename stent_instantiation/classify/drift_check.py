"""The per-frame check of the chosen chain's residuals against the noise model.

The costs assume a marker drift (``ClassifierConfig.drift_axial_mm``,
``drift_circ_deg``, ``drift_mm``). A frame whose markers drift more than that is
misread in a characteristic way: the narrow model prefers assignments that fit the
drifted markers closely over the chain the continuity priors support (harsh drift,
docs/classification.md, "Drift check"). The chosen chain's reprojection residuals then
exceed what the model predicts. :func:`frame_chi2` measures that as a reduced
chi-square: the sum over the posed segments of ``n_markers x rms^2 / sigma^2`` over
their residual degrees of freedom ``2 n_markers - 6``, with ``sigma^2`` the cost's
per-coordinate variance at the segment's image scale (:func:`~.costs._sigma2`).
About 1 or below when the model holds (RPnP absorbs part of the drift).

Pure numpy; nothing here is random.
"""

from __future__ import annotations

import math

import numpy as np

from stent_instantiation.classify.config import ClassifierConfig
from stent_instantiation.classify.costs import _sigma2


def frame_chi2(
    poses: dict[int, tuple[np.ndarray, np.ndarray, float, str]],
    n_markers: dict[int, int],
    fx: float,
    cfg: ClassifierConfig,
) -> float:
    """Reduced chi-square of a frame's posed segments under ``cfg``'s noise model.

    Args:
        poses: ``{segment: (R (3, 3), t (3,) mm, rms_px, reason)}`` (:mod:`.poses`);
            segments with a reason, a non-finite RMS or fewer than 4 markers are left
            out.
        n_markers: ``{segment: marker types with a detection}``.
        fx: focal length (px): the image scale of a segment is ``fx / t_z`` (px/mm).
        cfg: the noise model (``noise_px`` and the effective ``drift_mm``, as
            :class:`~.frame._Frame` holds it).

    Returns:
        ``sum n rms^2 / sigma^2 / sum (2 n - 6)``; NaN when no segment qualifies.
    """
    num = 0.0
    dof = 0.0
    for i, (_R, t, rms, reason) in poses.items():
        nm = int(n_markers.get(i, 0))
        if reason or nm < 4 or not math.isfinite(rms) or not t[2] > 0:
            continue
        s2 = float(_sigma2(np.asarray(fx / t[2]), cfg))
        num += nm * rms * rms / s2
        dof += 2 * nm - 6
    return num / dof if dof > 0 else float("nan")
