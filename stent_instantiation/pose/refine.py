"""Damped Gauss-Newton (Levenberg-Marquardt) refinement of camera poses: the package's one.

Every pose refinement of the package runs here: RPnP's step 9 (:mod:`.rpnp`, batched and
for the single-problem fast path), the classifier's warm start
(:mod:`stent_instantiation.classify.poses`) and the radial-scale fit
(:mod:`.radial_scale`). Rotations are updated through :func:`.so3.exp`.
:func:`refine_one` is the same iteration for one rigid, unweighted problem on Python
floats (RPnP's single call; see the comment above it for why it exists);
:func:`refine_evaluated` is :func:`refine_poses` for rigid, unweighted problems whose
start the caller has already projected (RPnP's batched step 9).

**Problem.** ``B`` problems (a batch axis) of ``n`` points each. Problem ``b`` has a pose
``R_b, t_b`` and, optionally, a radial scale ``s_b = exp(l_b)``; its points in the camera
frame are ``X_bj = R_b diag(s_b, s_b, 1) P_bj + t_b`` and its residuals

    r_bj = c_bj ∘ (π(X_bj) - m_bj),   π(X) = (X_x / X_z, X_y / X_z),

with ``m_bj`` normalised image points and ``c_bj = focal ∘ w_bj`` a per-point, per-axis
factor (``focal``: the focal lengths, for residuals in pixels; ``w``: weights, e.g. a
0/1 mask or ``1 / σ``; both optional, 1 by default). The cost of a problem is
``E_b = Σ_j |r_bj|²``. With the scale unknown (a :class:`ScalePrior`) the problems are
coupled by a hierarchical prior -- every ``l_b`` close to the graft's common ``l̄``
(precision ``1 / σ_s²``), ``l̄`` close to 0 (``1 / σ_g²``) -- and minimised jointly:
``E = Σ_b E_b + Σ_b (l_b - l̄)² / σ_s² + l̄² / σ_g²``.

**Step.** The unknowns of a problem are ``(ω, δt[, δl])`` with ``R <- exp([ω]x) R``,
``t <- t + δt``, ``l <- clip(l + δl)``. Per iteration: the Jacobian ``J`` of the
residuals (closed form, below), the normal equations ``H = J^T J``, ``g = J^T r`` (plus
the prior's terms), the damping ``H_ii <- H_ii (1 + λ) + μ`` (a Levenberg-Marquardt step
with fixed damping) and the step ``δ = -H⁻¹ g`` per problem -- with the scale, the shared
``δl̄`` first, through the Schur complement of the block-diagonal ``H``. Without the
scale every problem is accepted or stopped on its own (an active set); with it, the
batch as a whole.

**Jacobian.** With ``Y = X - t``, ``p = π(X) / X_z`` and ``ι = 1 / X_z``, the rows of
``∂π / ∂(ω, δt)`` are ``(-p_x Y_y, Y_z ι + p_x Y_x, -Y_y ι, ι, 0, -p_x)`` (u) and
``(-Y_z ι - p_y Y_y, p_y Y_x, Y_x ι, 0, ι, -p_y)`` (v), i.e. ``ι [I | -π] (-[Y]x | I)``;
the scale column is ``ι Q_xy - p Q_z`` with ``Q = ∂X / ∂l = R [s P_x, s P_y, 0]``.

**Acceptance and stopping** (:class:`LMOptions`): a step is taken only if it lowers the
cost (or keeps it, ``accept_ties``) and leaves every point deeper than ``min_depth``;
otherwise it is halved up to ``halvings`` times, then the problem stops. A problem also
stops when the predicted decrease ``-g·δ`` is below ``stop_rtol E + n stop_atol``
(before the step), when the actual decrease is below ``converge_rtol E +
converge_atol`` (after it), or after ``iterations`` steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stent_instantiation.pose import so3
from stent_instantiation.pose.cholesky6 import solve_spd6

__all__ = [
    "LMOptions",
    "RefineResult",
    "ScalePrior",
    "project",
    "refine_evaluated",
    "refine_one",
    "refine_poses",
]


@dataclass(frozen=True)
class LMOptions:
    """Step control of :func:`refine_poses` (module docstring, "Acceptance and stopping").

    The defaults are RPnP's refinement (step 9 of :mod:`.rpnp`).

    Attributes:
        iterations: at most this many steps.
        damping: relative damping ``λ`` of the diagonal of ``H``.
        damping_floor: absolute damping ``μ`` of the diagonal (units of ``H``).
        stop_rtol: stop a problem when the predicted decrease ``-g·δ`` is at most
            ``stop_rtol E + n stop_atol``; None: no such test.
        stop_atol: per point, see ``stop_rtol``.
        converge_rtol: stop when an accepted step lowered the cost by at most
            ``converge_rtol E + converge_atol``; None: no such test.
        converge_atol: see ``converge_rtol``.
        min_depth: a step is taken only if every point's depth stays above this (mm);
            when > 0, smaller depths are also clamped to it in the residuals, so that a
            start with a point behind the camera still gets a finite step.
        halvings: how many times a rejected step is halved and tried again.
        accept_ties: also take a step that leaves the cost unchanged.
        pinv_fallback: solve singular normal equations by the pseudo-inverse (else
            :class:`numpy.linalg.LinAlgError` propagates).
    """

    iterations: int = 5
    damping: float = 1e-6
    damping_floor: float = 1e-300
    stop_rtol: float | None = 1e-8
    stop_atol: float = 1e-30
    converge_rtol: float | None = None
    converge_atol: float = 0.0
    min_depth: float = 0.0
    halvings: int = 0
    accept_ties: bool = False
    pinv_fallback: bool = True


@dataclass(frozen=True)
class ScalePrior:
    """The radial-scale unknowns and their hierarchical prior (module docstring).

    Attributes:
        log_scale: ``(B,)`` initial ``l_b = log s_b`` of every problem.
        log_graft_scale: initial common ``l̄``.
        segment_sigma: standard deviation ``σ_s`` of ``l_b`` around ``l̄``.
        graft_sigma: standard deviation ``σ_g`` of ``l̄`` around 0; None: no prior.
        log_bounds: ``(lo, hi)``: ``l_b`` and ``l̄`` are clipped to this range.
    """

    log_scale: np.ndarray
    log_graft_scale: float
    segment_sigma: float
    graft_sigma: float | None
    log_bounds: tuple[float, float]


@dataclass(frozen=True)
class RefineResult:
    """Output of :func:`refine_poses` for ``B`` problems.

    Attributes:
        R: ``(B, 3, 3)`` refined rotations.
        t: ``(B, 3)`` refined translations.
        cost: ``(B,)`` final ``E_b`` (weighted reprojection cost, without the prior).
        residuals: ``(B, n, 2)`` final weighted residuals ``r_bj`` (None without a
            :class:`ScalePrior`: recompute them from ``R, t`` where needed).
        log_scale: ``(B,)`` final ``l_b`` (None without a :class:`ScalePrior`).
        log_graft_scale: final ``l̄`` (None without a :class:`ScalePrior`).
        normal_matrix: ``(B, 7, 7)`` the damped normal matrices ``H`` (prior included)
            of the last linearisation, for the posterior covariance; zeros if no
            iteration ran (None without a :class:`ScalePrior`).
    """

    R: np.ndarray
    t: np.ndarray
    cost: np.ndarray
    residuals: np.ndarray | None = None
    log_scale: np.ndarray | None = None
    log_graft_scale: float | None = None
    normal_matrix: np.ndarray | None = None


def project(R: np.ndarray, t: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera points ``X = P R^T + t`` ``(..., n, 3)`` and their projections ``(..., n, 2)``.

    Args:
        R: ``(..., 3, 3)`` rotations.
        t: ``(..., 3)`` translations.
        P: ``(..., n, 3)`` object points.

    Returns:
        ``X`` and ``π(X) = X_xy / X_z`` (normalised image coordinates).
    """
    X = P @ R.swapaxes(-1, -2) + t[..., None, :]
    return X, X[..., :2] / X[..., 2:3]


