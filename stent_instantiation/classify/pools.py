"""Candidate pools: the assignments the chain DP chooses from, per segment index.

A pool holds, for every design segment, the candidate assignments found around some
poses with their unary costs (fit, missing/merge penalties, head prior) and their
weak-perspective poses. :func:`_build_pools` fills one by matching (the nearest
assignment and its single-move alternatives), :func:`_enumerate_pools` by exhaustive
local search; :func:`_merge_pools` joins two.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from stent_instantiation.classify.frame import _Frame
from stent_instantiation.classify.matching import _match, _score
from stent_instantiation.classify.poses import _project_q
from stent_instantiation.classify.weak_perspective import _wp_fit

#: Cost of a pooled candidate per known label it contradicts.
_CONTRADICTION_COST = 100.0


@dataclass
class _Pools:
    """Candidate assignments per segment index, padded to H entries (unary inf).

    Attributes:
        det: ``(n, H, m)`` detection per type, -1 missing.
        R: ``(n, H, 3, 3)`` weak-perspective rotations of the candidates.
        t: ``(n, H, 3)`` their translations (mm).
        scale: ``(n, H)`` their image scales (fx-pixels per mm).
        centre: ``(n, H, 2)`` images of the segment origins (fx-pixels).
        unary: ``(n, H)`` the candidates' own costs (inf: padding or invalid).
    """

    det: np.ndarray
    R: np.ndarray
    t: np.ndarray
    scale: np.ndarray
    centre: np.ndarray
    unary: np.ndarray


def _build_pools(
    frame: _Frame,
    req_index: np.ndarray,
    R0: np.ndarray,
    t0: np.ndarray,
) -> _Pools:
    """Match requests and pool the assignments found with their local alternatives.

    Request ``b`` is segment ``req_index[b]`` around pose ``R0[b] (3, 3), t0[b] (3,)``
    (mm); detections known to belong to another segment are excluded, its own known
    ones forced. The unary cost of a candidate is its residual, missing/merge penalties and head
    prior -- no continuity prior from its starting pose, nor from the previous frame's
    pose when warm started: either would favour the incumbent and inflate the margins
    of a wrong assignment carried over from the previous frame.
    """
    model, cfg = frame.model, frame.cfg
    excl = frame.known_taken[None, :] & (frame.known_seg[None, :] != req_index[:, None])
    res = _match(
        model,
        frame.q,
        frame.fx,
        req_index,
        R0,
        t0,
        None,
        cfg,
        excl,
        frame.forced[req_index],
        head=frame.head,
        det_cost=frame.det_cost,
    )
    return _pool_candidates(frame, req_index, res.cands, res.cand_cost)


def _pool_candidates(
    frame: _Frame, req_index: np.ndarray, cands: np.ndarray, cost: np.ndarray
) -> _Pools:
    """Pool scored candidate assignments per segment index.

    Candidates that contradict a known label pay ``_CONTRADICTION_COST`` per
    contradiction; duplicates of one (index, assignment) keep the lowest cost; every
    pooled candidate is re-fitted (weak perspective) for its pose, and one with fewer
    than 4 markers or a degenerate fit gets an infinite unary cost.

    Args:
        frame: the frame.
        req_index: ``(B,)`` segment index of each request.
        cands: ``(B, A, m)`` candidate assignments (detection per type, -1 missing).
        cost: ``(B, A)`` their unary costs (inf: invalid).
    """
    model = frame.model
    n, m = model.n, model.m
    A = cands.shape[1]
    if frame.known_taken.any():
        f = frame.forced[req_index][:, None, :]
        cost = cost + _CONTRADICTION_COST * ((f >= 0) & (f != cands)).sum(-1)
    flat_idx = np.repeat(req_index, A)
    det = cands.reshape(-1, m)
    c = cost.ravel()
    keep = np.isfinite(c)
    flat_idx, det, c = flat_idx[keep], det[keep], c[keep]
    # Deduplicate (index, assignment) keeping the lowest cost.
    order = np.lexsort((c,))
    flat_idx, det, c = flat_idx[order], det[order], c[order]
    key = np.concatenate([flat_idx[:, None], det], axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    first.sort()
    flat_idx, det, c = flat_idx[first], det[first], c[first]
    counts = np.bincount(flat_idx, minlength=n)
    H = max(1, int(counts.max()) if counts.size else 1)
    pdet = np.full((n, H, m), -1, dtype=np.int64)
    punary = np.full((n, H), np.inf)
    slot = np.zeros(flat_idx.shape[0], dtype=np.int64)
    seen = np.zeros(n, dtype=np.int64)
    for r, i in enumerate(flat_idx):
        slot[r] = seen[i]
        seen[i] += 1
    pdet[flat_idx, slot] = det
    punary[flat_idx, slot] = c
    mask = pdet >= 0
    segb = np.broadcast_to(np.arange(n)[:, None], (n, H))
    nass = mask.sum(-1)
    pat = np.where(nass == m, 0, 1 + np.argmin(mask, axis=-1)) if model.max_missing else 0
    fit = _wp_fit(frame.q[np.maximum(pdet, 0)], mask, model.W[segb, pat], model.P[segb], frame.fx)
    punary = np.where(fit.ok & (nass >= 4), punary, np.inf)
    return _Pools(pdet, fit.R, fit.t, fit.scale, fit.centre, punary)


@lru_cache(maxsize=16)
def _combos(m: int, k: int, max_missing: int) -> np.ndarray:
    """``(C, m)`` choices of one of ``k`` options per marker type (cached).

    Option ``k`` means "missing"; at most ``max_missing`` types are missing.
    """
    grid = np.array(list(itertools.product(range(k + 1), repeat=m)), dtype=np.int64)
    return grid[(grid == k).sum(1) <= max_missing]


def _enumerate_pools(
    frame: _Frame, req_index: np.ndarray, R0: np.ndarray, t0: np.ndarray
) -> _Pools:
    """Exhaustive local search around poses, pooled like :func:`_build_pools`.

    Every combination of each marker's ``enum_nearest`` nearest detections within
    ``gate_px`` (or missing) is scored, and the ``enum_keep`` best per request are
    pooled.

    Unlike :func:`_build_pools` (one nearest assignment and its single-move
    alternatives), this reaches assignments two or more moves away -- a distractor
    taken for one marker *and* two markers swapped -- as long as the pose is roughly
    right (one chosen segment, or its neighbour's prediction).

    Args:
        frame: the frame.
        req_index: ``(B,)`` segment index per request.
        R0: ``(B, 3, 3)`` rotations to search around (segment -> camera).
        t0: ``(B, 3)`` translations to search around (mm).
    """
    model, cfg = frame.model, frame.cfg
    m, k = model.m, min(cfg.enum_nearest, frame.N)
    opts, front = _nearest_options(frame, req_index, R0, t0, k)
    combo = _combos(m, k, model.max_missing)  # (C, m)
    cands = opts[:, np.arange(m)[None, :], combo]  # (B, C, m)
    valid = ~(cands == -2).any(-1) & front[:, None]
    rb, rc = np.nonzero(valid)
    cost = np.full(cands.shape[:2], np.inf)
    if rb.size:
        c1, _ = _score(
            model,
            frame.q,
            frame.fx,
            req_index[rb],
            cands[rb, rc][:, None, :],
            None,
            frame.head,
            cfg,
            frame.det_cost,
        )
        cost[rb, rc] = c1[:, 0]
    keep = min(cfg.enum_keep, cost.shape[1])
    top = np.argpartition(cost, keep - 1, axis=1)[:, :keep]
    cands = np.take_along_axis(cands, top[..., None], axis=1)
    cost = np.take_along_axis(cost, top, axis=1)
    return _pool_candidates(frame, req_index, np.maximum(cands, -1), cost)


def _nearest_options(
    frame: _Frame, req_index: np.ndarray, R0: np.ndarray, t0: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per request and marker type, the options of the exhaustive search.

    Returns:
        ``opts (B, m, k + 1)``: the ``k`` nearest detections of each projected marker
        (-2 where out of the gate), then -1 (missing); a forced type has its detection
        as its only option. ``front (B,)``: every projected marker is more than 1 mm
        in front of the source.
    """
    cfg = frame.cfg
    P = frame.model.P[req_index]
    qp, z = _project_q(R0, t0, P, frame.fx)  # (B, m, 2)
    diff = frame.q[None, None, :, :] - qp[:, :, None, :]
    d2 = np.einsum("bmnc,bmnc->bmn", diff, diff)  # (B, m, N)
    excl = frame.known_taken[None, :] & (frame.known_seg[None, :] != req_index[:, None])
    d2 = np.where(excl[:, None, :], np.inf, d2)
    near = np.argpartition(d2, k - 1, axis=-1)[..., :k] if k < frame.N else np.argsort(d2, -1)
    nd2 = np.take_along_axis(d2, near, axis=-1)
    opts = np.where(nd2 < cfg.gate_px**2, near, -2)  # -2: option out of the gate
    forced = frame.forced[req_index]  # (B, m)
    fm = forced >= 0
    opts = np.where(fm[..., None], -2, opts)
    opts[..., 0] = np.where(fm, forced, opts[..., 0])
    opts = np.concatenate([opts, np.full((*opts.shape[:2], 1), -1)], axis=-1)  # + missing
    opts[..., -1] = np.where(fm, -2, -1)
    return opts, (z > 1.0).all(-1)


def _merge_pools(a: _Pools, b: _Pools) -> _Pools:
    """Union of two pools per segment index (an assignment in both keeps the lower cost)."""
    n = a.det.shape[0]
    det = np.concatenate([a.det, b.det], axis=1)
    unary = np.concatenate([a.unary, b.unary], axis=1)
    H = det.shape[1]
    same = (det[:, :, None, :] == det[:, None, :, :]).all(-1)  # (n, H, H)
    hi = np.arange(H)
    better = (unary[:, None, :] < unary[:, :, None]) | (
        (unary[:, None, :] == unary[:, :, None]) & (hi[None, None, :] < hi[None, :, None])
    )
    dup = (same & better).any(-1)
    unary = np.where(dup, np.inf, unary)
    fin = np.isfinite(unary)
    Hn = max(1, int(fin.sum(1).max()))
    order = np.argsort(~fin, axis=1, kind="stable")[:, :Hn]

    def take(x: np.ndarray) -> np.ndarray:
        """``x (n, H, ...)`` reordered to the kept entries, ``(n, Hn, ...)``."""
        return np.take_along_axis(x, order.reshape(n, Hn, *([1] * (x.ndim - 2))), axis=1)

    cat = [np.concatenate([u, v], axis=1) for u, v in ((a.R, b.R), (a.t, b.t))]
    scale = np.concatenate([a.scale, b.scale], axis=1)
    centre = np.concatenate([a.centre, b.centre], axis=1)
    return _Pools(take(det), take(cat[0]), take(cat[1]), take(scale), take(centre), take(unary))
