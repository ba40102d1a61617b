"""Seed hypotheses: one segment's markers found without any pose, at the cloud's ends.

At both ends of the detection cloud (along its principal axis) every set of ``m``
markers on the ``seed_window`` detections around the extreme detection is tested in
every order (:func:`_seed_candidates`): first the pattern's affine dependency, then how
close the affine camera is to a scaled orthographic one, then a weak-perspective fit.
Swap variants of the best are added (:func:`_with_seed_swaps`), all are ranked by their
fit plus a cheap look-ahead at the neighbouring segments (:func:`_lookahead`), and the
best become one-segment chains (:func:`_make_seeds`). Segments with known labels seed
one chain at their true indices instead.
"""

from __future__ import annotations

import math

import numpy as np

from stent_instantiation.classify.chains import _Chain, _normalise_depth, _Seg
from stent_instantiation.classify.config import ClassifierConfig
from stent_instantiation.classify.costs import _evidence_cost, _head_cost, _sigma2
from stent_instantiation.classify.frame import _Frame
from stent_instantiation.classify.matching import _pairs
from stent_instantiation.classify.pattern import _combinations, _Model
from stent_instantiation.classify.poses import _project_q
from stent_instantiation.classify.weak_perspective import _FIT_FIELDS, _Fit, _wp_fit

#: Scale of the relative singular-value gap of a seed's affine camera (0: a scaled
#: orthographic camera) in the seed score ``(gap / _ORTHO_GAP_SCALE)²``.
_ORTHO_GAP_SCALE = 0.1

#: Seed candidates given a weak-perspective fit (best affine-dependency residuals
#: first): this many times ``seed_fits`` survive the first stage.
_STAGE1_FACTOR = 8

#: Seeds (best first) whose two-marker swap variants are added.
_SWAP_TOP = 8


def _scale_z(scale: np.ndarray, s0: float, cfg: ClassifierConfig) -> np.ndarray:
    """Log image scale about the isocenter magnification ``s0``, in ``seed_scale_sigma``."""
    return np.log(np.maximum(scale, 1e-9) / s0) / cfg.seed_scale_sigma


def _ortho_gap(
    a1: np.ndarray, a2: np.ndarray, s0: float, cfg: ClassifierConfig
) -> tuple[np.ndarray, np.ndarray]:
    """How far affine cameras (rows ``a1, a2 (..., 3)``) are from scaled orthographic.

    Returns:
        ``rel (...,)`` the relative singular-value gap ``(σ1 - σ2) / (σ1 + σ2)`` and
        ``z (...,)`` the log of the mean singular value about ``s0`` in units of
        ``seed_scale_sigma``.
    """
    s11 = (a1 * a1).sum(-1)
    s22 = (a2 * a2).sum(-1)
    s12 = (a1 * a2).sum(-1)
    tr = s11 + s22
    sq = np.sqrt(np.maximum(s11 * s22 - s12 * s12, 0.0))
    k = np.sqrt(tr + 2.0 * sq)
    rel = np.sqrt(np.maximum(tr - 2.0 * sq, 0.0)) / np.maximum(k, 1e-12)
    return rel, _scale_z(0.5 * k, s0, cfg)


