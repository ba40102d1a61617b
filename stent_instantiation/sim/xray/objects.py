"""The object stage of a frame: trace the boxes, balls and tubes, their transmission and labels.

Pixels that a marker window reaches (a box, a ball or a labelled tube piece: "marker
pixels", space A) get ``marker_supersample²`` rays per pixel for every object there (the
markers and the tube pieces crossing them); all other pixels that a tube reaches (space
B) get ``supersample²``. Chords of all primitives are summed per ray (so overlaps are
exact) before the exponential; the label mask holds, per marker pixel, the marker with
the largest pixel-averaged chord.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stent_instantiation.geometry.carm import CArm
from stent_instantiation.sim.materials import mu_per_mm
from stent_instantiation.sim.xray.params import XrayParams
from stent_instantiation.sim.xray.primitives import Balls, Boxes, Tubes
from stent_instantiation.sim.xray.sampling import _midpoint, _motion_samples, supersample_offsets
from stent_instantiation.sim.xray.windows import (
    _chords_batches,
    _Group,
    _group_pixels,
    _merge_sets,
    _prepare_balls,
    _prepare_boxes,
    _prepare_tubes,
    _Set,
    _windows,
)
from stent_instantiation.stopwatch import Stopwatch


class _Space:
    """Supersample rays of a set of pixels: per material, summed chord lengths."""

    def __init__(self, pixels: np.ndarray, n_sub: int, n_image: int, weights: np.ndarray | None):
        self.pixels = pixels  # (n,) flat pixel indices
        self.n = pixels.size
        self.n_sub = n_sub
        self.weights = weights  # (n_sub,) float32 summing to 1, or None = equal
        #: flat pixel (or the off-image sentinel n_image) -> compact index, trash = n
        self.cmap = np.full(n_image + 1, self.n, dtype=np.int64)
        self.cmap[pixels] = np.arange(self.n)
        self.rays: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}

    def add(self, material: str, g: _Group, rows: np.ndarray, L: np.ndarray) -> None:
        """Add the chords ``L (n_b, K)`` of ``g``'s instances ``rows`` (contiguous)."""
        assert g.cidx is not None
        nz = np.flatnonzero(L)
        if nz.size == 0:
            return
        # nz = row * K + pixel * n_sub + sub, with K = pixels * n_sub
        q_i, s_i = np.divmod(nz, self.n_sub)
        ray = g.cidx[rows[0] :].reshape(-1)[q_i] * self.n_sub + s_i
        self.rays.setdefault(material, []).append((ray, L.reshape(-1)[nz]))

    def pixel_mean(self, per_ray: np.ndarray) -> np.ndarray:
        """``(n,)`` mean over each pixel's rays of ``per_ray (n, n_sub)``."""
        if self.weights is None:
            return per_ray.mean(axis=1)
        return per_ray @ self.weights

    def lengths(self) -> dict[str, np.ndarray]:
        """Per material, ``(n, n_sub)`` float32 summed chord length of every ray, mm."""
        out = {}
        size = (self.n + 1) * self.n_sub
        for mat, items in self.rays.items():
            ray = np.concatenate([r for r, _ in items])
            val = np.concatenate([v for _, v in items])
            Lm = np.bincount(ray, weights=val, minlength=size)[: self.n * self.n_sub]
            out[mat] = Lm.astype(np.float32).reshape(self.n, self.n_sub)
        return out