def _all(mask: np.ndarray) -> bool:
    """``mask.all()`` for a 1-D bool array (cheaper for the tiny arrays of one problem)."""
    return np.count_nonzero(mask) == mask.size


def _solve(A: np.ndarray, b: np.ndarray, pinv_fallback: bool) -> np.ndarray:
    """Batched ``A x = b`` for ``A (M, k, k)``, ``b (M, k)`` or ``(M, k, c)``."""
    vec = b.ndim == A.ndim - 1
    rhs = b[..., None] if vec else b
    try:
        x = np.linalg.solve(A, rhs)
    except np.linalg.LinAlgError:
        if not pinv_fallback:
            raise
        x = np.linalg.pinv(A) @ rhs
    return x[..., 0] if vec else x


def _evaluate(
    R: np.ndarray,
    t: np.ndarray,
    P: np.ndarray,
    m: np.ndarray,
    c: np.ndarray | None,
    ls: np.ndarray | None,
    min_depth: float,
) -> tuple[np.ndarray, ...]:
    """Camera points, projections, weighted residuals, costs ``(M,)`` and ``Q`` (or None)."""
    if ls is None:
        X, proj = project(R, t, P)
        Q = None
    else:
        SP = P.copy()
        SP[..., :2] *= np.exp(ls)[:, None, None]
        X, proj = project(R, t, SP)
        Q = SP[..., :2] @ np.swapaxes(R[:, :, :2], 1, 2)
    if min_depth > 0.0:
        proj = X[..., :2] / np.maximum(X[..., 2:3], min_depth)
    r = proj - m
    if c is not None:
        r = r * c
    return X, proj, r, np.einsum("mni,mni->m", r, r), Q