def _seed_sets(
    model: _Model,
    q: np.ndarray,
    anchor: int,
    s0: float,
    cfg: ClassifierConfig,
    excluded: np.ndarray | None,
) -> tuple[np.ndarray, int, np.ndarray] | None:
    """Detection sets around ``anchor`` that may hold one segment's markers.

    The ``seed_window - 1`` detections nearest the anchor and within reach of it (1.25
    times the pattern's image diameter plus two gates) give every set of ``m``
    distinct detections with the anchor first, then every set of ``m - 1`` with one of
    them repeated (a merged detection).

    Returns:
        ``ids (S, m)`` (the distinct sets first), their number ``n_distinct`` and
        ``base (S4, m - 1)`` (the ``m - 1`` sets, for one-missing seeds); None when too
        few detections are in reach.
    """
    m = model.m
    d = np.linalg.norm(q - q[anchor], axis=1)
    d[anchor] = np.inf
    if excluded is not None:
        d[excluded] = np.inf
    reach = 1.25 * s0 * model.diameter_mm + 2.0 * cfg.gate_px
    order = np.argsort(d)[: cfg.seed_window - 1]
    order = order[d[order] <= reach]
    if order.size < m - 2:
        return None
    sets = []
    if order.size >= m - 1:
        sub = _combinations(order.size, m - 1)
        sets.append(np.concatenate([np.full((sub.shape[0], 1), anchor), order[sub]], axis=1))
    sub = _combinations(order.size, m - 2)
    base = np.concatenate([np.full((sub.shape[0], 1), anchor), order[sub]], axis=1)  # (S, m-1)
    for k in range(m - 1):
        sets.append(np.concatenate([base, base[:, k : k + 1]], axis=1))
    ids = np.concatenate(sets, axis=0)  # (S, m): the last column may repeat one
    n_distinct = sets[0].shape[0] if order.size >= m - 1 else 0
    return ids, n_distinct, base


def _affine_survivors(
    model: _Model, q: np.ndarray, ids: np.ndarray, s0: float, cfg: ClassifierConfig
) -> tuple[np.ndarray, np.ndarray] | None:
    """The (set, permutation) pairs worth a pose fit, in two stages.

    Stage 1: ``r[p, s] = Σ_j Wp[p, j] X[s, j]``, the pattern's affine dependency, for
    both coordinates -- two products ``(m!, m) @ (m, S)``; pairs within
    ``seed_affine_sigma`` standard deviations, at most ``8 seed_fits`` of the best,
    survive. Stage 2: the affine camera of each survivor, scored by that residual, its
    distance from a scaled orthographic camera and its scale prior; the
    ``seed_fits`` best are kept.

    Returns:
        ``s_idx, p_idx`` (set and permutation index per survivor), or None.
    """
    P_ = model.perms.shape[0]
    Xu = q[ids, 0].T  # (m, S)
    Xv = q[ids, 1].T
    ru = model.Wp @ Xu  # (m!, S)
    rv = model.Wp @ Xv
    r2 = (ru * ru + rv * rv).T.ravel()  # (S * m!,), index s * m! + p
    sig2 = cfg.noise_px**2 + (s0 * cfg.drift_mm) ** 2
    cand = np.flatnonzero(r2 <= cfg.seed_affine_sigma**2 * sig2)
    K1 = _STAGE1_FACTOR * cfg.seed_fits
    if cand.size > K1:
        cand = cand[np.argpartition(r2[cand], K1 - 1)[:K1]]
    if cand.size == 0:
        return None
    s_idx, p_idx = np.divmod(cand, P_)
    G = model.Wperm[p_idx] @ q[ids[s_idx]]  # (T, 4, 2)
    rel, ls = _ortho_gap(G[:, :3, 0], G[:, :3, 1], s0, cfg)
    score = r2[cand] / sig2 + (rel / _ORTHO_GAP_SCALE) ** 2 + ls * ls
    K2 = cfg.seed_fits
    if cand.size > K2:
        keep = np.argpartition(score, K2 - 1)[:K2]
        s_idx, p_idx = s_idx[keep], p_idx[keep]
    return s_idx, p_idx


