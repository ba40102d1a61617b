"""Selection: the chosen assignment of every segment, from the chains to the DP.

:func:`_select` pools candidates around every chain segment (at every index offset a
short chain allows) or around the previous frame's poses, chooses by the chain DP,
re-reads the choice with the pattern's aliases (:func:`_alias_pass`), re-matches around
the choice and its neighbours' predictions (:func:`_requests_around`) and flags the
choices that share a detection or leave a detection unexplained where a missing
marker should be. Its result is one :class:`_Verified` per found segment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stent_instantiation.classify.chain_dp import _chain_dp
from stent_instantiation.classify.chains import _Chain
from stent_instantiation.classify.frame import _Frame
from stent_instantiation.classify.pools import _build_pools, _enumerate_pools, _merge_pools, _Pools
from stent_instantiation.classify.poses import _project_q
from stent_instantiation.classify.weak_perspective import _wp_fit


@dataclass
class _Verified:
    """The chosen assignment of one segment.

    Attributes:
        det: ``(m,)`` detection per type, -1 missing.
        margin: chain-DP margin to the best alternative (inf: none).
        cost: its unary cost.
        R: ``(3, 3)`` weak-perspective rotation, segment -> X-ray source frame.
        t: ``(3,)`` translation (mm).
        reason: why it is doubtful ("" when nothing was noticed).
    """

    det: np.ndarray
    margin: float
    cost: float
    R: np.ndarray
    t: np.ndarray
    reason: str = ""


def _select(
    frame: _Frame,
    chains: list[_Chain],
    previous: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
    passes: int | None = None,
) -> tuple[dict[int, _Verified], bool]:
    """Choose every segment's assignment around the chains (or the previous poses).

    Candidates are pooled around every chain segment (a chain shorter than the design
    at both end offsets) and around ``previous`` poses, chosen by the chain DP,
    re-read with the pattern aliases (cold starts), and re-matched ``passes`` (default
    ``refine_passes``) times around the choice, then ``enum_passes`` (warm:
    ``warm_enum_passes``) times by exhaustive search, each followed by the DP.

    Args:
        frame: the frame.
        chains: the grown chains (empty for a warm start).
        previous: the previous frame's pose ``(R, t)`` per segment index, or None.
        passes: refinement passes instead of ``refine_passes``.

    Returns:
        The chosen assignment per found segment (with its margin and reason) and True
        (the chain offset is resolved by the DP).
    """
    idx, Rs, ts = _initial_requests(frame, chains, previous)
    if not idx:
        return {}, True
    pools = _build_pools(frame, np.array(idx), np.stack(Rs), np.stack(ts))
    choice, margins = _chain_dp(frame, pools)
    if frame.model.aliases and not previous:
        pools, choice, margins = _alias_pass(frame, pools, choice)
    n_refine = frame.cfg.refine_passes if passes is None else passes
    n_enum = frame.cfg.warm_enum_passes if previous else frame.cfg.enum_passes
    pools, choice, margins = _refine(frame, pools, choice, margins, n_refine, n_enum)
    out: dict[int, _Verified] = {}
    for i in range(frame.model.n):
        h = choice[i]
        if h < 0:
            continue
        out[i] = _Verified(
            pools.det[i, h].copy(),
            float(margins[i]),
            float(pools.unary[i, h]),
            pools.R[i, h],
            pools.t[i, h],
        )
    owner = _flag_shared_detections(out)
    _flag_missing_near_free(frame, out, owner)
    return out, True


def _initial_requests(
    frame: _Frame,
    chains: list[_Chain],
    previous: dict[int, tuple[np.ndarray, np.ndarray]] | None,
) -> tuple[list[int], list[np.ndarray], list[np.ndarray]]:
    """Segment index, rotation and translation of every first search request.

    Every chain segment at every index offset its chain allows (both ends of the
    design for a chain shorter than it, the absolute index for a chain from known
    labels), then every ``previous`` pose.
    """
    n = frame.model.n
    idx: list[int] = []
    Rs: list[np.ndarray] = []
    ts: list[np.ndarray] = []
    for ch in chains:
        pos = sorted(ch.segs)
        if ch.fixed_index:
            offsets, lo = [0], 0
        else:
            lo = pos[0]
            span = pos[-1] - lo + 1
            offsets = sorted({0, max(0, n - span)})
        for o in offsets:
            for p in pos:
                i = p - lo + o
                if 0 <= i < n:
                    idx.append(i)
                    Rs.append(ch.segs[p].R)
                    ts.append(ch.segs[p].t)
    if previous:
        for i, (R, t) in previous.items():
            idx.append(i)
            Rs.append(R)
            ts.append(t)
    return idx, Rs, ts


def _refine(
    frame: _Frame,
    pools: _Pools,
    choice: np.ndarray,
    margins: np.ndarray,
    n_refine: int,
    n_enum: int,
) -> tuple[_Pools, np.ndarray, np.ndarray]:
    """Further passes around the choice, pooled with the earlier candidates.

    ``n_refine`` passes re-match around each chosen assignment and around its
    neighbours' predictions (repairs and gap filling; they stop early when the choice
    no longer changes), then ``n_enum`` passes search exhaustively around the same
    poses; each is followed by the chain DP.

    Returns:
        The merged pools, the choice per segment (-1: not found) and the margins.
    """
    for rnd in range(n_refine + n_enum):
        req = _requests_around(frame, pools, choice)
        if req is None:
            break
        old = [pools.det[i, h].copy() if h >= 0 else None for i, h in enumerate(choice)]
        build = _build_pools if rnd < n_refine else _enumerate_pools
        pools = _merge_pools(pools, build(frame, *req))
        choice, margins = _chain_dp(frame, pools)
        new = [pools.det[i, h] if h >= 0 else None for i, h in enumerate(choice)]
        if rnd + 1 < n_refine and all(
            (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))
            for a, b in zip(old, new, strict=True)
        ):
            break
    return pools, choice, margins


def _flag_shared_detections(out: dict[int, _Verified]) -> dict[int, int]:
    """Flag the chosen segments that use one detection (neighbours pay for it in the DP).

    Returns:
        The first segment (by index) using each detection.
    """
    owner: dict[int, int] = {}
    for i in sorted(out):
        for d in {int(x) for x in out[i].det if x >= 0}:
            if d in owner:
                out[i].reason = out[owner[d]].reason = "detection claimed by two segments"
            else:
                owner[d] = i
    return owner


def _flag_missing_near_free(
    frame: _Frame, out: dict[int, _Verified], owner: dict[int, int]
) -> None:
    """Flag a segment whose missing marker has an unexplained detection nearby.

    A detection no chosen segment uses, within two gates of where the pose puts a
    missing marker, means the assignment may be wrong (a swap that moved the pose, a
    distractor taken instead).
    """
    model = frame.model
    free = np.ones(frame.N, bool)
    free[list(owner)] = False
    gate2 = (2.0 * frame.cfg.gate_px) ** 2
    for i, v in out.items():
        miss = np.flatnonzero(v.det < 0)
        if miss.size == 0 or not free.any():
            continue
        qp, _ = _project_q(v.R[None], v.t[None], model.P[i][miss][None], frame.fx)
        d = frame.q[free][None, :, :] - qp[0][:, None, :]
        if ((d * d).sum(-1) < gate2).any():
            note = "an unexplained detection lies where a missing marker should be"
            v.reason = f"{v.reason}; {note}" if v.reason else note


def _requests_around(
    frame: _Frame, pools: _Pools, choice: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Search requests around a chosen chain.

    Each chosen assignment's pose, and every segment predicted from each chosen
    neighbour (design spacing along its axis), both at the depth of the chain prior
    (:func:`_at_depth`).

    Returns:
        ``(index (B,), R (B, 3, 3), t (B, 3))``, or None when nothing is chosen.
    """
    n = frame.model.n
    idx, Rs, ts = [], [], []
    for i in range(n):
        h = choice[i]
        if h >= 0:
            idx.append(i)
            Rs.append(pools.R[i, h])
            ts.append(_at_depth(frame, pools.t[i, h], pools.scale[i, h]))
        for nb in (i - 1, i + 1):
            if 0 <= nb < n and choice[nb] >= 0:
                R = pools.R[nb, choice[nb]]
                t = _at_depth(frame, pools.t[nb, choice[nb]], pools.scale[nb, choice[nb]])
                idx.append(i)
                Rs.append(R)
                ts.append(t + R[:, 2] * frame.step_offset(0, nb, i))
    if not idx:
        return None
    return np.array(idx), np.stack(Rs), np.stack(ts)