#: ``_jacobian`` assembles ``J`` through :data:`_FEATURES_TO_J` up to this many points.
_SMALL_JACOBIAN = 32
#: The rows (u then v) of ``∂π / ∂(ω, δt)`` as signed copies of the features
#: ``[p_x Y, p_y Y, Y ι, ι, p_x, p_y]`` (module docstring, "Jacobian"); the two entries
#: with two terms are sums of two features. A product by this 0 / ±1 matrix adds exact
#: terms only, so ``features @ _FEATURES_TO_J`` is the entry-by-entry Jacobian bit for bit.
_FEATURES_TO_J = np.zeros((12, 2, 6))
for (_f, _row, _col), _sign in {
    (1, 0, 0): -1.0,  # -p_x Y_y
    (8, 0, 1): 1.0,  # Y_z ι + p_x Y_x
    (0, 0, 1): 1.0,
    (7, 0, 2): -1.0,  # -Y_y ι
    (9, 0, 3): 1.0,  # ι
    (10, 0, 5): -1.0,  # -p_x
    (8, 1, 0): -1.0,  # -Y_z ι - p_y Y_y
    (4, 1, 0): -1.0,
    (3, 1, 1): 1.0,  # p_y Y_x
    (6, 1, 2): 1.0,  # Y_x ι
    (9, 1, 4): 1.0,  # ι
    (11, 1, 5): -1.0,  # -p_y
}.items():
    _FEATURES_TO_J[_f, _row, _col] = _sign
_FEATURES_TO_J = _FEATURES_TO_J.reshape(12, 12)


def _jacobian(
    X: np.ndarray,
    proj: np.ndarray,
    t: np.ndarray,
    Q: np.ndarray | None,
    c: np.ndarray | None,
    min_depth: float,
) -> np.ndarray:
    """``(M, 2n, p)`` Jacobian of the residuals in ``(ω, δt[, δl])`` (module docstring).

    For up to :data:`_SMALL_JACOBIAN` points in all it is one product of a feature matrix
    (fewer NumPy calls, which dominate for one small problem), otherwise entry by entry
    (less arithmetic); both give the same numbers.
    """
    M, n, _ = X.shape
    Y = X - t[:, None, :]  # R S P
    iz = 1.0 / (X[..., 2] if min_depth <= 0.0 else np.maximum(X[..., 2], min_depth))
    if M * n <= _SMALL_JACOBIAN:
        p = proj * iz[..., None]  # π / Z
        F = np.concatenate(
            [
                (p[..., :, None] * Y[..., None, :]).reshape(M, n, 6),
                Y * iz[..., None],
                iz[..., None],
                p,
            ],
            axis=-1,
        )
        J = (F.reshape(M * n, 12) @ _FEATURES_TO_J).reshape(M, n, 2, 6)
        px, py = p[..., 0], p[..., 1]
    else:
        Yx, Yy, Yz = Y[..., 0], Y[..., 1], Y[..., 2]
        px, py = proj[..., 0] * iz, proj[..., 1] * iz  # π / Z
        J = np.empty((M, n, 2, 6))
        J[..., 0, 0] = -px * Yy
        J[..., 0, 1] = Yz * iz + px * Yx
        J[..., 0, 2] = -Yy * iz
        J[..., 0, 3] = iz
        J[..., 0, 4] = 0.0
        J[..., 0, 5] = -px
        J[..., 1, 0] = -Yz * iz - py * Yy
        J[..., 1, 1] = py * Yx
        J[..., 1, 2] = Yx * iz
        J[..., 1, 3] = 0.0
        J[..., 1, 4] = iz
        J[..., 1, 5] = -py
    if Q is not None:
        ds = np.empty((M, n, 2, 1))
        ds[..., 0, 0] = Q[..., 0] * iz - px * Q[..., 2]
        ds[..., 1, 0] = Q[..., 1] * iz - py * Q[..., 2]
        J = np.concatenate([J, ds], axis=-1)
    if c is not None:
        J *= c[..., None]
    return J.reshape(M, 2 * n, J.shape[-1])