def _seed_candidates(
    model: _Model,
    q: np.ndarray,
    fx: float,
    anchor: int,
    s0: float,
    cfg: ClassifierConfig,
    model_seg: int,
    excluded: np.ndarray | None = None,
    head: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, _Fit]:
    """Full-pattern seed hypotheses containing detection ``anchor``.

    Every set of ``m`` markers on the ``seed_window`` detections nearest the anchor
    (anchor included) is tested: m distinct detections, or m - 1 of them with one
    explaining two merged markers, in every order. One matrix product scores them all
    by the pattern's affine dependency ``Σ w_k x_k`` (zero for any affine camera, so
    independent of the pose, the radius and the ovalisation of the segment); the best
    pass to a weak-perspective fit with model segment ``model_seg``, scored by its
    residual, the merge penalty and a prior on the image scale. With ``max_missing``,
    the one-missing hypotheses of :func:`_four_marker_seeds` join them.

    Args:
        model: design tables.
        q: ``(N, 2)`` detections (fx-pixels).
        fx: focal length (px).
        anchor: the detection every hypothesis contains.
        s0: image scale at the isocenter (fx-pixels per mm).
        cfg: configuration.
        model_seg: the design segment the hypotheses are fitted with.
        excluded: ``(N,)`` bool detections not to use, or None.
        head: ``(3,)`` head direction in the camera frame, or None.

    Returns:
        ``cost (T,)`` sorted ascending (finite only), ``det (T, m)`` detection per type
        and the fits (None when there is no hypothesis).
    """
    m = model.m
    empty = (np.zeros(0), np.zeros((0, m), dtype=np.int64), None)
    found = _seed_sets(model, q, anchor, s0, cfg, excluded)
    if found is None:
        return empty  # type: ignore[return-value]
    ids, n_distinct, base = found
    survivors = _affine_survivors(model, q, ids, s0, cfg)
    if survivors is None:
        return empty  # type: ignore[return-value]
    s_idx, p_idx = survivors
    is_dup = np.arange(ids.shape[0]) >= n_distinct
    det = ids[s_idx[:, None], model.inv_perms[p_idx]]  # (T, m) detection per type
    T = det.shape[0]
    mask = np.ones(det.shape, bool)
    W = np.broadcast_to(model.W[model_seg, 0], (T, 4, m))
    fit = _wp_fit(q[det], mask, W, np.broadcast_to(model.P[model_seg], (T, m, 3)), fx)
    data = fit.res2.sum(-1) / _sigma2(fit.scale, cfg)
    ls = _scale_z(fit.scale, s0, cfg)
    cost = (
        data
        + ls * ls
        + np.where(is_dup[s_idx], cfg.duplicate_cost, 0.0)
        + _head_cost(fit.R, head, cfg)
    )
    cost = np.where(fit.ok, cost, np.inf)
    if model.max_missing:
        c4, det4, f4 = _four_marker_seeds(model, q, fx, base, s0, cfg, model_seg, head)
        cost = np.concatenate([cost, c4])
        det = np.concatenate([det, det4])
        fit = _Fit(*(np.concatenate([getattr(fit, k), getattr(f4, k)]) for k in _FIT_FIELDS))
    srt = np.argsort(cost)
    srt = srt[np.isfinite(cost[srt])]
    fit = _Fit(fit.R[srt], fit.t[srt], fit.scale[srt], fit.centre[srt], fit.res2[srt], fit.ok[srt])
    return cost[srt], det[srt], fit


