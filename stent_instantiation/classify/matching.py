"""Matching predicted segments to the detections, and scoring assignments.

:func:`_match` takes a batch of predicted segment poses and returns, per prediction,
the best assignment of detections to its marker types, its margin to the second best
and every alternative it scored. It chains four steps, each its own function here:

1. **Common shift** (:func:`_common_shift`): the image offset that most markers'
   nearest detections agree on is removed.
2. **In-plane similarity** (:func:`_inplane_similarity`): a 2D rotation, scale and shift
   fitted to the markers whose nearest detection is unambiguous.
3. **Nearest-detection rounds** (:func:`_nearest_assignment`, ICP-like): every marker
   takes its nearest detection within ``gate_px``, the assignment is fitted (weak
   perspective) and the markers re-projected from the fit.
4. **Local alternatives** (:func:`_local_alternatives`, :func:`_score_candidates`):
   each marker moved to its second-nearest detection, left missing, or swapped with
   another marker; all are scored by :func:`_score`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from stent_instantiation.classify.config import ClassifierConfig
from stent_instantiation.classify.costs import (
    _evidence_cost,
    _head_cost,
    _Prior,
    _prior_cost,
    _sigma2,
)
from stent_instantiation.classify.pattern import _Model
from stent_instantiation.classify.poses import _project_q
from stent_instantiation.classify.weak_perspective import _Fit, _wp_fit


@dataclass
class _Match:
    """Best assignment per predicted segment (arrays of length B) and its alternatives.

    Attributes:
        det: ``(B, m)`` detection per type, -1 missing (all -1 when none was found).
        cost: ``(B,)`` total cost of the best assignment (inf: none).
        margin: ``(B,)`` second-best minus best cost (inf without a second).
        alt_det: ``(B, m)`` the second-best assignment.
        R: ``(B, 3, 3)`` weak-perspective rotation of the best.
        t: ``(B, 3)`` its translation (mm).
        scale: ``(B,)`` its image scale (fx-pixels per mm).
        cands: ``(B, A, m)`` the assignments scored (the nearest one and its local
            alternatives).
        cand_cost: ``(B, A)`` their costs (inf: invalid).
    """

    det: np.ndarray
    cost: np.ndarray
    margin: np.ndarray
    alt_det: np.ndarray
    R: np.ndarray
    t: np.ndarray
    scale: np.ndarray
    cands: np.ndarray
    cand_cost: np.ndarray


@lru_cache(maxsize=16)
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays ``(a, b)`` of the ``m (m - 1) / 2`` type pairs ``a < b`` (cached)."""
    return np.triu_indices(m, 1)


def _score(
    model: _Model,
    q: np.ndarray,
    fx: float,
    seg: np.ndarray,
    det: np.ndarray,
    prior: _Prior | None,
    head: np.ndarray | None,
    cfg: ClassifierConfig,
    det_cost: np.ndarray | None = None,
) -> tuple[np.ndarray, _Fit]:
    """Cost of assignments ``det (B, A, m)`` of segments ``seg (B,)``.

    The weak-perspective residual over sigma², plus ``missing_cost`` per missing type,
    ``duplicate_cost`` per merge (two types on one detection), the continuity prior and
    the head prior, plus the detections' evidence cost (``det_cost (N, m)``, shape and
    score; :func:`~.costs._evidence_cost`). An assignment with fewer than 4 (or
    ``m - max_missing``) types, or a degenerate fit, costs inf.

    Returns:
        ``cost (B, A)`` and the fits (batch shape ``(B, A)``).
    """
    m = model.m
    mask = det >= 0
    nass = mask.sum(-1)
    if model.max_missing:
        pat = np.where(nass == m, 0, 1 + np.argmin(mask, axis=-1))
    else:
        pat = np.zeros(nass.shape, dtype=np.int64)
    segb = np.broadcast_to(seg[:, None], pat.shape)
    fit = _wp_fit(q[np.maximum(det, 0)], mask, model.W[segb, pat], model.P[segb], fx)
    pa, pb = _pairs(m)
    dups = ((det[..., pa] == det[..., pb]) & (det[..., pa] >= 0)).sum(-1)
    cost = (
        fit.res2.sum(-1) / _sigma2(fit.scale, cfg)
        + (m - nass) * cfg.missing_cost
        + dups * cfg.duplicate_cost
        + _prior_cost(fit, prior, fx)
        + _head_cost(fit.R, head, cfg)
        + _evidence_cost(det, det_cost)
    )
    bad = ~fit.ok | (nass < 4) | (nass < m - model.max_missing)
    return np.where(bad, np.inf, cost), fit