class _Batch:
    """The problems still iterating (the active set), their state and the outputs.

    ``R, t, ls, X, proj, r, cost, Q`` are the active problems' current (accepted) state.
    Until a problem stops early they are the outputs; from then on ``idx`` maps the
    active problems to the rows of ``out`` (``R, t, cost``), written when a problem
    stops and at the end. ``gs`` is the shared ``l̄`` (with a :class:`ScalePrior`; the
    coupled problems never stop one by one).
    """

    #: What a step needs of the active problems (before it), and the next linearisation.
    _STEP = ("R", "t", "P", "m", "c", "ls", "cost")
    _LINEARISE = (*_STEP, "X", "proj", "r", "Q")

    def __init__(
        self,
        R: np.ndarray,
        t: np.ndarray,
        P: np.ndarray,
        m: np.ndarray,
        c: np.ndarray | None,
        prior: ScalePrior | None,
        min_depth: float,
        evaluated: tuple[np.ndarray, ...] | None = None,
    ) -> None:
        self.P, self.m, self.c = P, m, c
        self.ls = None if prior is None else np.array(prior.log_scale, dtype=float)
        self.gs = None if prior is None else float(prior.log_graft_scale)
        self.R, self.t = R, t
        if evaluated is None:
            evaluated = _evaluate(R, t, P, m, c, self.ls, min_depth)
        self.X, self.proj, self.r, self.cost, self.Q = evaluated
        self.idx: np.ndarray | None = None  # None: every problem still active, in order
        self.out: list[np.ndarray] | None = None

    def set_state(self, state: tuple, sel: np.ndarray | None = None) -> None:
        """Take ``state = (R, t, ls, X, proj, r, cost, Q)`` (rows ``sel`` of the active set)."""
        if sel is None:
            self.R, self.t, self.ls, self.X, self.proj, self.r, self.cost, self.Q = state
            return
        names = ("R", "t", "ls", "X", "proj", "r", "cost", "Q")
        for name, value in zip(names, state, strict=True):
            if value is not None:
                current = getattr(self, name).copy()  # never write into the caller's arrays
                current[sel] = value
                setattr(self, name, current)

    def advance(self, state: tuple, take: np.ndarray, go: np.ndarray) -> None:
        """Take the trial ``state`` where ``take``, then stop every problem not in ``go``.

        ``go`` is a subset of ``take``: a problem that does not take its step stops with
        its current state, one that takes it but does not go on stops with the new one.
        """
        if _all(take):
            self.set_state(state)
            if not _all(go):
                self.keep(np.flatnonzero(go))
            return
        rows = np.arange(len(self.R)) if self.idx is None else self.idx
        current = (self.R, self.t, self.cost)
        self.set_state(state)
        self.keep(np.flatnonzero(go))  # writes the rows that stop, from the trial state
        for out, value in zip(self.out, current, strict=True):
            out[rows[~take]] = value[~take]  # those that did not take it: their own state

    def keep(self, rows: np.ndarray, fields: tuple[str, ...] = _LINEARISE) -> None:
        """Stop every active problem but ``rows`` (indices into the active set).

        Only ``fields`` of the state are kept for the active problems (the others are
        stale from then on).
        """
        if self.idx is None:
            self.idx = np.arange(len(self.R))
            self.out = [self.R.copy(), self.t.copy(), self.cost.copy()]
        else:
            gone = np.ones(len(self.idx), bool)
            gone[rows] = False
            self.write(gone)
        self.idx = self.idx[rows]
        for name in fields:
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, value[rows])

    def write(self, sel: np.ndarray | slice = slice(None)) -> None:
        """Copy the state of the active problems ``sel`` to the outputs."""
        if self.idx is None:
            return
        rows = self.idx[sel]
        for out, value in zip(self.out, (self.R, self.t, self.cost), strict=True):
            out[rows] = value[sel]

    def outputs(self, R_in: np.ndarray, t_in: np.ndarray) -> tuple[np.ndarray, ...]:
        """``R, t, cost`` of every problem (after :meth:`write`); never the inputs."""
        if self.out is not None:
            return tuple(self.out)
        R = self.R.copy() if self.R is R_in else self.R
        t = self.t.copy() if self.t is t_in else self.t
        return R, t, self.cost


