"""Chain hypotheses and their growth from a seed segment to the whole graft.

A chain (:class:`_Chain`) is a run of segment hypotheses at relative positions, the seed
at 0. :func:`_grow` extends every chain both ways: the neighbours' poses are predicted
by a damped extrapolation of the bend and twist (:func:`_extrapolate`) along the
design's compressed centre spacing, matched in one batch (:func:`~.matching._match`,
scored with the continuity prior of :func:`_growth_prior`), and the contiguous run of
good matches is accepted; after the first step only the best ``beam_width`` chains go
on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stent_instantiation.classify.config import ClassifierConfig
from stent_instantiation.classify.costs import _Prior
from stent_instantiation.classify.frame import _Frame
from stent_instantiation.classify.matching import _Match, _match
from stent_instantiation.classify.poses import _SMALL_ANGLE_RAD
from stent_instantiation.pose import so3

#: One growth request: (chain, direction ±1, chain position, predicted R, predicted t).
_Request = tuple[int, int, int, np.ndarray, np.ndarray]


@dataclass
class _Seg:
    """One segment of a chain hypothesis.

    Attributes:
        det: ``(m,)`` detection per type, -1 missing.
        R: ``(3, 3)`` weak-perspective rotation, segment -> X-ray source frame.
        t: ``(3,)`` translation (mm).
        scale: image scale (fx-pixels per mm).
        cost: the cost it was accepted with.
    """

    det: np.ndarray
    R: np.ndarray
    t: np.ndarray
    scale: float
    cost: float


@dataclass
class _Chain:
    """A chain hypothesis: segments at relative positions (seed at 0).

    Attributes:
        j0: model (design) index guessed for position 0.
        segs: the segments by chain position.
        used: ``(N,)`` bool, detections taken by the chain's segments.
        fixed_index: the positions are absolute segment indices (``j0`` is 0 then):
            a chain seeded from known labels.
    """

    j0: int
    segs: dict[int, _Seg]
    used: np.ndarray
    fixed_index: bool = False


def _growth_prior(R: np.ndarray, t: np.ndarray, cfg: ClassifierConfig) -> _Prior:
    """Continuity prior of predicted neighbours ``(B,)`` about their predictions.

    One prior pose per request (``R (B, 3, 3)``, ``t (B, 3)``) with the ``growth_*``
    standard deviations.
    """
    B = R.shape[0]
    return _Prior(
        R=R[:, None],
        t=t[:, None],
        valid=np.ones((B, 1), bool),
        swing_sigma_rad=np.array([math.radians(cfg.growth_swing_sigma_deg)]),
        twist_sigma_rad=np.array([math.radians(cfg.growth_twist_sigma_deg)]),
        centre_sigma_px=np.array([cfg.growth_centre_sigma_px]),
        scale_sigma=np.array([cfg.growth_scale_sigma]),
    )


def _normalise_depth(frame: _Frame, chain: _Chain) -> None:
    """Put every segment of a chain at the chain's depth, keeping its image position.

    One segment's image scale (hence depth) is uncertain by 10-20 % (drift,
    ovalisation), and a wrong depth makes the predicted step to the neighbour too
    short or too long in the image; the chain's scale -- the mean log scale of its
    segments and of the isocenter magnification (weight ``depth_prior_weight``) -- is
    much better. Each segment keeps the direction of its centre's ray.
    """
    logs = [math.log(s.scale) for s in chain.segs.values() if s.scale > 0]
    w0 = frame.cfg.depth_prior_weight
    log_s = (w0 * math.log(frame.s0) + sum(logs)) / (w0 + len(logs))
    Z = frame.fx / math.exp(log_s)
    for seg in chain.segs.values():
        if seg.t[2] > 1e-6:
            seg.t = seg.t * (Z / seg.t[2])


def _rot_power(Q: np.ndarray, f: float) -> np.ndarray:
    """``Q ** f`` for a rotation ``Q (3, 3)`` (same axis, angle scaled by ``f``)."""
    return so3.power(Q, f, _SMALL_ANGLE_RAD)


def _extrapolate(
    frame: _Frame, chain: _Chain, end: int, d: int, steps: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses predicted for chain positions ``end + d k`` (k = 1 .. steps).

    Each step turns by half the relative rotation between the end segment and its
    inner neighbour (when the chain has one: a damped constant-curvature and -twist
    extrapolation), and moves along the mean of the two axes by the design spacing.
    """
    s = chain.segs[end]
    inner = chain.segs.get(end - d)
    step_rot = np.eye(3)
    if inner is not None:
        step_rot = _rot_power(inner.R.T @ s.R, 0.5)
    R, t = s.R, s.t
    out = []
    for k in range(1, steps + 1):
        dz = frame.step_offset(chain.j0, end + d * (k - 1), end + d * k)
        Rn = R @ step_rot
        t = t + 0.5 * dz * (R[:, 2] + Rn[:, 2])
        R = Rn
        out.append((R, t))
    return out