def _alias_pass(
    frame: _Frame, pools: _Pools, choice: np.ndarray
) -> tuple[_Pools, np.ndarray, np.ndarray]:
    """Re-match the chosen chain read with each pattern alias (both directions).

    The DP then compares the chain against its relabelled versions: with markers
    missing, a consistently relabelled chain can fit almost as well, and only a whole
    chain comparison tells them apart (it is then the one the margins reflect).

    Returns:
        The merged pools, the new choice and its margins (the pools and choice
        unchanged when no relabelled segment fits).
    """
    model = frame.model
    rows = [(i, h) for i, h in enumerate(choice) if h >= 0]
    if not rows:
        return pools, choice, np.full(model.n, np.inf)
    dets, segs = [], []
    for perm in model.aliases:
        inv = np.argsort(perm)
        for p in (perm, inv):
            for i, h in rows:
                d = pools.det[i, h]
                v = np.full_like(d, -1)
                v[p] = d  # detection of type k becomes type p[k]
                dets.append(v)
                segs.append(i)
    det = np.array(dets)
    seg = np.array(segs)
    mask = det >= 0
    nass = mask.sum(-1)
    pat = np.where(nass == model.m, 0, 1 + np.argmin(mask, axis=-1)) if model.max_missing else 0
    fit = _wp_fit(frame.q[np.maximum(det, 0)], mask, model.W[seg, pat], model.P[seg], frame.fx)
    ok = fit.ok & (nass >= 4)
    if not ok.any():
        return pools, choice, _chain_dp(frame, pools)[1]
    t = np.stack(
        [_at_depth(frame, tt, float(sc)) for tt, sc in zip(fit.t[ok], fit.scale[ok], strict=True)]
    )
    p2 = _build_pools(frame, seg[ok], fit.R[ok], t)
    pools = _merge_pools(pools, p2)
    choice, margins = _chain_dp(frame, pools)
    return pools, choice, margins


def _at_depth(frame: _Frame, t: np.ndarray, scale: float) -> np.ndarray:
    """``t (3,)`` moved along its ray to the depth of a chain prior.

    The depth is ``fx`` over the weighted mean log scale of ``scale`` (weight 1) and the
    isocenter magnification (weight ``depth_prior_weight``).
    """
    w0 = frame.cfg.depth_prior_weight
    ls = (math.log(max(scale, 1e-9)) + w0 * math.log(frame.s0)) / (1.0 + w0)
    Z = frame.fx / math.exp(ls)
    return t * (Z / t[2]) if t[2] > 1e-6 else t