class _Coupling:
    """The shared unknown ``l̄`` and the prior that ties the problems (:class:`ScalePrior`)."""

    def __init__(self, prior: ScalePrior) -> None:
        self.ps = 1.0 / prior.segment_sigma**2
        self.pg = 0.0 if prior.graft_sigma is None else 1.0 / prior.graft_sigma**2
        self.lo, self.hi = prior.log_bounds

    def total(self, cost: np.ndarray, ls: np.ndarray, gs: float) -> float:
        """The joint cost ``E`` (module docstring)."""
        return float(np.sum(cost) + self.ps * np.sum((ls - gs) ** 2) + self.pg * gs * gs)

    def add_prior(self, H: np.ndarray, g: np.ndarray, ls: np.ndarray, gs: float) -> None:
        """The prior's ``(l_b - l̄)²`` terms on the ``l_b`` rows of ``H, g`` (in place)."""
        H[:, 6, 6] += self.ps
        g[:, 6] += self.ps * (ls - gs)

    def solve(
        self, H: np.ndarray, g: np.ndarray, ls: np.ndarray, gs: float, pinv: bool
    ) -> tuple[np.ndarray, float]:
        """Steps ``δ (B, 7)`` and ``δl̄`` of the coupled system (Schur complement on ``l̄``).

        The full system is ``[[H, h], [h^T, h_gg]] [δ; δl̄] = -[g; g_g]`` with the
        coupling column ``h_b = -σ_s⁻² e_7`` of every problem, ``h_gg = B σ_s⁻² + σ_g⁻²``
        and ``g_g = -σ_s⁻² Σ_b (l_b - l̄) + σ_g⁻² l̄``.
        """
        B = len(H)
        hgb = np.zeros((B, 7))
        hgb[:, 6] = -self.ps
        sol = _solve(H, np.stack([hgb, g], axis=-1), pinv)  # H⁻¹ [h g], (B, 7, 2)
        s_gg = B * self.ps + self.pg - np.einsum("bi,bi->", hgb, sol[..., 0])
        s_rhs = -self.ps * np.sum(ls - gs) + self.pg * gs - np.einsum("bi,bi->", hgb, sol[..., 1])
        dg = -s_rhs / s_gg if s_gg > 0 else 0.0
        return -(sol[..., 1] + sol[..., 0] * dg), dg


def refine_poses(
    R: np.ndarray,
    t: np.ndarray,
    points_object: np.ndarray,
    points_normalized: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    focal: float | tuple[float, float] | np.ndarray | None = None,
    scale: ScalePrior | None = None,
    options: LMOptions | None = None,
) -> RefineResult:
    """Refine ``B`` poses on their reprojection error (module docstring).

    Args:
        R: ``(B, 3, 3)`` initial rotations, object -> camera frame.
        t: ``(B, 3)`` initial translations (unit of the object points, mm here).
        points_object: ``(B, n, 3)`` object points.
        points_normalized: ``(B, n, 2)`` their observed normalised image coordinates.
        weights: ``(B, n)`` per-point weights of the residuals (default 1; 0 ignores a
            point).
        focal: focal length(s) ``f`` or ``(fx, fy)`` in pixels: residuals in pixels
            (default 1: normalised units).
        scale: the radial-scale unknowns and their prior (7 unknowns per problem plus
            the shared one, solved jointly); None: rigid poses, 6 unknowns each.
        options: :class:`LMOptions` (default: RPnP's).

    Returns:
        :class:`RefineResult`.

    Raises:
        ValueError: ``options.stop_rtol`` together with ``scale`` (a per-problem stop
            has no meaning for coupled problems).
        numpy.linalg.LinAlgError: singular normal equations and not
            ``options.pinv_fallback``.
    """
    opts = options or _RPNP_OPTIONS
    if scale is not None and opts.stop_rtol is not None:
        raise ValueError("refine_poses: stop_rtol is per problem; use converge_rtol with scale")
    P = np.asarray(points_object, dtype=float)
    m = np.asarray(points_normalized, dtype=float)
    c = None
    if focal is not None or weights is not None:
        f = np.broadcast_to(np.asarray(1.0 if focal is None else focal, dtype=float), (2,))
        w = np.ones(P.shape[:2]) if weights is None else np.asarray(weights, dtype=float)
        c = w[..., None] * f
    R, t = np.asarray(R, dtype=float), np.asarray(t, dtype=float)
    b = _Batch(R, t, P, m, c, scale, opts.min_depth)
    cp = None if scale is None else _Coupling(scale)
    H = _iterate(b, cp, opts)
    out = b.outputs(R, t)
    if cp is None:
        return RefineResult(*out)
    if H is None:
        H = np.zeros((len(b.R), 7, 7))
    return RefineResult(*out, b.r, b.ls, b.gs, H)


def refine_evaluated(
    R: np.ndarray,
    t: np.ndarray,
    points_object: np.ndarray,
    points_normalized: np.ndarray,
    camera_points: np.ndarray,
    projections: np.ndarray,
    cost: np.ndarray,
    options: LMOptions | None = None,
) -> RefineResult:
    """:func:`refine_poses` of rigid, unweighted problems whose start is already projected.

    Args:
        R: ``(B, 3, 3)`` initial rotations, object -> camera frame.
        t: ``(B, 3)`` initial translations.
        points_object: ``(B, n, 3)`` object points.
        points_normalized: ``(B, n, 2)`` their observed normalised image coordinates.
        camera_points: ``(B, n, 3)`` ``X`` of :func:`project` of the start.
        projections: ``(B, n, 2)`` its ``π(X)``.
        cost: ``(B,)`` ``Σ_j |π(X_j) - m_j|²`` of the start.
        options: :class:`LMOptions` (default: RPnP's); ``min_depth`` must be 0.

    Returns:
        :class:`RefineResult`, that of :func:`refine_poses` bit for bit when the start's
        arrays are computed as :func:`refine_poses` computes them (:func:`project`,
        then the cost as ``einsum("bni,bni->b", r, r)`` of ``r = π(X) - m``); it saves
        that evaluation where the caller has it (RPnP's step 8).

    Raises:
        ValueError: ``min_depth`` other than 0.
    """
    opts = options or _RPNP_OPTIONS
    if opts.min_depth != 0.0:
        raise ValueError("refine_evaluated: min_depth must be 0")
    P = np.asarray(points_object, dtype=float)
    m = np.asarray(points_normalized, dtype=float)
    r = projections - m
    b = _Batch(R, t, P, m, None, None, 0.0, (camera_points, projections, r, cost, None))
    _iterate(b, None, opts)
    return RefineResult(*b.outputs(R, t))


