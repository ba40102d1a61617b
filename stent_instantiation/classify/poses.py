"""Final segment poses of a classification: RPnP or a warm Gauss-Newton step per segment.

The last step of :func:`stent_instantiation.classify.classify_markers`: once every segment's
markers are chosen, each segment is posed from its assigned markers, either by RPnP
(:func:`~stent_instantiation.pose.rpnp_each`, which picks the scalar or the batched path
per problem) or, on a warm start, by refining the previous frame's pose with the
package's one refinement (:func:`~stent_instantiation.pose.refine_poses`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from stent_instantiation.pose import LMOptions, PnPStatus, refine_poses, rpnp_each

if TYPE_CHECKING:
    from stent_instantiation.classify.frame import _Frame
    from stent_instantiation.classify.selection import _Verified

#: The warm start's refinement: Levenberg-Marquardt with damping 1e-6 (and 1e-12 px² on
#: the diagonal), a fixed number of steps (no predicted-decrease stop), depths below
#: 1e-6 mm clamped in the residuals and refused for a step.
_WARM_REFINE = LMOptions(damping=1e-6, damping_floor=1e-12, stop_rtol=None, min_depth=1e-6)
#: The small-angle cut-off of :func:`~stent_instantiation.pose.so3.exp` in the chain
#: extrapolation (``chains._rot_power``): its historical value, kept so that the chains
#: stay bit-identical.
_SMALL_ANGLE_RAD = 1e-6


def _project_q(R: np.ndarray, t: np.ndarray, P: np.ndarray, fx: float) -> tuple[np.ndarray, ...]:
    """Image points and depths of ``P (..., m, 3)`` under poses ``R (..., 3, 3)``, ``t (..., 3)``.

    Returns:
        ``q (..., m, 2)`` in fx-pixels (relative to the principal point) and the depths
        ``(..., m)`` (mm); depths below 1e-9 mm are clamped in the division.
    """
    X = P @ np.swapaxes(R, -1, -2) + t[..., None, :]
    z = X[..., 2]
    safe = np.where(z > 1e-9, z, 1e-9)
    return fx * X[..., :2] / safe[..., None], z


def _gauss_newton(
    R: np.ndarray,
    t: np.ndarray,
    P: np.ndarray,
    q: np.ndarray,
    mask: np.ndarray,
    fx: float,
    iterations: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Refine poses ``(B, 3, 3), (B, 3)`` on the perspective reprojection error.

    Levenberg-Marquardt steps (:data:`_WARM_REFINE`) on ``Σ |fx X_xy / X_z - q|²`` over
    the assigned markers (``mask (B, m)``, ``q (B, m, 2)`` in fx-pixels), rotation
    updated as ``exp([ω]x) R``; a step that does not lower a problem's error is not
    taken, and that problem stops.
    """
    res = refine_poses(
        R,
        t,
        P,
        q / fx,
        weights=mask.astype(float),
        focal=fx,
        options=replace(_WARM_REFINE, iterations=iterations),
    )
    return res.R, res.t


def _solve_poses(
    frame: _Frame,
    ver: dict[int, _Verified],
    solver: str,
) -> dict[int, tuple[np.ndarray, np.ndarray, float, str]]:
    """Final pose, RMS (px) and failure reason per verified segment.

    Args:
        frame: the frame's detections and pattern model.
        ver: the verified segments (index -> assignment with its detections ``det``,
            -1 where a marker type is unassigned, and the fit's pose).
        solver: ``"gauss_newton"`` (refine the fit's pose) or ``"rpnp"``.

    Returns:
        ``{index: (R, t, rms_px, reason)}`` for every segment with at least 4 markers;
        ``reason`` is ``""`` or ``"no pose"`` (then ``R``, ``t``, ``rms_px`` are NaN).
    """
    model = frame.model
    out: dict[int, tuple[np.ndarray, np.ndarray, float, str]] = {}
    items = [(i, v) for i, v in ver.items() if (v.det >= 0).sum() >= 4]
    if not items:
        return out
    idx = np.array([i for i, _ in items])
    det = np.stack([v.det for _, v in items])
    mask = det >= 0
    P = model.P[idx]
    qd = frame.q[np.maximum(det, 0)]
    if solver == "gauss_newton":
        R0 = np.stack([v.R for _, v in items])
        t0 = np.stack([v.t for _, v in items])
        R, t = _gauss_newton(R0, t0, P, qd, mask, frame.fx, frame.cfg.gauss_newton_iterations)
        ok = np.ones(len(items), bool)
    else:
        xn = qd / frame.fx
        res = rpnp_each(
            [P[r][mask[r]] for r in range(len(items))], [xn[r][mask[r]] for r in range(len(items))]
        )
        R, t, ok = res.R, res.t, res.status == PnPStatus.OK
    qp, z = _project_q(R, t, P, frame.fx)
    d = (qp - qd) * mask[..., None]
    d[..., 1] /= frame.v_scale  # back to pixels (q's v axis is scaled by fx / fy)
    rms = np.sqrt(np.einsum("bmi,bmi->b", d, d) / np.maximum(mask.sum(-1), 1))
    for k, (i, _) in enumerate(items):
        if not ok[k] or not np.isfinite(rms[k]) or not (z[k][mask[k]] > 0).all():
            out[i] = (np.full((3, 3), np.nan), np.full(3, np.nan), float("nan"), "no pose")
        else:
            out[i] = (R[k], t[k], float(rms[k]), "")
    return out
