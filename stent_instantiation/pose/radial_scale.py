"""Radial compression of the deployed stent segments, estimated jointly with their poses.

A stent graft is oversized against the vessel it seals (typically by 10-20 %), so the
vessel wall compresses every deployed stent segment radially: its markers sit at
``s * r`` from the segment axis (``s < 1``) while their heights along the axis stay as
designed. RPnP with the design's marker positions reads a radially compressed segment as
a *farther* rigid one -- a ring 10 % smaller looks like a ring 10 % farther away, about
80 mm at the usual 785 mm source distance -- and the mesh built at the design radius is
too wide by ``(1 - s) r`` everywhere (1.5 mm on a 15 mm radius at ``s = 0.9``).

The design's markers sit at different heights along each segment (typically ±5-7 mm),
which separates the two: the axial spread of a segment's markers gives its depth, the
radial spread its radius. Each posed segment's pose is therefore refined with one more
parameter, its radial scale:

    p_cam = R @ diag(s, s, 1) @ p_seg + t,

by Gauss-Newton on the reprojection error of its markers (``marker_sigma_px``: the
expected centre error, mostly marker drift) plus a hierarchical prior: every segment's
``log s`` is close to the graft's common ``log s_bar`` (``segment_sigma``: segments in
one vessel are compressed alike) and ``log s_bar`` is weakly close to 0 (``graft_sigma``).
All segments are solved in one linear system per iteration (each segment's 7 unknowns
plus the shared ``log s_bar``, eliminated by a Schur complement), so a segment seen along
its axis -- where radius and depth cannot be told apart -- takes the graft's scale.

Exact data of an uncompressed graft give ``s = 1`` and leave the poses unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.pose.refine import LMOptions, ScalePrior, refine_poses

#: The fit's step control: damping ``H_ii <- H_ii + 1e-9 (1 + H_ii)``, a step halved up
#: to five times until the joint cost does not rise, stop when it falls by at most
#: ``1e-7 E + 1e-15``; depths below 1e-6 mm are clamped and refused; singular normal
#: equations raise (the poses are then kept).
_FIT = LMOptions(
    damping=1e-9,
    damping_floor=1e-9,
    stop_rtol=None,
    converge_rtol=1e-7,
    converge_atol=1e-15,
    min_depth=1e-6,
    halvings=5,
    accept_ties=True,
    pinv_fallback=False,
)


class RadialScaleError(StentInstantiationError):
    """Bad input to :func:`estimate_radial_scale`."""


@dataclass(frozen=True)
class RadialScaleConfig:
    """Options of :func:`estimate_radial_scale`.

    Attributes:
        enabled: estimate the radial scale (False: every segment keeps ``s = 1`` and its
            RPnP pose).
        marker_sigma_px: error of one marker's centre in the image (px): detection noise
            plus marker drift. None: estimated from the residuals of a first solve (pooled
            over the segments, ``sum r^2 / (2 N - 7 B)``, at least
            ``min_marker_sigma_px``) after a first solve of at most 2 iterations, then
            solved again with it.
        initial_marker_sigma_px: the first solve's value when ``marker_sigma_px`` is None.
        min_marker_sigma_px: lower bound of the estimated value.
        segment_sigma: standard deviation of a segment's ``log s`` around the graft's
            common value.
        graft_sigma: standard deviation of the graft's common ``log s`` around 0 (no
            compression); None: no prior (exact data stay exact).
        min_scale, max_scale: the estimate is clipped to this range.
        iterations: Gauss-Newton iterations.
        min_markers: segments with fewer markers keep the graft's scale and are not
            refined.
    """

    enabled: bool = True
    marker_sigma_px: float | None = None
    initial_marker_sigma_px: float = 2.0
    min_marker_sigma_px: float = 0.25
    segment_sigma: float = 0.02
    graft_sigma: float | None = 0.1
    min_scale: float = 0.6
    max_scale: float = 1.4
    iterations: int = 8
    min_markers: int = 4

    def __post_init__(self) -> None:
        checks = {
            "marker_sigma_px": self.marker_sigma_px is None or self.marker_sigma_px > 0,
            "initial_marker_sigma_px": self.initial_marker_sigma_px > 0,
            "min_marker_sigma_px": self.min_marker_sigma_px > 0,
            "segment_sigma": self.segment_sigma > 0,
            "graft_sigma": self.graft_sigma is None or self.graft_sigma > 0,
            "min_scale": 0 < self.min_scale <= 1.0,
            "max_scale": self.max_scale >= 1.0,
            "iterations": self.iterations >= 0,
            "min_markers": self.min_markers >= 3,
        }
        for name, ok in checks.items():
            if not ok:
                raise RadialScaleError(
                    f"RadialScaleConfig.{name} is out of range: {getattr(self, name)!r}"
                )


@dataclass(frozen=True)
class RadialScaleResult:
    """Refined poses and radial scales (camera frame, mm).

    Attributes:
        R: ``(n, 3, 3)`` rotations, segment frame -> camera frame.
        t: ``(n, 3)`` translations (mm).
        scale: ``(n,)`` radial scale of each segment (1: as designed).
        scale_sd: ``(n,)`` its posterior standard deviation (of ``log s``, ~relative).
        graft_scale: the graft's common radial scale.
        refined: ``(n,)`` bool, segments whose pose was refined here.
        rms_px: ``(n,)`` reprojection RMS after refinement (px; NaN where not refined).
        marker_sigma_px: the marker centre error used (given or estimated), px.
    """

    R: np.ndarray
    t: np.ndarray
    scale: np.ndarray
    scale_sd: np.ndarray
    graft_scale: float
    refined: np.ndarray
    rms_px: np.ndarray
    marker_sigma_px: float = float("nan")


def _check_shapes(
    R: np.ndarray, t: np.ndarray, P: np.ndarray, obs: np.ndarray, seen: np.ndarray
) -> None:
    """Raise :class:`RadialScaleError` unless the shapes of the inputs correspond."""
    n = len(R)
    if (
        R.shape != (n, 3, 3)
        or t.shape != (n, 3)
        or P.ndim != 3
        or P.shape[0] != n
        or P.shape[2] != 3
        or obs.shape != (*P.shape[:2], 2)
        or seen.shape != P.shape[:2]
    ):
        raise RadialScaleError(
            "estimate_radial_scale needs R (n, 3, 3), t (n, 3), markers_local (n, m, 3), "
            f"observed_xy (n, m, 2), observed (n, m); got R {R.shape}, t {t.shape}, "
            f"markers_local {P.shape}, observed_xy {obs.shape}, observed {seen.shape}"
        )


def estimate_radial_scale(
    R: np.ndarray,
    t: np.ndarray,
    markers_local: np.ndarray,
    observed_xy: np.ndarray,
    observed: np.ndarray,
    focal_px: Sequence[float] | np.ndarray,
    usable: np.ndarray | None = None,
    config: RadialScaleConfig | None = None,
) -> RadialScaleResult:
    """Refine segment poses with one radial scale each (module docstring).

    Args:
        R: ``(n, 3, 3)`` initial rotations (RPnP), segment -> camera frame.
        t: ``(n, 3)`` initial translations (mm).
        markers_local: ``(n, m, 3)`` the design's markers in each segment's frame (mm).
        observed_xy: ``(n, m, 2)`` their observed centres in normalised image coordinates
            (:func:`~stent_instantiation.geometry.carm.pixels_to_normalized`); ignored where not
            ``observed``.
        observed: ``(n, m)`` bool, which markers have a centre.
        focal_px: ``(fx, fy)`` focal lengths (px), to weigh residuals in pixels.
        usable: ``(n,)`` bool, segments with a pose to refine (default: finite poses).
        config: :class:`RadialScaleConfig`.

    Returns:
        :class:`RadialScaleResult`. Segments that are not usable or have fewer than
        ``min_markers`` markers keep their pose and get the graft's scale. If the fit's
        linear system is singular (a degenerate layout), every pose is returned unchanged
        with scale 1 and ``refined`` all False.

    Raises:
        RadialScaleError: inconsistent shapes.
    """
    cfg = config or RadialScaleConfig()
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    P = np.asarray(markers_local, dtype=float)
    obs = np.asarray(observed_xy, dtype=float)
    seen = np.asarray(observed, dtype=bool)
    n = len(R)
    _check_shapes(R, t, P, obs, seen)
    if usable is None:
        usable = np.all(np.isfinite(R), axis=(1, 2)) & np.all(np.isfinite(t), axis=1)
    usable = np.asarray(usable, dtype=bool) & (seen.sum(axis=1) >= cfg.min_markers)
    f = np.asarray(focal_px, dtype=float).reshape(2)
    scale = np.ones(n)
    sd = np.full(n, cfg.graft_sigma if cfg.graft_sigma is not None else np.inf)
    rms = np.full(n, np.nan)
    R_out, t_out = R.copy(), t.copy()
    idx = np.flatnonzero(usable)
    if not cfg.enabled or len(idx) == 0:
        return RadialScaleResult(R_out, t_out, scale, sd, 1.0, np.zeros(n, bool), rms)

    Pb = P[idx]
    ob = np.where(seen[idx][..., None], obs[idx], 0.0)
    sb = seen[idx]
    sigma = cfg.marker_sigma_px or cfg.initial_marker_sigma_px
    # With sigma to be estimated, the first pass only needs to get near the minimum.
    first = (
        cfg if cfg.marker_sigma_px is not None else replace(cfg, iterations=min(cfg.iterations, 2))
    )
    try:
        Rb, tb, ls, g, r, normal = _solve(
            R[idx], t[idx], np.zeros(len(idx)), 0.0, Pb, ob, sb, f, sigma, first
        )
        if cfg.marker_sigma_px is None:
            pix = r * sigma
            dof = 2 * int(sb.sum()) - 7 * len(idx)
            if dof > 0:
                sigma = max(float(np.sqrt(np.sum(pix * pix) / dof)), cfg.min_marker_sigma_px)
                Rb, tb, ls, g, r, normal = _solve(Rb, tb, ls, g, Pb, ob, sb, f, sigma, cfg)
    except np.linalg.LinAlgError:
        # A degenerate marker layout (e.g. every centre merged into one): keep the RPnP
        # poses at the design radius rather than fail the frame.
        return RadialScaleResult(R_out, t_out, scale, sd, 1.0, np.zeros(n, bool), rms)

    R_out[idx], t_out[idx] = Rb, tb
    scale[:] = np.exp(g)
    scale[idx] = np.exp(ls)
    try:
        cov = np.linalg.inv(normal)
        sd[idx] = np.sqrt(np.maximum(cov[:, 6, 6], 0.0))
    except np.linalg.LinAlgError:
        pass
    pix = r * sigma
    cnt = np.maximum(seen[idx].sum(axis=1), 1)
    rms[idx] = np.sqrt(np.einsum("bmi,bmi->b", pix, pix) / cnt)
    refined = np.zeros(n, bool)
    refined[idx] = True
    return RadialScaleResult(R_out, t_out, scale, sd, float(np.exp(g)), refined, rms, sigma)


def _solve(
    Rb: np.ndarray,
    tb: np.ndarray,
    ls: np.ndarray,
    g: float,
    Pb: np.ndarray,
    ob: np.ndarray,
    sb: np.ndarray,
    f: np.ndarray,
    sigma: float,
    cfg: RadialScaleConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
    """The joint fit (module docstring) of the ``B`` usable segments.

    Args:
        Rb: ``(B, 3, 3)`` initial rotations.
        tb: ``(B, 3)`` initial translations (mm).
        ls: ``(B,)`` initial ``log s``.
        g: initial ``log s_bar``.
        Pb: ``(B, m, 3)`` design markers (segment frame, mm).
        ob: ``(B, m, 2)`` observed centres (normalised; 0 where not observed).
        sb: ``(B, m)`` bool, observed.
        f: ``(2,)`` focal lengths (px).
        sigma: marker centre error (px).
        cfg: the options (priors, bounds, iterations).

    Returns:
        ``R, t, log s, log s_bar``, the residuals ``(B, m, 2)`` in units of ``sigma``
        and the per-segment normal matrices ``(B, 7, 7)`` of the last linearisation.

    Raises:
        numpy.linalg.LinAlgError: a singular Gauss-Newton system (refine_poses).
    """
    prior = ScalePrior(
        log_scale=ls,
        log_graft_scale=g,
        segment_sigma=cfg.segment_sigma,
        graft_sigma=cfg.graft_sigma,
        log_bounds=(float(np.log(cfg.min_scale)), float(np.log(cfg.max_scale))),
    )
    res = refine_poses(
        Rb,
        tb,
        Pb,
        ob,
        weights=sb.astype(float) / sigma,
        focal=f,
        scale=prior,
        options=replace(_FIT, iterations=cfg.iterations),
    )
    return res.R, res.t, res.log_scale, res.log_graft_scale, res.residuals, res.normal_matrix