_RPNP_OPTIONS = LMOptions()


def _iterate(b: _Batch, cp: _Coupling | None, opts: LMOptions) -> np.ndarray | None:
    """The iterations; returns the last damped normal matrices (None if none ran)."""
    n = b.P.shape[1]
    H = None
    for _ in range(opts.iterations):
        H, g = _normal_equations(b, cp, opts)
        if cp is None:
            delta, dg = _solve(H, -g, opts.pinv_fallback), 0.0
        else:
            delta, dg = cp.solve(H, g, b.ls, b.gs, opts.pinv_fallback)
        if opts.stop_rtol is not None:
            go = -np.einsum("mi,mi->m", g, delta) > opts.stop_rtol * b.cost + n * opts.stop_atol
            if not _all(go):
                keep = np.flatnonzero(go)
                if keep.size == 0:
                    break
                b.keep(keep, _Batch._STEP)
                delta = delta[keep]
        if not (_step(b, delta, opts) if cp is None else _step_coupled(b, delta, dg, cp, opts)):
            break
    b.write()
    return H


def _normal_equations(
    b: _Batch, cp: _Coupling | None, opts: LMOptions
) -> tuple[np.ndarray, np.ndarray]:
    """Damped ``H = J^T J`` ``(M, p, p)`` and ``g = J^T r`` ``(M, p)``, prior included."""
    J = _jacobian(b.X, b.proj, b.t, b.Q, b.c, opts.min_depth)
    JT = J.swapaxes(1, 2)
    H = JT @ J
    g = (JT @ b.r.reshape(*J.shape[:2], 1))[..., 0]
    if cp is not None:
        cp.add_prior(H, g, b.ls, b.gs)
    p = H.shape[-1]
    diag = H.reshape(len(H), p * p)[:, :: p + 1]  # a view of every H_ii
    diag *= 1.0 + opts.damping
    diag += opts.damping_floor
    return H, g


def _trial(
    b: _Batch, rows: np.ndarray | None, d: np.ndarray, cp: _Coupling | None, opts: LMOptions
) -> tuple[tuple, np.ndarray]:
    """The state after the step ``d`` of the active problems ``rows`` (None: all).

    Returns ``(R, t, ls, X, proj, r, cost, Q)`` and whether each problem keeps its
    points deeper than ``min_depth``.
    """
    R, t, P, m, c = b.R, b.t, b.P, b.m, b.c
    if rows is not None:
        R, t, P, m = R[rows], t[rows], P[rows], m[rows]
        c = None if c is None else c[rows]
    R_new = so3.exp(d[:, :3]) @ R
    t_new = t + d[:, 3:6]
    ls_new = None if cp is None else np.clip(b.ls + d[:, 6], cp.lo, cp.hi)
    X, proj, r, cost, Q = _evaluate(R_new, t_new, P, m, c, ls_new, opts.min_depth)
    front = (X[..., 2] > opts.min_depth).all(axis=-1)
    return (R_new, t_new, ls_new, X, proj, r, cost, Q), front


def _lower(new: np.ndarray | float, old: np.ndarray | float, opts: LMOptions) -> np.ndarray:
    """Whether a cost ``new`` is an improvement on ``old`` (or a tie, ``accept_ties``)."""
    return new <= old if opts.accept_ties else new < old


def _step(b: _Batch, delta: np.ndarray, opts: LMOptions) -> bool:
    """Independent problems: each takes its step where it lowers its cost.

    A rejected step is halved and tried again (``halvings``); a problem whose step is
    still rejected, or that converged, stops. Returns False when every problem stopped.
    """
    old = b.cost
    state, front = _trial(b, None, delta, None, opts)
    take = _lower(state[6], old, opts) & front
    if opts.halvings and not _all(take):
        state, take = _halve(b, delta, state, take, opts)
    go = take
    if opts.converge_rtol is not None:
        go = take & (old - state[6] > opts.converge_rtol * old + opts.converge_atol)
    b.advance(state, take, go)
    return len(b.R) > 0