def _match(
    model: _Model,
    q: np.ndarray,
    fx: float,
    seg: np.ndarray,
    R0: np.ndarray,
    t0: np.ndarray,
    prior: _Prior | None,
    cfg: ClassifierConfig,
    excluded: np.ndarray | None = None,
    forced: np.ndarray | None = None,
    rounds: int = 2,
    head: np.ndarray | None = None,
    swaps: bool = True,
    det_cost: np.ndarray | None = None,
) -> _Match:
    """Match B predicted segments to the detections (ICP-like) and score alternatives.

    Each predicted segment (model ``seg[b]`` at pose ``R0[b], t0[b]``) is projected,
    aligned in the image (common shift, in-plane similarity) and assigned by
    ``rounds`` nearest-detection rounds (:func:`_nearest_assignment`). The final
    assignment and its local alternatives are scored by :func:`_score`; the best is
    returned with its margin to the second best.

    Args:
        model: design tables.
        q: ``(N, 2)`` detections (fx-pixels).
        fx: focal length (px).
        seg: ``(B,)`` model segment index per request.
        R0: ``(B, 3, 3)`` predicted rotations (where to look).
        t0: ``(B, 3)`` predicted translations (mm).
        prior: continuity priors (or None).
        cfg: configuration.
        excluded: ``(B, N)`` bool, detections a request may not use.
        forced: ``(B, m)`` int, detection a type must take (-1: free).
        rounds: nearest-assignment rounds.
        head: ``(3,)`` head direction in the camera frame for the axis prior (or None).
        swaps: include the swap alternatives (not needed while growing chains).
        det_cost: ``(N, m)`` evidence cost of detection ``d`` as type ``k``, or None.

    Returns:
        The best assignment per request and the candidates scored.
    """
    P = model.P[seg]
    fm = forced >= 0 if forced is not None else np.zeros((seg.shape[0], model.m), bool)
    base, nn2, d2nd, d2, front = _nearest_assignment(
        model, q, fx, seg, P, R0, t0, cfg, excluded, forced, fm, rounds
    )
    cands, valid = _local_alternatives(model, base, nn2, d2nd, d2, fm, cfg.gate_px**2, swaps)
    valid &= front[:, None]
    cost, fR, ft, fs = _score_candidates(
        model, q, fx, seg, cands, valid, prior, head, cfg, det_cost
    )
    return _best_of(cands, cost, fR, ft, fs)