def _four_marker_seeds(
    model: _Model,
    q: np.ndarray,
    fx: float,
    base: np.ndarray,
    s0: float,
    cfg: ClassifierConfig,
    model_seg: int,
    head: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, _Fit]:
    """One-missing seed hypotheses from the ``m - 1`` detection sets ``base (S4, m - 1)``.

    The affine camera of 4 points is exact, so only how far it is from a scaled
    orthographic camera, and its scale, test a hypothesis (every missing type and
    order); the ``seed_fits // 2`` best get a weak-perspective fit, costed with the
    missing-marker penalty.

    Returns:
        ``cost (K4,)`` (inf where the fit failed), ``det (K4, m)`` and the fits.
    """
    m = model.m
    Xb = q[base]  # (S4, m - 1, 2)
    S4 = Xb.shape[0]
    W4 = model.W4.reshape(-1, m - 1)  # (m * P4 * 4, m - 1)
    G4 = (W4[None] @ Xb).reshape(S4, m, -1, 4, 2)  # (S4, m, P4, 4, 2)
    rel, ls4 = _ortho_gap(G4[..., :3, 0], G4[..., :3, 1], s0, cfg)
    score4 = ((rel / _ORTHO_GAP_SCALE) ** 2 + ls4 * ls4).ravel()
    K4 = min(cfg.seed_fits // 2, score4.size)
    top4 = np.argpartition(score4, K4 - 1)[:K4]
    s4, mu4, p4 = np.unravel_index(top4, (S4, m, model.types4.shape[1]))
    det4 = np.full((K4, m), -1, dtype=np.int64)
    det4[np.arange(K4)[:, None], model.types4[mu4, p4]] = base[s4]
    mask4 = det4 >= 0
    f4 = _wp_fit(
        q[np.maximum(det4, 0)],
        mask4,
        model.W[model_seg, 1 + mu4],
        np.broadcast_to(model.P[model_seg], (K4, m, 3)),
        fx,
    )
    l4 = _scale_z(f4.scale, s0, cfg)
    c4 = (
        f4.res2.sum(-1) / _sigma2(f4.scale, cfg)
        + l4 * l4
        + cfg.missing_cost
        + _head_cost(f4.R, head, cfg)
    )
    return np.where(f4.ok, c4, np.inf), det4, f4


def _lookahead(frame: _Frame, det: np.ndarray, fit: _Fit) -> np.ndarray:
    """Cheap neighbour test of seed hypotheses ``(T,)``; ``(T,)`` costs, lower is better.

    Predict the segment above and below (same rotation, design spacing, chain depth
    from the isocenter prior), remove the common image shift (median offset to the
    nearest detections), and sum the truncated squared distances of the predicted
    markers to their nearest detections, in units of ``(gate_px / 2)²``, plus the
    shift in units of ``shift_gate_px``; the better direction counts.
    """
    model, cfg = frame.model, frame.cfg
    T = det.shape[0]
    mid = model.n // 2
    dz = (
        float(
            model.centre_offset(
                np.array([mid]), np.array([min(mid + 1, model.n - 1)]), cfg.gap_compression
            )[0]
        )
        if model.n > 1
        else 0.0
    )
    if dz == 0.0:
        return np.zeros(T)
    w0 = cfg.depth_prior_weight
    ls = (np.log(np.maximum(fit.scale, 1e-9)) + w0 * math.log(frame.s0)) / (1.0 + w0)
    Z = frame.fx / np.exp(ls)
    t = fit.t * (Z / np.maximum(fit.t[:, 2], 1e-6))[:, None]
    z = fit.R[:, :, 2]
    P = model.P[mid]
    out = np.full(T, np.inf)
    gate2 = cfg.gate_px**2
    used = np.zeros((T, frame.N), bool)
    np.put_along_axis(used, np.maximum(det, 0), True, axis=1)
    for sign in (1.0, -1.0):
        tn = t + z * (sign * dz)
        qp, zz = _project_q(fit.R, tn, np.broadcast_to(P, (T, *P.shape)), frame.fx)
        du = frame.q[None, None, :, 0] - qp[..., 0, None]  # (T, m, N)
        dv = frame.q[None, None, :, 1] - qp[..., 1, None]
        d2 = np.where(used[:, None, :], np.inf, du * du + dv * dv)
        nn = np.argmin(d2, axis=-1)
        ou = np.median(np.take_along_axis(du, nn[..., None], -1)[..., 0], axis=1)
        ov = np.median(np.take_along_axis(dv, nn[..., None], -1)[..., 0], axis=1)
        du = du - ou[:, None, None]
        dv = dv - ov[:, None, None]
        d2 = np.where(used[:, None, :], np.inf, du * du + dv * dv)
        c = np.minimum(d2.min(axis=-1), gate2).sum(-1) * (4.0 / gate2)
        c = c + (ou * ou + ov * ov) / cfg.shift_gate_px**2
        out = np.minimum(out, np.where((zz > 1.0).all(-1), c, np.inf))
    return out


def _swap_variants_of(frame: _Frame, det: np.ndarray) -> list[np.ndarray]:
    """``det`` with two types' detections swapped, for pairs within ``2 gate_px``."""
    out = []
    q = frame.q
    m = det.shape[0]
    lim2 = (2.0 * frame.cfg.gate_px) ** 2
    for a in range(m):
        for b in range(a + 1, m):
            da, db = det[a], det[b]
            if da < 0 or db < 0 or da == db:
                continue
            d = q[da] - q[db]
            if d @ d < lim2:
                v = det.copy()
                v[a], v[b] = db, da
                out.append(v)
    return out


def _with_seed_swaps(
    frame: _Frame, cost: np.ndarray, det: np.ndarray, fit: _Fit, top: int = _SWAP_TOP
) -> tuple[np.ndarray, np.ndarray, _Fit]:
    """Seeds ``(cost, det, fit)`` with the swap variants of the ``top`` best appended.

    Two markers that nearly coincide in the image are told apart only by the segment's
    neighbours, which the look-ahead tests; each new variant (two nearby markers
    swapped, :func:`_swap_variants_of`) is fitted and costed like a seed.
    """
    model, cfg = frame.model, frame.cfg
    extra = []
    have = {tuple(int(x) for x in d) for d in det}
    for k in range(min(top, det.shape[0])):
        for v in _swap_variants_of(frame, det[k]):
            key = tuple(int(x) for x in v)
            if key not in have:
                have.add(key)
                extra.append(v)
    if not extra:
        return cost, det, fit
    X = np.array(extra)
    T = X.shape[0]
    mid = model.n // 2
    f2 = _wp_fit(
        frame.q[X],
        np.ones(X.shape, bool),
        np.broadcast_to(model.W[mid, 0], (T, 4, model.m)),
        np.broadcast_to(model.P[mid], (T, model.m, 3)),
        frame.fx,
    )
    pa, pb = _pairs(model.m)
    dups = (X[:, pa] == X[:, pb]).sum(-1)
    ls = _scale_z(f2.scale, frame.s0, cfg)
    c2 = (
        f2.res2.sum(-1) / _sigma2(f2.scale, cfg)
        + ls * ls
        + dups * cfg.duplicate_cost
        + _head_cost(f2.R, frame.head, cfg)
        + _evidence_cost(X, frame.det_cost)
    )
    c2 = np.where(f2.ok, c2, np.inf)
    fit = _Fit(*(np.concatenate([getattr(fit, k), getattr(f2, k)]) for k in _FIT_FIELDS))
    return np.concatenate([cost, c2]), np.concatenate([det, X]), fit


def _make_seeds(frame: _Frame) -> list[_Chain]:
    """Seed chains from both ends of the detection cloud (or from known labels).

    Returns:
        One chain with absolute indices when some segment has 4 or more known markers;
        else up to ``seeds_per_end`` full-pattern and ``seeds_per_end // 2``
        one-missing one-segment chains per end; none with fewer than 4 detections.
    """
    known = _known_seed(frame)
    if known is not None:
        return [known]
    if frame.N < 4:
        return []
    q = frame.q
    qc = q - q.mean(axis=0)
    _, evecs = np.linalg.eigh(qc.T @ qc)
    tau = qc @ evecs[:, -1]
    centroid = q.mean(axis=0)
    chains: list[_Chain] = []
    mid = frame.model.n // 2
    used: set[int] = set()
    for order in (np.argsort(tau, kind="stable"), np.argsort(-tau, kind="stable")):
        anchors = [a for a in _anchors(frame, order) if a not in used]
        used.update(anchors)
        found = []
        for anchor in anchors:
            c, d, f = _seed_candidates(
                frame.model, q, frame.fx, anchor, frame.s0, frame.cfg, mid, None, frame.head
            )
            if c.size:
                found.append((c, d, f))
        if not found:
            continue
        cost = np.concatenate([c for c, _, _ in found])
        det = np.concatenate([d for _, d, _ in found])
        fit = _Fit(*(np.concatenate([getattr(f, k) for _, _, f in found]) for k in _FIT_FIELDS))
        cost = cost + _evidence_cost(det, frame.det_cost)
        cost, det, fit = _with_seed_swaps(frame, cost, det, fit)
        chains.extend(_ranked_seeds(frame, cost, det, fit, centroid))
    return chains


def _anchors(frame: _Frame, order: np.ndarray) -> list[int]:
    """The ``seed_anchors`` detections seeds start from at one end of the cloud.

    ``order`` lists the detections from that end inward. The most extreme ones are
    taken, skipping (when scores or shapes give evidence) those whose best evidence cost
    is over ``anchor_max_evidence`` -- a false blob at the end of the cloud must not be
    the only place seeds start from -- unless too few remain.
    """
    k = frame.cfg.seed_anchors
    if frame.det_cost is None:
        return [int(a) for a in order[:k]]
    best = frame.det_cost.min(axis=1)
    good = [int(a) for a in order if best[a] <= frame.cfg.anchor_max_evidence]
    head = [int(a) for a in order[: 2 * k]]
    picked = [a for a in good if a in head][:k]
    for a in head:
        if len(picked) >= k:
            break
        if a not in picked:
            picked.append(a)
    return picked


def _known_seed(frame: _Frame) -> _Chain | None:
    """The chain of the segments with at least 4 known markers (absolute indices)."""
    model, q = frame.model, frame.q
    known_segs: dict[int, _Seg] = {}
    for i in range(model.n):
        f = frame.forced[i]
        mask = f >= 0
        if mask.sum() >= 4 and (model.m - mask.sum()) <= model.max_missing:
            pat = 0 if mask.all() else 1 + int(np.argmin(mask))
            fit = _wp_fit(
                q[np.maximum(f, 0)][None],
                mask[None],
                model.W[i, pat][None],
                model.P[i][None],
                frame.fx,
            )
            if fit.ok[0]:
                known_segs[i] = _Seg(
                    np.where(mask, f, -1), fit.R[0], fit.t[0], float(fit.scale[0]), 0.0
                )
    if not known_segs:
        return None
    used = np.zeros(frame.N, bool)
    for sg in known_segs.values():
        used[sg.det[sg.det >= 0]] = True
    chain = _Chain(0, known_segs, used, fixed_index=True)
    _normalise_depth(frame, chain)
    return chain


def _ranked_seeds(
    frame: _Frame, cost: np.ndarray, det: np.ndarray, fit: _Fit, centroid: np.ndarray
) -> list[_Chain]:
    """One-segment chains of the best distinct seeds of one end.

    Full-pattern and one-missing seeds are ranked separately by cost plus look-ahead
    (the missing-marker penalty would otherwise push every true 4-marker seed below
    wrong 5-marker ones borrowing a neighbour's marker); the best ``seeds_per_end`` and
    ``seeds_per_end // 2`` are kept. A seed's index guess is the distal end (0) when
    its +z (proximal) axis points into the cloud (toward ``centroid``), else the
    proximal end.
    """
    model, cfg = frame.model, frame.cfg
    look = _lookahead(frame, det, fit)
    four = (det < 0).any(axis=1)
    chains: list[_Chain] = []
    for kind, quota in ((False, cfg.seeds_per_end), (True, cfg.seeds_per_end // 2)):
        sel = np.flatnonzero(four == kind)
        order = sel[np.argsort((cost + look)[sel], kind="stable")]
        seen: set[tuple[int, ...]] = set()
        for k in order:
            key = tuple(int(x) for x in det[k])
            if key in seen or not np.isfinite(cost[k]):
                continue
            seen.add(key)
            z2 = fit.R[k][:2, 2]
            inward = float(np.dot(z2, centroid - fit.centre[k])) > 0.0
            j_guess = 0 if inward else model.n - 1
            used = np.zeros(frame.N, bool)
            used[det[k][det[k] >= 0]] = True
            seg = _Seg(det[k].copy(), fit.R[k], fit.t[k], float(fit.scale[k]), float(cost[k]))
            chains.append(_Chain(j_guess, {0: seg}, used))
            _normalise_depth(frame, chains[-1])
            if len(seen) >= quota:
                break
    return chains