def _halve(
    b: _Batch, delta: np.ndarray, state: tuple, take: np.ndarray, opts: LMOptions
) -> tuple[tuple, np.ndarray]:
    """Retry the rejected steps (``~take``) at half length, up to ``halvings`` times."""
    state = tuple(None if a is None else a.copy() for a in state)
    take = take.copy()
    rows = np.flatnonzero(~take)
    step = 1.0
    for _ in range(opts.halvings):
        step *= 0.5
        trial, front = _trial(b, rows, step * delta[rows], None, opts)
        good = _lower(trial[6], b.cost[rows], opts) & front
        for full, part in zip(state, trial, strict=True):
            if full is not None:
                full[rows[good]] = part[good]
        take[rows[good]] = True
        rows = rows[~good]
        if rows.size == 0:
            break
    return state, take


def _step_coupled(b: _Batch, delta: np.ndarray, dg: float, cp: _Coupling, opts: LMOptions) -> bool:
    """Coupled problems: the whole batch's step, halved until it lowers the joint cost.

    Returns False to stop: no step was taken after ``halvings`` halvings, or it converged.
    """
    old = cp.total(b.cost, b.ls, b.gs)
    step = 1.0
    for _ in range(opts.halvings + 1):
        state, front = _trial(b, None, step * delta, cp, opts)
        gs_new = float(np.clip(b.gs + step * dg, cp.lo, cp.hi))
        new = cp.total(state[6], state[2], gs_new)
        if _lower(new, old, opts) and _all(front):
            b.set_state(state)
            b.gs = gs_new
            rtol = opts.converge_rtol
            return rtol is None or old - new > rtol * old + opts.converge_atol
        step *= 0.5
    return False


# ----------------------------------------------------------------------------- one problem
#
# refine_one is refine_poses for a single rigid, unweighted problem written on Python
# floats: for n ~ 5 points NumPy's per-call overhead (about a microsecond per array
# operation, some forty operations per iteration) costs several times the arithmetic,
# so the same steps on floats are about four times faster. Same Jacobian, damping,
# acceptance and stopping; the 6 × 6 normal equations are solved by a Cholesky
# factorisation (SPD after the damping) instead of LU, which changes the step at the
# rounding level only.