class _LabelSink:
    """Per marker pixel: the largest pixel-averaged marker chord and that marker's label."""

    def __init__(self, n: int):
        self.n = n
        self.c: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.lab: list[np.ndarray] = []

    def add(self, st: _Set, g: _Group, rows: np.ndarray, L: np.ndarray, n_sub: int) -> None:
        assert g.cidx is not None and st.labels is not None
        per_pix = L.reshape(rows.size, -1, n_sub).sum(axis=2) * np.float32(1.0 / n_sub)
        hit = np.flatnonzero(per_pix)
        if hit.size:
            r_i, p_i = np.divmod(hit, per_pix.shape[1])
            self.c.append(g.cidx[rows[r_i], p_i])
            self.v.append(per_pix.reshape(-1)[hit])
            self.lab.append(st.labels[g.prim[rows[r_i]]])

    def images(self, pixels: np.ndarray, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
        """``(label_mask (H, W) int32, marker_chord_mm (H, W) float32)``."""
        label_mask = np.zeros(H * W, np.int32)
        marker = np.zeros(H * W, np.float32)
        if self.c:
            ci = np.concatenate(self.c)
            vals = np.concatenate(self.v)
            labs = np.concatenate(self.lab)
            best = np.zeros(self.n + 1, np.float32)
            np.maximum.at(best, ci, vals)
            win = (vals >= best[ci]) & (ci < self.n)
            lab_cmp = np.zeros(self.n + 1, np.int32)
            lab_cmp[ci[win]] = labs[win]
            label_mask[pixels] = lab_cmp[: self.n]
            marker[pixels] = best[: self.n]
        return label_mask.reshape(H, W), marker.reshape(H, W)


@dataclass
class _Objects:
    """What the object stage returns."""

    path_mm: dict[str, np.ndarray]
    label_mask: np.ndarray
    marker_chord_mm: np.ndarray


@dataclass
class _Samples:
    """The supersample offsets ``(m, 2)`` px of both spaces, with their weights.

    Under motion each offset carries its sub-exposure shift (:func:`_motion_samples`);
    ``lo_shift`` / ``hi_shift`` bound the shifts (windows are swept over them) and
    ``sub_mid`` are the marker offsets at the exposure midpoint ``mid`` (label mask).
    """

    lo: np.ndarray
    w_lo: np.ndarray | None
    hi: np.ndarray
    w_hi: np.ndarray | None
    lo_shift: np.ndarray
    hi_shift: np.ndarray
    sub_mid: np.ndarray
    mid: np.ndarray | None


def _ray_samples(params: XrayParams, shifts: np.ndarray | None) -> _Samples:
    """The :class:`_Samples` of ``params`` under the motion ``shifts (S, 2)`` (or None)."""
    sub_lo = supersample_offsets(params.supersample, params.supersample_pattern)
    sub_hi = supersample_offsets(params.marker_supersample, params.supersample_pattern)
    if shifts is None:
        (sub_lo_all, w_lo), (sub_hi_all, w_hi) = (sub_lo, None), (sub_hi, None)
        lo_shift = hi_shift = np.zeros(2)
        return _Samples(sub_lo_all, w_lo, sub_hi_all, w_hi, lo_shift, hi_shift, sub_hi, None)
    full = params.motion_full_sampling
    sub_lo_all, w_lo = _motion_samples(sub_lo, shifts, full)
    sub_hi_all, w_hi = _motion_samples(sub_hi, shifts, full)
    lo_shift, hi_shift = shifts.min(axis=0), shifts.max(axis=0)
    # Under motion the label mask comes from a separate pass at the exposure midpoint.
    mid = _midpoint(shifts)
    sub_mid = sub_hi - mid[None, :]
    return _Samples(sub_lo_all, w_lo, sub_hi_all, w_hi, lo_shift, hi_shift, sub_mid, mid)


@dataclass
class _Plan:
    """The windows of a frame's primitives and the two ray spaces they write to.

    ``marker_groups`` (the labelled sets: boxes, balls, labelled tubes) and
    ``hi_tube_groups`` (the other tube windows' marker pixels) are traced in space A,
    ``tube_groups`` in space B, ``label_groups`` (motion only) at the exposure midpoint for
    the label mask.
    """

    sets: list[_Set]
    marker_groups: list[tuple[_Set, _Group]]
    hi_tube_groups: list[tuple[_Set, _Group]]
    tube_groups: list[tuple[_Set, _Group]]
    label_groups: list[tuple[_Set, _Group]]
    space_a: _Space
    space_b: _Space


def _plan(
    carm: CArm,
    boxes: Sequence[Boxes],
    tubes: Sequence[Tubes],
    samples: _Samples,
    balls: Sequence[Balls] = (),
) -> _Plan:
    """Windows of every primitive, the marker (A) and other object (B) pixels."""
    H, W = carm.height, carm.width
    lo_shift, hi_shift = samples.lo_shift, samples.hi_shift
    sets = [_prepare_boxes(carm, b) for b in boxes if len(b)]
    sets += [_prepare_tubes(carm, t) for t in tubes if len(t)]
    sets += [_prepare_balls(carm, b) for b in balls if len(b)]
    sets = _merge_sets(sets)
    marked = [st for st in sets if st.labels is not None]
    marker_groups = [(st, g) for st in marked for g in _windows(carm, st, lo_shift, hi_shift)]
    tube_groups = [
        (st, g) for st in sets if st.labels is None for g in _windows(carm, st, lo_shift, hi_shift)
    ]
    label_groups: list[tuple[_Set, _Group]] = []
    if samples.mid is not None:
        mid = samples.mid
        label_groups = [(st, g) for st in marked for g in _windows(carm, st, mid, mid)]
    raw: dict[int, np.ndarray] = {}
    mark_a = np.zeros(H * W + 1, dtype=bool)
    mark_b = np.zeros(H * W + 1, dtype=bool)
    for _, g in marker_groups + label_groups:
        raw[id(g)] = _group_pixels(g, W, H)
        mark_a[raw[id(g)]] = True
    for _, g in tube_groups:
        raw[id(g)] = _group_pixels(g, W, H)
        mark_b[raw[id(g)]] = True
    mark_a[H * W] = False
    mark_b &= ~mark_a
    mark_b[H * W] = False
    space_a = _Space(np.flatnonzero(mark_a), samples.hi.shape[0], H * W, samples.w_hi)
    space_b = _Space(np.flatnonzero(mark_b), samples.lo.shape[0], H * W, samples.w_lo)
    hi_tube_groups: list[tuple[_Set, _Group]] = []
    for st, g in tube_groups:
        pix = raw[id(g)]
        g.cidx = space_b.cmap[pix]
        if space_a.n:
            sel = np.flatnonzero(np.any(mark_a[pix], axis=1))
            if sel.size:
                ga = _Group(g.prim[sel], g.u0[sel], g.v0[sel], g.wu, g.wv, g.quad[sel], g.aff[sel])
                ga.cidx = space_a.cmap[pix[sel]]
                hi_tube_groups.append((st, ga))
    for _, g in marker_groups + label_groups:
        g.cidx = space_a.cmap[raw[id(g)]]
    return _Plan(sets, marker_groups, hi_tube_groups, tube_groups, label_groups, space_a, space_b)


def _trace(plan: _Plan, samples: _Samples, moving: bool) -> _LabelSink:
    """Add every window's chords to its space; the label mask's marker chords to the sink."""
    labels = _LabelSink(plan.space_a.n)
    for space, sub_now, items in (
        (plan.space_a, samples.hi, plan.marker_groups + plan.hi_tube_groups),
        (plan.space_b, samples.lo, plan.tube_groups),
    ):
        for st, g in items:
            for rows, L in _chords_batches(st, g, sub_now):
                space.add(st.material, g, rows, L)
                if st.labels is not None and not moving:
                    labels.add(st, g, rows, L, space.n_sub)
    for st, g in plan.label_groups:
        for rows, L in _chords_batches(st, g, samples.sub_mid):
            labels.add(st, g, rows, L, samples.sub_mid.shape[0])
    return labels


def _transmit(
    plan: _Plan,
    params: XrayParams,
    trans: list[np.ndarray | None],
    p_rel: np.ndarray,
) -> dict[str, np.ndarray]:
    """Write the object pixels of ``p_rel`` (in place); returns the flat path lengths.

    In each object pixel ``p_rel = Σ_E w_E B_E <exp(−Σ_m μ_m(E) L_m)>`` over its rays;
    the path lengths are per material ``(H · W,)`` float32 pixel means, mm.
    """
    energies = params.spectrum.energies_kev
    weights = params.spectrum.weights.astype(np.float32)
    path_flat = {st.material: np.zeros(p_rel.size, np.float32) for st in plan.sets}
    p_flat = p_rel.reshape(-1)
    for space in (plan.space_a, plan.space_b):
        lengths = space.lengths()
        if not lengths:
            continue
        for mat, Lm in lengths.items():
            path_flat[mat][space.pixels] = space.pixel_mean(Lm)
        mus = {mat: mu_per_mm(mat, energies) for mat in lengths}
        obj = np.zeros(space.n, np.float32)
        for i, tr in enumerate(trans):
            expo = np.zeros((space.n, space.n_sub), np.float32)
            for mat, Lm in lengths.items():
                expo += np.float32(mus[mat][i]) * Lm
            t_obj = space.pixel_mean(np.exp(-expo, out=expo))
            bg = np.float32(1.0) if tr is None else tr.reshape(-1)[space.pixels]
            obj += weights[i] * bg * t_obj
        p_flat[space.pixels] = obj
    return path_flat


def _render_objects(
    carm: CArm,
    boxes: Sequence[Boxes],
    tubes: Sequence[Tubes],
    params: XrayParams,
    shifts: np.ndarray | None,
    trans: list[np.ndarray | None],
    p_rel: np.ndarray,
    watch: Stopwatch,
    balls: Sequence[Balls] = (),
) -> _Objects:
    """Trace the boxes, balls and tubes and write the object pixels of ``p_rel`` (in place).

    Args:
        carm: the C-arm (image size, intrinsics).
        boxes: box sets, X-ray source frame, mm.
        tubes: tube sets, X-ray source frame, mm.
        params: the acquisition parameters (supersampling, spectrum, motion sampling).
        shifts: ``(S, 2)`` sub-exposure shifts, px, or None (no motion).
        trans: per energy, the background's ``(H, W)`` transmission or None (1).
        p_rel: ``(H, W)`` float32 relative primary transmission of the background, whose
            object pixels are overwritten.
        watch: books the stages ``windows``, ``chords`` and ``transmission``.
        balls: ball sets, X-ray source frame, mm.

    Returns:
        The path lengths per material, the label mask and the marker chords.
    """
    H, W = carm.height, carm.width
    samples = _ray_samples(params, shifts)
    plan = _plan(carm, boxes, tubes, samples, balls)
    watch.lap("windows")
    labels = _trace(plan, samples, shifts is not None)
    watch.lap("chords")
    path_flat = _transmit(plan, params, trans, p_rel)
    label_mask, marker = labels.images(plan.space_a.pixels, H, W)
    watch.lap("transmission")
    return _Objects({m: pm.reshape(H, W) for m, pm in path_flat.items()}, label_mask, marker)
