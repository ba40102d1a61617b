"""The chain DP: the best chain of candidates through the pools, and its margins.

A Viterbi pass (min-plus) over the segment indices adds to the candidates' unary costs
the pairwise continuity cost between neighbours (:func:`_pairwise`) and a "not found"
state per segment; the min-marginals give every segment's margin to its best
alternative *given the rest of the chain* (:func:`_chain_dp`).
"""

from __future__ import annotations

import math

import numpy as np

from stent_instantiation.classify.frame import _Frame
from stent_instantiation.classify.pools import _Pools


def _pairwise(frame: _Frame, pools: _Pools) -> np.ndarray:
    """``(n - 1, H, H)`` continuity cost between candidates of segments i and i + 1.

    Swing (angle between the axes) and twist of the relative rotation, the image
    displacement of the centres against the design spacing along the mean axis (at the
    mean image scale of the pair and the isocenter prior), the scale ratio, and a
    penalty per detection both candidates use.
    """
    cfg = frame.cfg
    n = pools.unary.shape[0]
    RA, RB = pools.R[:-1], pools.R[1:]  # (n-1, H, 3, 3)
    zA, zB = RA[..., 2], RB[..., 2]  # (n-1, H, 3)
    cz = np.clip(zA @ np.swapaxes(zB, -1, -2), -1.0, 1.0)  # (n-1, H, H)
    swing = np.arccos(cz)
    q10 = RA[..., 1] @ np.swapaxes(RB[..., 0], -1, -2)
    q01 = RA[..., 0] @ np.swapaxes(RB[..., 1], -1, -2)
    trq = (
        RA[..., 0] @ np.swapaxes(RB[..., 0], -1, -2)
        + RA[..., 1] @ np.swapaxes(RB[..., 1], -1, -2)
        + cz
    )
    twist = 2.0 * np.arctan2(q10 - q01, 1.0 + trq)
    gi = np.arange(n - 1)
    dz = frame.model.centre_offset(gi, gi + 1, cfg.gap_compression)  # (n-1,)
    mid = zA[:, :, None, :] + zB[:, None, :, :]
    mid /= np.maximum(np.linalg.norm(mid, axis=-1, keepdims=True), 1e-9)
    lsA = np.log(np.maximum(pools.scale[:-1], 1e-9))
    lsB = np.log(np.maximum(pools.scale[1:], 1e-9))
    ls = (lsA[:, :, None] + lsB[:, None, :] + math.log(frame.s0)) / 3.0
    pred = (np.exp(ls) * dz[:, None, None])[..., None] * mid[..., :2]
    dc = pools.centre[1:, None, :, :] - pools.centre[:-1, :, None, :] - pred
    dscale = lsB[:, None, :] - lsA[:, :, None]
    sw = math.radians(cfg.growth_swing_sigma_deg)
    tw = math.radians(cfg.growth_twist_sigma_deg)
    cost = (
        (swing / sw) ** 2
        + (twist / tw) ** 2
        + (dc[..., 0] ** 2 + dc[..., 1] ** 2) / cfg.growth_centre_sigma_px**2
        + dscale**2 / (2.0 * cfg.growth_scale_sigma**2)
    )
    dA, dB = pools.det[:-1], pools.det[1:]
    shared = (
        (dA[:, :, None, :, None] == dB[:, None, :, None, :]) & (dA[:, :, None, :, None] >= 0)
    ).sum(axis=(-1, -2))
    return cost + shared * cfg.shared_detection_cost


def _chain_dp(frame: _Frame, pools: _Pools) -> tuple[np.ndarray, np.ndarray]:
    """Best chain through the pools (Viterbi, min-plus) and per-segment margins.

    Every segment also has a "not found" state (cost ``missing_segment_cost``, no
    continuity with its neighbours). Returns the chosen entry per segment (-1: not
    found) and the margins: the min-marginal of the best other state minus the best
    total (inf when there is no other state).
    """
    cfg = frame.cfg
    n, H = pools.unary.shape
    U = np.concatenate([pools.unary, np.full((n, 1), cfg.missing_segment_cost)], axis=1)
    pw = np.zeros((max(n - 1, 0), H + 1, H + 1))
    if n > 1:
        pw[:, :H, :H] = _pairwise(frame, pools)
    alpha = np.empty((n, H + 1))
    beta = np.empty((n, H + 1))
    alpha[0] = U[0]
    for i in range(n - 1):
        alpha[i + 1] = U[i + 1] + (alpha[i][:, None] + pw[i]).min(axis=0)
    beta[n - 1] = U[n - 1]
    for i in range(n - 2, -1, -1):
        beta[i] = U[i] + (pw[i] + beta[i + 1][None, :]).min(axis=1)
    with np.errstate(invalid="ignore"):
        mu = alpha + beta - U  # (n, H + 1) min-marginals
    mu = np.where(np.isfinite(U), mu, np.inf)
    # Backtrack one consistent optimal path.
    path = np.empty(n, dtype=np.int64)
    path[n - 1] = int(np.argmin(alpha[n - 1]))
    for i in range(n - 2, -1, -1):
        path[i] = int(np.argmin(alpha[i] + pw[i][:, path[i + 1]]))
    best = mu[np.arange(n), path]
    other = mu.copy()
    other[np.arange(n), path] = np.inf
    with np.errstate(invalid="ignore"):
        margins = other.min(axis=1) - best
    margins = np.where(np.isfinite(margins), margins, np.inf)
    choice = np.where(path < H, path, -1)
    return choice, margins