def _cost_floats(R: list[list[float]], t: list[float], P: list, m: list) -> tuple:
    """Camera points ``X (n, 3)``, residuals (flat, u v per point), cost, min depth."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    tx, ty, tz = t
    X = []
    res = []
    cost = 0.0
    zmin = np.inf
    for (p0, p1, p2), (u, v) in zip(P, m, strict=True):
        x = r00 * p0 + r01 * p1 + r02 * p2 + tx
        y = r10 * p0 + r11 * p1 + r12 * p2 + ty
        z = r20 * p0 + r21 * p1 + r22 * p2 + tz
        du = x / z - u
        dv = y / z - v
        X.append((x, y, z))
        res.append((du, dv))
        cost += du * du + dv * dv
        if not z >= zmin:
            zmin = z
    return X, res, cost, zmin


def _exp_times(w: list[float], R: list[list[float]]) -> list[list[float]]:
    """``so3.exp(w) @ R`` on floats (the same coefficients and small-angle rule)."""
    w0, w1, w2 = w
    theta2 = w0 * w0 + w1 * w1 + w2 * w2
    theta = math.sqrt(theta2)
    if theta < so3.SMALL_ANGLE_RAD:
        a = 1.0 - theta2 / 6.0
        b = 0.5 - theta2 / 24.0
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / (theta * theta)
    # I + a K + b K², K = [w]x, K² = w w^T - θ² I.
    d = 1.0 - b * theta2
    E = (
        (d + b * w0 * w0, b * w0 * w1 - a * w2, b * w0 * w2 + a * w1),
        (b * w1 * w0 + a * w2, d + b * w1 * w1, b * w1 * w2 - a * w0),
        (b * w2 * w0 - a * w1, b * w2 * w1 + a * w0, d + b * w2 * w2),
    )
    cols = list(zip(*R, strict=True))
    return [[e0 * c0 + e1 * c1 + e2 * c2 for c0, c1, c2 in cols] for e0, e1, e2 in E]


def refine_one(
    R: np.ndarray,
    t: np.ndarray,
    points_object: np.ndarray,
    points_normalized: np.ndarray,
    options: LMOptions | None = None,
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """:func:`refine_poses` for one rigid, unweighted problem, on Python floats.

    Args:
        R: ``(3, 3)`` initial rotation.
        t: ``(3,)`` initial translation (mm).
        points_object: ``(n, 3)`` object points.
        points_normalized: ``(n, 2)`` normalised image points.
        options: :class:`LMOptions` (default: RPnP's); ``min_depth`` and ``halvings``
            must be 0.

    Returns:
        ``(R (3, 3), t (3,), cost)``, the result of :func:`refine_poses` on the batch of
        one to rounding; None where the normal equations are not positive definite or
        a value is not finite (then call :func:`refine_poses`, which handles them).

    Raises:
        ValueError: ``min_depth`` or ``halvings`` other than 0.
    """
    opts = options or _RPNP_OPTIONS
    if opts.min_depth != 0.0 or opts.halvings != 0:
        raise ValueError("refine_one: min_depth and halvings must be 0")
    P = points_object.tolist()
    m = points_normalized.tolist()
    Rl = R.tolist()
    tl = t.tolist()
    try:
        return _refine_floats(Rl, tl, P, m, opts)
    except (ZeroDivisionError, OverflowError, ValueError):  # a zero depth, inf or NaN
        return None


def _refine_floats(Rl: list, tl: list, P: list, m: list, opts: LMOptions) -> tuple | None:
    """The iterations of :func:`refine_one` (module section comment)."""
    n = len(P)
    X, res, cost, _ = _cost_floats(Rl, tl, P, m)
    lam1 = 1.0 + opts.damping
    mu = opts.damping_floor
    for _ in range(opts.iterations):
        if not math.isfinite(cost):
            return None
        tx, ty, tz = tl
        h00 = h01 = h02 = h03 = h05 = h11 = h12 = h13 = h14 = h15 = 0.0
        h22 = h23 = h24 = h25 = h33 = h35 = h44 = h45 = h55 = 0.0
        h04 = 0.0
        g0 = g1 = g2 = g3 = g4 = g5 = 0.0
        for (x, y, z), (ru, rv) in zip(X, res, strict=True):
            iz = 1.0 / z
            Yx, Yy, Yz = x - tx, y - ty, z - tz
            px, py = x * iz * iz, y * iz * iz
            # u row (a0, a1, a2, iz, 0, -px); v row (b0, b1, b2, 0, iz, -py).
            a0 = -px * Yy
            a1 = Yz * iz + px * Yx
            a2 = -Yy * iz
            b0 = -Yz * iz - py * Yy
            b1 = py * Yx
            b2 = Yx * iz
            h00 += a0 * a0 + b0 * b0
            h01 += a0 * a1 + b0 * b1
            h02 += a0 * a2 + b0 * b2
            h03 += a0 * iz
            h04 += b0 * iz
            h05 -= a0 * px + b0 * py
            h11 += a1 * a1 + b1 * b1
            h12 += a1 * a2 + b1 * b2
            h13 += a1 * iz
            h14 += b1 * iz
            h15 -= a1 * px + b1 * py
            h22 += a2 * a2 + b2 * b2
            h23 += a2 * iz
            h24 += b2 * iz
            h25 -= a2 * px + b2 * py
            h33 += iz * iz
            h35 -= iz * px
            h44 += iz * iz
            h45 -= iz * py
            h55 += px * px + py * py
            g0 += a0 * ru + b0 * rv
            g1 += a1 * ru + b1 * rv
            g2 += a2 * ru + b2 * rv
            g3 += iz * ru
            g4 += iz * rv
            g5 -= px * ru + py * rv
        H = (
            h00 * lam1 + mu,
            h01,
            h11 * lam1 + mu,
            h02,
            h12,
            h22 * lam1 + mu,
            h03,
            h13,
            h23,
            h33 * lam1 + mu,
            h04,
            h14,
            h24,
            0.0,
            h44 * lam1 + mu,
            h05,
            h15,
            h25,
            h35,
            h45,
            h55 * lam1 + mu,
        )
        g = [g0, g1, g2, g3, g4, g5]
        d = solve_spd6(H, [-gi for gi in g])
        if d is None:
            return None
        if opts.stop_rtol is not None:
            pred = -(g0 * d[0] + g1 * d[1] + g2 * d[2] + g3 * d[3] + g4 * d[4] + g5 * d[5])
            if not pred > opts.stop_rtol * cost + n * opts.stop_atol:
                break
        R_new = _exp_times(d[:3], Rl)
        t_new = [tl[0] + d[3], tl[1] + d[4], tl[2] + d[5]]
        X_new, res_new, cost_new, zmin = _cost_floats(R_new, t_new, P, m)
        lower = cost_new <= cost if opts.accept_ties else cost_new < cost
        if not (lower and zmin > 0.0):
            break
        old = cost
        Rl, tl, X, res, cost = R_new, t_new, X_new, res_new, cost_new
        if opts.converge_rtol is not None and not (
            old - cost > opts.converge_rtol * old + opts.converge_atol
        ):
            break
    return np.array(Rl), np.array(tl), cost