def _offsets(q: np.ndarray, qp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offsets from projected markers ``qp (B, m, 2)`` to detections ``q (N, 2)``.

    Returns:
        ``du, dv``, each ``(B, m, N)`` (fx-pixels).
    """
    du = q[:, 0][None, None, :] - qp[:, :, 0, None]
    dv = q[:, 1][None, None, :] - qp[:, :, 1, None]
    return du, dv


def _masked_d2(du: np.ndarray, dv: np.ndarray, excluded: np.ndarray | None) -> np.ndarray:
    """Squared distances ``(B, m, N)``; inf to the detections ``excluded (B, N)``."""
    d2 = du * du + dv * dv
    if excluded is not None:
        d2 = np.where(excluded[:, None, :], np.inf, d2)
    return d2


def _nearest_assignment(
    model: _Model,
    q: np.ndarray,
    fx: float,
    seg: np.ndarray,
    P: np.ndarray,
    R0: np.ndarray,
    t0: np.ndarray,
    cfg: ClassifierConfig,
    excluded: np.ndarray | None,
    forced: np.ndarray | None,
    fm: np.ndarray,
    rounds: int,
) -> tuple[np.ndarray, ...]:
    """ICP-like nearest-detection assignment of predicted segments.

    The predictions are projected and aligned in the image once (:func:`_align`). Then,
    ``rounds`` times: every marker takes its nearest detection within ``gate_px`` (else
    it is missing; two markers may take one detection, a merge; a forced type takes its
    forced detection), and, except in the last round, the assignment is fitted (weak
    perspective) and the markers re-projected from the fit.

    Args:
        model: design tables.
        q: ``(N, 2)`` detections (fx-pixels).
        fx: focal length (px).
        seg: ``(B,)`` model segment per request.
        P: ``(B, m, 3)`` its marker positions (mm).
        R0: ``(B, 3, 3)`` predicted rotations.
        t0: ``(B, 3)`` predicted translations (mm).
        cfg: configuration.
        excluded: ``(B, N)`` bool detections not to use, or None.
        forced: ``(B, m)`` forced detection per type (-1 free), or None.
        fm: ``(B, m)`` bool, ``forced >= 0`` (all False without ``forced``).
        rounds: nearest-assignment rounds (at least one is run).

    Returns:
        ``base (B, m)`` the nearest assignment (-1 missing), ``nn2 (B, m)`` each
        marker's second-nearest detection, ``d2nd (B, m)`` its squared distance,
        ``d2 (B, m, N)`` the squared distances of the last round and ``front (B,)``
        whether every predicted marker is more than 1 mm in front of the source.
    """
    gate2 = cfg.gate_px**2
    qp, z = _project_q(R0, t0, P, fx)
    front = (z > 1.0).all(-1)
    R, t = R0, t0
    for rnd in range(max(1, rounds)):
        if rnd:
            qp, _ = _project_q(R, t, P, fx)
        du, dv = _offsets(q, qp)
        if rnd == 0:
            du, dv = _align(q, qp, du, dv, excluded, forced, fm, cfg)
        d2 = _masked_d2(du, dv, excluded)
        nn1, nn2, d1, d2nd = _nearest_two(d2)
        base = np.where(d1 < gate2, nn1, -1)
        if forced is not None:
            base = np.where(fm, forced, base)
        if rnd + 1 < rounds:
            R, t = _refit(model, q, fx, seg, P, base, R, t)
    return base, nn2, d2nd, d2, front


def _align(
    q: np.ndarray,
    qp: np.ndarray,
    du: np.ndarray,
    dv: np.ndarray,
    excluded: np.ndarray | None,
    forced: np.ndarray | None,
    fm: np.ndarray,
    cfg: ClassifierConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Offsets ``(du, dv)`` after the common shift and the in-plane similarity.

    Args:
        q: ``(N, 2)`` detections (fx-pixels).
        qp: ``(B, m, 2)`` projected markers.
        du: ``(B, m, N)`` offsets from ``qp`` to ``q``, u component.
        dv: the v component.
        excluded: ``(B, N)`` bool detections not to use, or None.
        forced: ``(B, m)`` forced detection per type (-1 free), or None.
        fm: ``(B, m)`` bool, the type is forced.
        cfg: configuration.
    """
    su, sv = _common_shift(du, dv, excluded, cfg)
    du = du - su[:, None, None]
    dv = dv - sv[:, None, None]
    qp = qp + np.stack([su, sv], axis=-1)[:, None, :]
    if q.shape[0] >= 2:
        moved = _inplane_similarity(q, qp, _masked_d2(du, dv, excluded), forced, fm, cfg)
        if moved is not None:
            du, dv = _offsets(q, moved)
    return du, dv


def _common_shift(
    du: np.ndarray, dv: np.ndarray, excluded: np.ndarray | None, cfg: ClassifierConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Common image shift ``(su, sv)``, each ``(B,)``, of predicted segments.

    Each marker's offset to its nearest detection (within ``shift_gate_px``) votes; the
    largest group of markers whose offsets agree to within ``shift_agree_fraction *
    gate_px`` of one marker's gives the shift (its mean offset), when it has at least
    two markers (else no shift).

    Args:
        du: ``(B, m, N)`` offsets from the projected markers to the detections, u.
        dv: the v component.
        excluded: ``(B, N)`` bool detections not to use, or None.
        cfg: configuration.
    """
    d2 = _masked_d2(du, dv, excluded)
    nn = np.argmin(d2, axis=-1)
    offd2 = np.take_along_axis(d2, nn[..., None], axis=2)[..., 0]
    ou = np.take_along_axis(du, nn[..., None], axis=2)[..., 0]
    ov = np.take_along_axis(dv, nn[..., None], axis=2)[..., 0]
    good = offd2 < cfg.shift_gate_px**2
    eu = ou[:, :, None] - ou[:, None, :]
    ev = ov[:, :, None] - ov[:, None, :]
    agree = (eu * eu + ev * ev < (cfg.shift_agree_fraction * cfg.gate_px) ** 2) & (
        good[:, :, None] & good[:, None, :]
    )
    kbest = np.argmax(agree.sum(-1), axis=-1)
    sel = agree[np.arange(du.shape[0]), kbest]
    nsel = sel.sum(-1)
    use = nsel >= 2
    su = np.where(use, (ou * sel).sum(-1) / np.maximum(nsel, 1), 0.0)
    sv = np.where(use, (ov * sel).sum(-1) / np.maximum(nsel, 1), 0.0)
    return su, sv


def _inplane_similarity(
    q: np.ndarray,
    qp: np.ndarray,
    d2: np.ndarray,
    forced: np.ndarray | None,
    fm: np.ndarray,
    cfg: ClassifierConfig,
) -> np.ndarray | None:
    """Projected markers ``qp (B, m, 2)`` moved by a fitted 2D similarity, or None.

    The similarity (rotation, scale, shift) is fitted in the least-squares sense to the
    markers whose nearest detection is unambiguous -- within ``gate_px`` and
    ``similarity_nearest_ratio`` times closer than the second nearest -- and to the
    forced ones, for the segments with at least two such markers. It is applied only
    where its scale lies in (``similarity_min_scale``, ``similarity_max_scale``) and
    its rotation under ``similarity_max_rotation_rad``. None when no segment has two
    such markers (``qp`` unchanged).

    Args:
        q: ``(N, 2)`` detections, ``N >= 2`` (fx-pixels).
        qp: ``(B, m, 2)`` projected (and shifted) markers.
        d2: ``(B, m, N)`` their squared distances to the detections (inf: excluded).
        forced: ``(B, m)`` forced detection per type (-1 free), or None.
        fm: ``(B, m)`` bool, the type is forced.
        cfg: configuration.
    """
    gate2 = cfg.gate_px**2
    two = np.partition(d2, 1, axis=-1)[..., :2]
    nn = np.argmin(d2, axis=-1)
    conf = (two[..., 0] < gate2) & (cfg.similarity_nearest_ratio**2 * two[..., 0] < two[..., 1])
    conf |= fm
    nn = np.where(fm, np.maximum(forced, 0) if forced is not None else nn, nn)
    w = conf.astype(float)
    nw = w.sum(-1)
    ok2 = nw >= 2
    if not ok2.any():
        return None
    tgt = q[nn]  # (B, m, 2)
    pc = (qp * w[..., None]).sum(1) / np.maximum(nw, 1)[:, None]
    tc = (tgt * w[..., None]).sum(1) / np.maximum(nw, 1)[:, None]
    a = qp - pc[:, None]
    bq = tgt - tc[:, None]
    # complex LS: b = z a with z = (Σ conj(a) b) / Σ |a|²
    re = (w * (a[..., 0] * bq[..., 0] + a[..., 1] * bq[..., 1])).sum(-1)
    im = (w * (a[..., 0] * bq[..., 1] - a[..., 1] * bq[..., 0])).sum(-1)
    nrm = (w * (a[..., 0] ** 2 + a[..., 1] ** 2)).sum(-1)
    zr = re / np.maximum(nrm, 1e-9)
    zi = im / np.maximum(nrm, 1e-9)
    mag = np.hypot(zr, zi)
    ok2 &= (
        (mag > cfg.similarity_min_scale)
        & (mag < cfg.similarity_max_scale)
        & (np.abs(np.arctan2(zi, zr)) < cfg.similarity_max_rotation_rad)
    )
    zr = np.where(ok2, zr, 1.0)
    zi = np.where(ok2, zi, 0.0)
    pcx = np.where(ok2[:, None], pc, 0.0)
    tcx = np.where(ok2[:, None], tc, 0.0)
    ax = qp - pcx[:, None]
    return (
        np.stack(
            [
                zr[:, None] * ax[..., 0] - zi[:, None] * ax[..., 1],
                zi[:, None] * ax[..., 0] + zr[:, None] * ax[..., 1],
            ],
            axis=-1,
        )
        + tcx[:, None]
    )


def _nearest_two(d2: np.ndarray) -> tuple[np.ndarray, ...]:
    """Nearest and second-nearest detection per marker from ``d2 (B, m, N)``.

    Returns:
        ``nn1, nn2`` (detection indices, ``(B, m)``) and ``d1, d2nd`` (their squared
        distances); with a single detection, ``nn2`` is it too and ``d2nd`` is inf.
    """
    if d2.shape[-1] >= 2:
        two = np.argpartition(d2, 1, axis=-1)[..., :2]
        t2 = np.take_along_axis(d2, two, axis=-1)
        flip = t2[..., 1] < t2[..., 0]
        nn1 = np.where(flip, two[..., 1], two[..., 0])
        nn2 = np.where(flip, two[..., 0], two[..., 1])
        d1 = np.minimum(t2[..., 0], t2[..., 1])
        d2nd = np.maximum(t2[..., 0], t2[..., 1])
    else:
        nn1 = np.zeros(d2.shape[:2], np.int64)
        nn2 = nn1
        d1 = d2[..., 0]
        d2nd = np.full(d2.shape[:2], np.inf)
    return nn1, nn2, d1, d2nd


def _refit(
    model: _Model,
    q: np.ndarray,
    fx: float,
    seg: np.ndarray,
    P: np.ndarray,
    base: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``R, t`` replaced by the weak-perspective fit of assignments ``base (B, m)``.

    Only where the fit is valid and has at least ``max(4, m - max_missing)`` types;
    elsewhere the pose is kept.
    """
    m = model.m
    mask1 = base >= 0
    n1 = mask1.sum(-1)
    pat1 = np.where(n1 == m, 0, 1 + np.argmin(mask1, axis=-1)) if model.max_missing else 0
    fit1 = _wp_fit(q[np.maximum(base, 0)], mask1, model.W[seg, pat1], P, fx)
    ok1 = fit1.ok & (n1 >= max(4, m - model.max_missing))
    R = np.where(ok1[:, None, None], fit1.R, R)
    t = np.where(ok1[:, None], fit1.t, t)
    return R, t


def _local_alternatives(
    model: _Model,
    base: np.ndarray,
    nn2: np.ndarray,
    d2nd: np.ndarray,
    d2: np.ndarray,
    fm: np.ndarray,
    gate2: float,
    swaps: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """The nearest assignment and its single-move alternatives, with their validity.

    Candidate 0 is ``base``; ``1 + k`` moves type ``k`` to its second-nearest detection
    (valid within the gate); ``1 + m + k`` leaves type ``k`` missing (valid while fewer
    than ``max_missing`` are); with ``swaps``, one candidate per type pair swaps their
    detections (valid when both stay within the gate). Forced types never move.

    Args:
        model: design tables.
        base: ``(B, m)`` nearest assignment (-1 missing).
        nn2: ``(B, m)`` second-nearest detection per type.
        d2nd: ``(B, m)`` its squared distance.
        d2: ``(B, m, N)`` squared distances to every detection.
        fm: ``(B, m)`` bool, the type is forced.
        gate2: squared gate radius (fx-pixels²).
        swaps: include the pair swaps.

    Returns:
        ``cands (B, A, m)`` and ``valid (B, A)``.
    """
    B, m = base.shape
    bi = np.arange(B)
    pa, pb = _pairs(m)
    A = 1 + 2 * m + (pa.size if swaps else 0)
    cands = np.repeat(base[:, None, :], A, axis=1)
    valid = np.ones((B, A), bool)
    nmiss = (base < 0).sum(-1)
    for k in range(m):
        cands[:, 1 + k, k] = nn2[:, k]
        valid[:, 1 + k] = (d2nd[:, k] < gate2) & ~fm[:, k]
        cands[:, 1 + m + k, k] = -1
        valid[:, 1 + m + k] = (base[:, k] >= 0) & (nmiss < model.max_missing) & ~fm[:, k]
    if swaps:
        for j, (a, b) in enumerate(zip(pa, pb, strict=True)):
            c = 1 + 2 * m + j
            cands[:, c, a] = base[:, b]
            cands[:, c, b] = base[:, a]
            ok = (base[:, a] >= 0) & (base[:, b] >= 0) & (base[:, a] != base[:, b])
            ok &= ~fm[:, a] & ~fm[:, b]
            ok &= d2[bi, a, np.maximum(base[:, b], 0)] < gate2
            ok &= d2[bi, b, np.maximum(base[:, a], 0)] < gate2
            valid[:, c] = ok
    return cands, valid


def _score_candidates(
    model: _Model,
    q: np.ndarray,
    fx: float,
    seg: np.ndarray,
    cands: np.ndarray,
    valid: np.ndarray,
    prior: _Prior | None,
    head: np.ndarray | None,
    cfg: ClassifierConfig,
    det_cost: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """Score the valid candidates ``cands (B, A, m)`` (flattened), scatter back.

    Returns:
        ``cost (B, A)`` (inf where invalid) and the fits' ``R (B, A, 3, 3)``,
        ``t (B, A, 3)`` and ``scale (B, A)`` (identity, 0, 1 where invalid).
    """
    B, A = valid.shape
    rb, ra = np.nonzero(valid)
    cost = np.full((B, A), np.inf)
    fR = np.tile(np.eye(3), (B, A, 1, 1))
    ft = np.zeros((B, A, 3))
    fs = np.ones((B, A))
    if rb.size:
        sub = prior.rows(rb) if prior is not None else None
        c1, f1 = _score(model, q, fx, seg[rb], cands[rb, ra][:, None, :], sub, head, cfg, det_cost)
        cost[rb, ra] = c1[:, 0]
        fR[rb, ra], ft[rb, ra], fs[rb, ra] = f1.R[:, 0], f1.t[:, 0], f1.scale[:, 0]
    return cost, fR, ft, fs


def _best_of(
    cands: np.ndarray, cost: np.ndarray, fR: np.ndarray, ft: np.ndarray, fs: np.ndarray
) -> _Match:
    """The best and second-best candidate per request, as a :class:`_Match`."""
    B, A = cost.shape
    bi = np.arange(B)
    if A >= 2:
        two = np.argpartition(cost, 1, axis=1)[:, :2]
        c2 = np.take_along_axis(cost, two, axis=1)
        flip = c2[:, 1] < c2[:, 0]
        best = np.where(flip, two[:, 1], two[:, 0])
        second = np.where(flip, two[:, 0], two[:, 1])
    else:
        best = second = np.zeros(B, dtype=np.int64)
    cbest = cost[bi, best]
    csecond = cost[bi, second] if A >= 2 else np.full(B, np.inf)
    found = np.isfinite(cbest)
    with np.errstate(invalid="ignore"):
        margin = np.where(np.isfinite(csecond), csecond - cbest, np.inf)
    return _Match(
        det=np.where(found[:, None], cands[bi, best], -1),
        cost=cbest,
        margin=margin,
        alt_det=cands[bi, second],
        R=fR[bi, best],
        t=ft[bi, best],
        scale=fs[bi, best],
        cands=cands,
        cand_cost=cost,
    )