def _grow(frame: _Frame, chains: list[_Chain]) -> list[_Chain]:
    """Grow chains both ways from their seeds.

    Step 1 predicts both neighbours of every seed (one batched match); only the
    ``beam_width`` chains with the lowest seed cost plus best neighbour cost go on.
    Then, in rounds, every remaining position of every chain is predicted at once by
    extrapolation from the chain's ends (:func:`_extrapolate`) and matched in one
    batch; a chain accepts the contiguous run of good matches from each end (one gap
    allowed) and the next round extrapolates from its new ends.

    Returns:
        The chains kept (grown in place).
    """
    cfg = frame.cfg
    n = frame.model.n
    if n == 1:
        return chains[: cfg.beam_width]
    first = True
    stalled: set[tuple[int, int]] = set()
    for _ in range(n + 1):
        reqs = _growth_requests(frame, chains, stalled, first)
        if not reqs:
            break
        res = _match_requests(frame, chains, reqs)
        grew = _accept(frame, chains, reqs, res, stalled, first)
        if first:
            first = False
            if len(chains) > cfg.beam_width:
                chains = _beam(chains, cfg)
                stalled = set()
            continue
        if not grew:
            break
    return chains


def _growth_requests(
    frame: _Frame, chains: list[_Chain], stalled: set[tuple[int, int]], first: bool
) -> list[_Request]:
    """Predicted poses of the positions every chain may still grow into.

    One position per free end in the first step, else every remaining one (fewer for
    a chain with absolute indices at the design's ends); ends in ``stalled`` (chain,
    direction) are skipped.
    """
    n = frame.model.n
    reqs: list[_Request] = []
    for c, ch in enumerate(chains):
        lo, hi = min(ch.segs), max(ch.segs)
        room = n - (hi - lo + 1)
        for d, end in ((1, hi), (-1, lo)):
            if room <= 0 or (c, d) in stalled:
                continue
            steps = 1 if first else room
            if ch.fixed_index:
                steps = min(steps, (n - 1 - hi) if d > 0 else lo)
            for k, (R, t) in enumerate(_extrapolate(frame, ch, end, d, steps), start=1):
                reqs.append((c, d, end + d * k, R, t))
    return reqs


def _match_requests(frame: _Frame, chains: list[_Chain], reqs: list[_Request]) -> _Match:
    """Match all growth requests in one batch (no swaps, growth prior, head prior).

    Each request may not use its chain's detections; a chain with absolute indices
    also keeps out other segments' known detections and forces its own.
    """
    m = frame.model.m
    B = len(reqs)
    seg = np.array([frame.model_index(chains[c].j0, p) for c, _, p, _, _ in reqs])
    R0 = np.stack([r[3] for r in reqs])
    t0 = np.stack([r[4] for r in reqs])
    excl = np.stack(
        [
            frame.excluded_for(chains[r[0]].used, int(seg[b]) if chains[r[0]].fixed_index else None)
            for b, r in enumerate(reqs)
        ]
    )
    forced = np.full((B, m), -1, dtype=np.int64)
    for b, (c, _, _, _, _) in enumerate(reqs):
        if chains[c].fixed_index:
            forced[b] = frame.forced[seg[b]]
    return _match(
        frame.model,
        frame.q,
        frame.fx,
        seg,
        R0,
        t0,
        _growth_prior(R0, t0, frame.cfg),
        frame.cfg,
        excl,
        forced,
        head=frame.head,
        swaps=False,
        det_cost=frame.det_cost,
    )


def _accept(
    frame: _Frame,
    chains: list[_Chain],
    reqs: list[_Request],
    res: _Match,
    stalled: set[tuple[int, int]],
    first: bool,
) -> bool:
    """Add the good matches to their chains; True when any chain grew.

    Per chain end, the matches are taken outward while their cost is at most
    ``accept_cost`` and their detections are free; one bad match is skipped (none in
    the first step). A chain that grew is put back at its chain depth; an end that
    did not grow is added to ``stalled``.
    """
    cfg = frame.cfg
    grew = False
    by_front: dict[tuple[int, int], list[int]] = {}
    for b, (c, d, _, _, _) in enumerate(reqs):
        by_front.setdefault((c, d), []).append(b)
    for (c, d), rows in by_front.items():
        ch = chains[c]
        gap = False
        accepted = 0
        for b in rows:
            if res.cost[b] <= cfg.accept_cost:
                det = res.det[b]
                if ch.used[det[det >= 0]].any():
                    break
                ch.segs[reqs[b][2]] = _Seg(
                    det.copy(), res.R[b], res.t[b], float(res.scale[b]), float(res.cost[b])
                )
                ch.used[det[det >= 0]] = True
                accepted += 1
            elif gap or first:
                break
            else:
                gap = True
        if accepted:
            grew = True
            _normalise_depth(frame, ch)
        else:
            stalled.add((c, d))
    return grew


def _beam(chains: list[_Chain], cfg: ClassifierConfig) -> list[_Chain]:
    """The ``beam_width`` chains of lowest seed cost plus best neighbour cost.

    A seed without a neighbour counts ``missing_segment_cost`` for it; the chains keep
    their order.
    """
    score = []
    for ch in chains:
        nb = [ch.segs[p].cost for p in (-1, 1) if p in ch.segs]
        score.append(ch.segs[0].cost + (min(nb) if nb else cfg.missing_segment_cost))
    keep = np.argsort(score, kind="stable")[: cfg.beam_width]
    return [chains[k] for k in sorted(keep.tolist())]
