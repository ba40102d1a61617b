"""Poses of segments with too few markers, checked against their neighbours.

Four markers determine a pose only weakly: with marker drift (0.5-1.5 mm on a 3-15 mm
radius) a four-point perspective problem often has a second pose that fits the centres
as well as -- or better than -- the true one, turned by 60-100 degrees. RPnP then returns
the wrong one with a small reprojection error, and the mesh around that segment is
destroyed. Five markers rarely have this alias; four often do.

Stent segments of one graft are joined by fabric, so a segment's pose is close to the
pose its neighbours predict. For every posed segment with at most ``max_markers``
markers and a well-posed neighbour (more markers), this step:

1. predicts its pose from the neighbours: rotation by slerp between the nearest
   well-posed segments below and above at its design height (one neighbour: that
   neighbour's rotation), centre on the line joining theirs (one neighbour: along its
   axis by the design spacing);
2. minimises ``sum |r_px|^2 / marker_sigma_px^2 + (angle(R, R_pred) /
   rotation_sigma_deg)^2 + |t - t_pred|^2 / position_sigma_mm^2`` (reprojection error of
   its own markers plus the neighbours' prior) from the prediction and from the RPnP
   pose (Levenberg-Marquardt, ``scipy.optimize.least_squares``);
3. keeps the lower of the two minima when it beats the RPnP pose's cost by more than
   ``min_improvement`` (small pulls toward the prediction are not worth a change: the
   step exists to catch aliases, not to smooth).

With exact centres the true pose has zero reprojection error and the prior decides only
between exact fits, so exact data keep their pose whenever the neighbours are right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation, Slerp

from stent_instantiation.errors import StentInstantiationError


class NeighbourPriorError(StentInstantiationError):
    """Bad input to :func:`check_weak_segments`."""


@dataclass(frozen=True)
class NeighbourPriorConfig:
    """Options of :func:`check_weak_segments`.

    Attributes:
        enabled: run the check.
        max_markers: segments with at most this many markers are checked.
        marker_sigma_px: marker centre error (px) in the cost (drift plus detection).
        rotation_sigma_deg: how far a segment's rotation may stray from its neighbours'
            prediction (deg), in the cost.
        position_sigma_mm: the same for its centre (mm).
        min_improvement: least cost decrease (units of the cost above) for a change.
        iterations: at most this many function evaluations per minimisation, times 10.
    """

    enabled: bool = True
    max_markers: int = 4
    marker_sigma_px: float = 2.0
    rotation_sigma_deg: float = 20.0
    position_sigma_mm: float = 5.0
    min_improvement: float = 4.0
    iterations: int = 10

    def __post_init__(self) -> None:
        for name in ("marker_sigma_px", "rotation_sigma_deg", "position_sigma_mm"):
            if not getattr(self, name) > 0:
                raise NeighbourPriorError(
                    f"NeighbourPriorConfig.{name} must be > 0, got {getattr(self, name)!r}"
                )


def _prediction(
    i: int, good: np.ndarray, R: np.ndarray, t: np.ndarray, z: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    below, above = good[good < i], good[good > i]
    if len(below) and len(above):
        j, k = below[-1], above[0]
        w = (z[i] - z[j]) / (z[k] - z[j])
        Rp = Slerp([0.0, 1.0], Rotation.from_matrix(R[[j, k]]))([w]).as_matrix()[0]
        return Rp, (1.0 - w) * t[j] + w * t[k]
    if len(below) or len(above):
        j = below[-1] if len(below) else above[0]
        return R[j].copy(), t[j] + R[j][:, 2] * (z[i] - z[j])
    return None


def check_weak_segments(
    R: np.ndarray,
    t: np.ndarray,
    markers_local: np.ndarray,
    observed_xy: np.ndarray,
    observed: np.ndarray,
    usable: np.ndarray,
    centers_z_mm: np.ndarray,
    focal_px: float,
    config: NeighbourPriorConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Re-solve weakly determined segments from their neighbours (module docstring).

    Args:
        R: ``(n, 3, 3)`` segment rotations, segment -> camera frame.
        t: ``(n, 3)`` segment translations (camera frame, mm).
        markers_local: ``(n, m, 3)`` design markers in each segment's frame (mm).
        observed_xy: ``(n, m, 2)`` observed centres, normalised image coordinates.
        observed: ``(n, m)`` bool, which markers have a centre.
        usable: ``(n,)`` bool, segments with a pose.
        centers_z_mm: ``(n,)`` design heights of the segment centres (mm).
        focal_px: focal length (px), to express residuals in pixels.
        config: :class:`NeighbourPriorConfig`.

    Returns:
        ``R``, ``t`` (copies, changed where the neighbours' pose won) and ``changed (n,)``.
    """
    cfg = config or NeighbourPriorConfig()
    R = np.array(R, dtype=float)
    t = np.array(t, dtype=float)
    seen = np.asarray(observed, dtype=bool)
    n = len(R)
    if R.shape != (n, 3, 3) or t.shape != (n, 3) or seen.shape[0] != n or len(usable) != n:
        raise NeighbourPriorError(
            f"check_weak_segments needs R (n, 3, 3), t (n, 3), observed (n, m), usable (n,); "
            f"got R {R.shape}, t {t.shape}, observed {seen.shape}, usable {np.shape(usable)}"
        )
    changed = np.zeros(n, dtype=bool)
    if not cfg.enabled:
        return R, t, changed
    usable = np.asarray(usable, dtype=bool)
    counts = seen.sum(axis=1)
    weak = usable & (counts <= cfg.max_markers) & (counts >= 4)
    good = np.flatnonzero(usable & (counts > cfg.max_markers))
    z = np.asarray(centers_z_mm, dtype=float)
    f = float(focal_px)
    for i in np.flatnonzero(weak):
        pred = _prediction(i, good, R, t, z)
        if pred is None or not pred[1][2] > 0:
            continue
        Rp, tp = pred
        P = np.asarray(markers_local[i], dtype=float)[seen[i]]
        m = np.asarray(observed_xy[i], dtype=float)[seen[i]]
        k_px = f / cfg.marker_sigma_px
        k_rot = math.degrees(1.0) / cfg.rotation_sigma_deg
        k_pos = 1.0 / cfg.position_sigma_mm

        def residuals(
            x: np.ndarray,
            P: np.ndarray = P,
            m: np.ndarray = m,
            Rp: np.ndarray = Rp,
            tp: np.ndarray = tp,
            k: tuple[float, float, float] = (k_px, k_rot, k_pos),
        ) -> np.ndarray:
            Rx = Rotation.from_rotvec(x[:3]).as_matrix() @ Rp
            X = P @ Rx.T + x[3:]
            Z = np.where(X[:, 2] > 1e-6, X[:, 2], 1e-6)
            r = (X[:, :2] / Z[:, None] - m) * k[0]
            return np.concatenate([r.ravel(), x[:3] * k[1], (x[3:] - tp) * k[2]])

        def start(Rs: np.ndarray, ts: np.ndarray, Rp: np.ndarray = Rp) -> np.ndarray:
            return np.concatenate([Rotation.from_matrix(Rs @ Rp.T).as_rotvec(), ts])

        x_rpnp = start(R[i], t[i])
        best_x, best_cost = x_rpnp, float(np.sum(residuals(x_rpnp) ** 2))
        rpnp_cost = best_cost
        if rpnp_cost <= cfg.min_improvement:
            continue  # no pose can beat it by the margin (costs are >= 0): skip the search
        for x0 in (start(Rp, tp), x_rpnp):
            sol = least_squares(residuals, x0, method="lm", max_nfev=10 * cfg.iterations)
            c = float(np.sum(sol.fun**2))
            if np.isfinite(c) and c < best_cost:
                best_x, best_cost = sol.x, c
        if best_cost < rpnp_cost - cfg.min_improvement:
            R[i] = Rotation.from_rotvec(best_x[:3]).as_matrix() @ Rp
            t[i] = best_x[3:]
            changed[i] = True
    return R, t, changed
