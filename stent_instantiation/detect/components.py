"""Marker centres from a marker mask: connected components, counted, split, weighted.

Step 4 of both detectors (:func:`extract_markers`): the 8-connected components of the
mask; the markers in each are counted (from the network's density head, or from the
background-subtracted intensity integral and the area relative to the frame's median
component: overlapping markers add their attenuation; and from the separate maxima of the
smoothed weights, :func:`weight_peaks`; the larger count wins) and a component holding
several is split by a weighted k-means. Each marker's centre is the centroid weighted by
its background-subtracted intensity times its probability (:func:`component_weights`),
its score the mean probability, its area the pixel count. Pixels: ``(u, v)`` = (column,
row), ``(0, 0)`` the centre of the top-left pixel; lengths in the options are pixels at
the default pixel size (:meth:`ExtractOptions.scaled` for others).

Cost (issue #17): one full-frame labelling pass (``cv2.connectedComponents``; OpenCV's
statistics are left out, they cost ten times the labelling), then work on the mask's few
hundred pixels: areas, centres and scores by ``np.bincount``, the density rule's grown
region from a 16-bit label image, and the k-means splits of all merged components at
once (:func:`_batched_kmeans`, hand-written for that batching; scikit-learn's k-means
takes one point set per call). No full-frame numpy pass is left apart from the OpenCV
filters of the density and peak rules.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np


def component_weights(
    image: np.ndarray, background: np.ndarray, probability: np.ndarray | None
) -> np.ndarray:
    """Centroid weights ``(H, W)`` float32: ``max(image - background, 0) * probability``.

    The background-subtracted intensity carries the partial-volume information (edge
    pixels half covered by a marker weigh half), the probability suppresses neighbouring
    structure that is not marker. ``probability`` None: the contrast alone.
    """
    w = image - background
    np.maximum(w, 0.0, out=w)
    if probability is not None:
        w *= probability
    return w


@dataclass(frozen=True)
class ExtractOptions:
    """Parameters of :func:`extract_markers` (lengths in px at the default pixel size).

    Attributes:
        min_area_px: components smaller than this are dropped.
        split: split components that hold several markers.
        max_markers_per_component: at most this many markers in one component.
        split_ratio: without a density map, a component is taken to hold ``k >= 2``
            markers when ``sqrt(integral_ratio * area_ratio) >= k - 1 + (split_ratio - 1)``,
            the ratios being to the frame's median component (most components are
            single markers; overlapping markers add their attenuation, so the
            background-subtracted integral counts them).
        min_components_for_ratio: the ratio rule needs at least this many components.
        kmeans_iterations: Lloyd iterations of the weighted k-means split.
        density_margin_px: with a density map, a component's count is the density summed
            over the component grown by this many pixels.
        density_round: the count is ``floor(sum + density_round)``.
        max_split_area_px: larger components (not marker-like) are never split.
        peak_split: also count the separate maxima of the smoothed centroid weights in a
            component (:func:`weight_peaks`); a component's count is the larger of the
            two rules. Two markers 1.5-3 mm apart in projection merge into one component
            whose integral can still look like one marker's, but they keep two maxima.
        peak_sigma_px: Gaussian smoothing of the weights before the maxima are taken.
        peak_min_distance_px: maxima closer than this to a stronger one are dropped.
        peak_min_relative: maxima weaker than this fraction of the component's strongest
            are dropped.
        peak_min_dip: two maxima count as two markers only when the smoothed weights dip
            between them (along the straight line) below ``1 - peak_min_dip`` of the
            weaker one; a flat-topped or noisy single marker has no such dip.
    """

    min_area_px: int = 3
    split: bool = True
    max_markers_per_component: int = 4
    split_ratio: float = 1.55
    min_components_for_ratio: int = 5
    kmeans_iterations: int = 10
    density_margin_px: int = 2
    density_round: float = 0.5
    max_split_area_px: int = 400
    peak_split: bool = True
    peak_sigma_px: float = 1.0
    peak_min_distance_px: float = 2.0
    peak_min_relative: float = 0.3
    peak_min_dip: float = 0.1

    def scaled(self, factor: float) -> ExtractOptions:
        """Options for a pixel ``factor`` times smaller.

        Areas scale with ``factor**2``, lengths with ``factor``; ``factor == 1`` returns
        the options themselves.
        """
        if factor == 1.0:
            return self
        return replace(
            self,
            min_area_px=max(1, round(self.min_area_px * factor**2)),
            max_split_area_px=max(1, round(self.max_split_area_px * factor**2)),
            peak_sigma_px=self.peak_sigma_px * factor,
            peak_min_distance_px=self.peak_min_distance_px * factor,
        )


# ---------------------------------------------------------------------- splitting


def _dips(image: np.ndarray, a: np.ndarray, b: np.ndarray, level: float) -> bool:
    """Whether ``image`` falls below ``level`` somewhere on the segment from ``a`` to ``b``.

    ``a``, ``b``: ``(row, column)``; sampled every half pixel, nearest pixel, the ends
    excluded.
    """
    n = max(3, math.ceil(2.0 * math.hypot(*(b - a))) + 1)
    t = np.linspace(0.0, 1.0, n)[1:-1, None]
    rc = np.rint(a + t * (b - a)).astype(np.int64)
    return bool((image[rc[:, 0], rc[:, 1]] < level).any())


def _separate_maxima(
    pts: np.ndarray, val: np.ndarray, smoothed: np.ndarray, opts: ExtractOptions
) -> list[int]:
    """Indices of the maxima kept in one component (non-maximum suppression).

    ``pts (k, 2)`` (row, column) and ``val (k,)`` the component's local maxima, strongest
    first; ``smoothed`` the smoothed weights the dips are tested on. The first is kept; a
    later one when it reaches ``peak_min_relative`` of the first, lies at least
    ``peak_min_distance_px`` from every kept one and the weights dip between it and each.
    """
    min_d2 = opts.peak_min_distance_px**2
    kept = [0]
    for j in range(1, len(pts)):
        if val[j] < opts.peak_min_relative * val[0]:
            break
        d2 = ((pts[kept] - pts[j]) ** 2).sum(1)
        if (d2 >= min_d2).all() and all(
            _dips(smoothed, pts[i], pts[j], (1.0 - opts.peak_min_dip) * val[j]) for i in kept
        ):
            kept.append(j)
    return kept


def weight_peaks(
    labels: np.ndarray,
    weights: np.ndarray,
    opts: ExtractOptions,
    pixels: np.ndarray | None = None,
) -> dict[int, np.ndarray]:
    """Separate maxima of the smoothed centroid weights in each component.

    The weights are smoothed by a Gaussian of ``opts.peak_sigma_px``; a pixel is a maximum
    when it is the largest of its 3 x 3 neighbourhood inside a component. Per component
    (strongest first) a maximum is kept when it reaches ``opts.peak_min_relative`` of the
    component's strongest and lies at least ``opts.peak_min_distance_px`` from every kept
    one (non-maximum suppression) and the weights dip by ``opts.peak_min_dip`` between it
    and each of them.

    Args:
        labels: ``(H, W)`` int component labels (0 background).
        weights: ``(H, W)`` float32 centroid weights.
        opts: the peak options.
        pixels: the flat indices of the labelled pixels, when the caller has them.

    Returns:
        ``{label: (k, 2) float64 (row, column) of the kept maxima}``, only for the
        components with ``k >= 2``.
    """
    ws = weights
    if opts.peak_sigma_px > 0:
        ws = cv2.GaussianBlur(weights, (0, 0), opts.peak_sigma_px)
    dil = cv2.dilate(ws, np.ones((3, 3), np.uint8))
    # Only the component pixels are tested (a full-image comparison costs ~1 ms).
    idx = np.flatnonzero(labels) if pixels is None else pixels
    wv = ws.ravel()[idx]
    idx = idx[(wv >= dil.ravel()[idx]) & (wv > 0)]
    rows, cols = np.divmod(idx, labels.shape[1])
    lab = labels.ravel()[idx]
    if len(lab) < 2:
        return {}
    per = np.bincount(lab)
    multi = np.flatnonzero(per >= 2)
    out: dict[int, np.ndarray] = {}
    for c in multi:
        sel = np.flatnonzero(lab == c)
        val = ws[rows[sel], cols[sel]]
        order = np.argsort(-val, kind="stable")
        pts = np.column_stack([rows[sel], cols[sel]]).astype(np.float64)[order]
        kept = _separate_maxima(pts, val[order], ws, opts)
        if len(kept) >= 2:
            out[int(c)] = pts[kept]
    return out


# ---------------------------------------------------------------------- counting


def _grown_sums(
    labels: np.ndarray,
    idx: np.ndarray,
    lab: np.ndarray,
    m: int,
    values: np.ndarray,
    margin: int,
) -> np.ndarray:
    """``(m + 1,)`` float64 sums of ``values (H, W)`` over each component grown by ``margin``.

    The density's Gaussian tails reach past the mask, so a component's count is taken over
    the component grown by ``margin`` px (a ``(2 margin + 1)`` square dilation of the
    labels); a ring pixel goes to the highest neighbouring label, a labelled pixel keeps
    its own. ``idx``, ``lab``: the flat indices of the labelled pixels and their labels.
    The sums run over the grown pixels in row-major order, as a full-frame
    ``np.bincount`` would. The dilation is OpenCV's on a 16-bit label image (exact; a
    float32 one beyond 65535 labels).
    """
    shape = labels.shape
    size = 2 * margin + 1
    kernel = np.ones((size, size), np.uint8)
    if m < 2**16:
        small = np.zeros(shape, dtype=np.uint16)
        small.ravel()[idx] = lab
        grown = cv2.dilate(small, kernel)
    else:
        grown = cv2.dilate(labels.astype(np.float32), kernel)
    sel = np.flatnonzero(grown > 0)  # numpy's nonzero is fastest on bool
    own = labels.ravel()[sel]
    region = np.where(own > 0, own, grown.ravel()[sel].astype(np.int32))
    return np.bincount(region, weights=values.ravel()[sel].astype(np.float64), minlength=m + 1)


def _marker_counts(
    labels: np.ndarray,
    idx: np.ndarray,
    lab: np.ndarray,
    m: int,
    area: np.ndarray,
    weights: np.ndarray,
    density: np.ndarray | None,
    opts: ExtractOptions,
) -> np.ndarray:
    """``(m,)`` markers held by each component, by the density or the ratio rule.

    ``area (m,)``: each component's pixels; ``idx``, ``lab``: the flat indices of the
    labelled pixels and their labels. The density rule when ``density`` is given, else
    the integral and area ratios (:class:`ExtractOptions`); the peak rule is applied by
    the caller.
    """
    counts = np.ones(m, dtype=np.int64)
    if not opts.split:
        return counts
    kmax = opts.max_markers_per_component
    splittable = area <= opts.max_split_area_px
    if density is not None:
        total = _grown_sums(labels, idx, lab, m, density, opts.density_margin_px)
        k = np.clip(np.floor(total[1:] + opts.density_round), 1, kmax).astype(np.int64)
        return np.where(splittable, k, 1)
    if m < opts.min_components_for_ratio:
        return counts
    integral = np.bincount(lab, weights=weights.ravel()[idx].astype(np.float64), minlength=m + 1)[
        1:
    ]
    ref_a, ref_i = np.median(area), np.median(integral)
    if not (ref_a > 0 and ref_i > 0):
        return counts
    ratio = np.sqrt(np.maximum(integral / ref_i, 0.0) * (area / ref_a))
    k = np.floor(ratio - (opts.split_ratio - 1.0)) + 1
    return np.where(splittable, np.clip(k, 1, kmax), 1).astype(np.int64)


def _peak_counts(
    labels: np.ndarray,
    weights: np.ndarray,
    idx: np.ndarray,
    area: np.ndarray,
    counts: np.ndarray,
    opts: ExtractOptions,
) -> dict[int, np.ndarray]:
    """The peak rule: raises ``counts (m,)`` in place to the separate maxima per component.

    Returns the maxima (``{label: (k, 2) (row, column)}``, at most
    ``max_markers_per_component`` each) of the splittable components that have several,
    the k-means starting points of :func:`_split_merged`; ``{}`` when the rule is off.
    """
    if not (opts.split and opts.peak_split):
        return {}
    peaks = {
        c: p[: opts.max_markers_per_component]
        for c, p in weight_peaks(labels, weights, opts, idx).items()
        if area[c - 1] <= opts.max_split_area_px
    }
    for c, p in peaks.items():
        counts[c - 1] = max(counts[c - 1], len(p))
    return peaks


@functools.cache
def _axis_offsets(k: int) -> np.ndarray:
    """``(k,)`` starting positions along the principal axis, in spreads (-1 to 1)."""
    out = np.linspace(-1.0, 1.0, k) if k > 1 else np.zeros(1)
    out.setflags(write=False)
    return out


def _batched_kmeans(
    rc: np.ndarray,
    wt: np.ndarray,
    group: np.ndarray,
    ks: np.ndarray,
    iterations: int,
    inits: list[np.ndarray | None],
) -> np.ndarray:
    """Weighted k-means of several components at once: each point's cluster ``(n,)``.

    ``rc (n, 2)``, ``wt (n,)``: the points (row, column) of all components and their
    weights, ``group (n,)`` each point's component ``0..G-1``, ``ks (G,)`` the clusters
    per component, ``inits`` the starting centres ``(k, 2)`` per component (None, or
    another count: centroid ± spread along the weighted principal axis). Then Lloyd
    iterations with weighted means (at most ``iterations``), a component's result being
    where its owners stop changing; an emptied cluster keeps its centre. The sums of all
    components are one ``np.bincount`` per coordinate instead of a Python loop per
    component and cluster.
    """
    n_groups = len(ks)
    kmax = int(ks.max())
    w = np.maximum(wt, 1e-12)
    centres = np.full((n_groups, kmax, 2), np.inf)
    need = [g for g in range(n_groups) if inits[g] is None or len(inits[g]) != ks[g]]
    if need:
        wsum = np.bincount(group, weights=w, minlength=n_groups)
        mean = (
            np.stack(
                [np.bincount(group, weights=w * rc[:, i], minlength=n_groups) for i in (0, 1)], 1
            )
            / wsum[:, None]
        )
        d = rc - mean[group]
        cov = np.empty((n_groups, 2, 2))
        for i, j in ((0, 0), (0, 1), (1, 1)):
            cov[:, i, j] = cov[:, j, i] = (
                np.bincount(group, weights=w * d[:, i] * d[:, j], minlength=n_groups) / wsum
            )
        evals, evecs = np.linalg.eigh(cov[need])
        axes = evecs[:, :, -1] * np.sqrt(np.maximum(evals[:, -1], 1e-6))[:, None]
        for g, axis in zip(need, axes, strict=True):
            k = int(ks[g])
            centres[g, :k] = mean[g] + _axis_offsets(k)[:, None] * axis[None, :]
    for g in range(n_groups):
        if g not in need:
            centres[g, : ks[g]] = inits[g]
    # A component whose owners did not change would get the same centres again: running
    # every component until all have settled gives each one's own stopping result.
    owner = np.zeros(len(rc), dtype=np.int64)
    wr, wc = w * rc[:, 0], w * rc[:, 1]
    slots = n_groups * kmax
    flat = centres.reshape(-1, 2)  # a view
    for iteration in range(iterations):
        d2 = ((rc[:, None, :] - centres[group]) ** 2).sum(-1)
        new = np.argmin(d2, axis=1)
        if iteration > 0 and np.array_equal(new, owner):
            break
        owner = new
        key = group * kmax + owner
        sw = np.bincount(key, weights=w, minlength=slots)
        upd = sw > 0
        flat[upd, 0] = np.bincount(key, weights=wr, minlength=slots)[upd] / sw[upd]
        flat[upd, 1] = np.bincount(key, weights=wc, minlength=slots)[upd] / sw[upd]
    return owner


def _split_merged(
    flat: np.ndarray,
    idx: np.ndarray,
    lab: np.ndarray,
    counts: np.ndarray,
    peaks: dict[int, np.ndarray],
    weights: np.ndarray,
    width: int,
    opts: ExtractOptions,
    origin: tuple[int, int] = (0, 0),
) -> int:
    """Split each component holding several markers by a weighted k-means; the new label count.

    ``flat``: the ``(H * W,)`` labels, relabelled in place (the first part of component
    ``c`` keeps ``c``, the others get labels after the last one, in component order);
    ``idx``, ``lab``: the flat indices of the labelled pixels and their labels before the
    split; ``counts (m,)``: markers per component; ``peaks``: k-means starting points per
    label; ``width``: the image width (px). A component with fewer pixels than markers is
    left whole. All components are split together (:func:`_batched_kmeans`), in the
    coordinates of the frame: ``origin`` ``(row, column)`` is where these arrays sit in it.
    """
    m = len(counts)
    area = np.bincount(lab, minlength=m + 1)[1:]
    split = np.flatnonzero((counts > 1) & (area >= counts))  # components, 0-based
    if len(split) == 0:
        return m
    slot = np.full(m + 1, -1, dtype=np.int64)
    slot[split + 1] = np.arange(len(split))
    group = slot[lab]
    member = group >= 0
    sel, group = idx[member], group[member]
    ks = counts[split]
    rc = np.column_stack([sel // width + origin[0], sel % width + origin[1]]).astype(np.float64)
    shift = np.asarray(origin, dtype=np.float64)
    inits = [None if (p := peaks.get(int(c) + 1)) is None else p + shift for c in split]
    wt = weights.ravel()[sel].astype(np.float64)
    owner = _batched_kmeans(rc, wt, group, ks, opts.kmeans_iterations, inits)
    # the new labels of component split[g]'s parts 1..k-1 start at base[g]
    base = m + 1 + np.concatenate([[0], np.cumsum(ks - 1)[:-1]])
    comp = split[group] + 1
    flat[sel] = np.where(owner == 0, comp, base[group] + owner - 1).astype(np.int32)
    return int(m + (ks - 1).sum())


# ---------------------------------------------------------------------- centres


def _label_components(
    mask: np.ndarray, min_area_px: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The 8-connected components of ``mask`` of at least ``min_area_px`` pixels.

    One ``cv2.connectedComponents`` pass over the frame (labels only: OpenCV's statistics
    pass visits every background pixel and costs ten times the labelling); the areas come
    from a ``np.bincount`` over the mask's pixels, and only those pixels are relabelled.

    Returns ``labels (H, W)`` int32 (0 background, ``1..m`` the kept components in
    OpenCV's order), their areas ``(m,)`` float64 (px), and the flat indices ``idx (n,)``
    (row-major order) of the kept components' pixels with their labels ``lab (n,)``.
    """
    mask = np.ascontiguousarray(mask, dtype=bool)
    n, labels = cv2.connectedComponents(mask.view(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    flat = labels.ravel()  # a view
    idx = np.flatnonzero(mask)  # numpy's nonzero is fastest on bool
    raw = flat[idx]
    areas = np.bincount(raw, minlength=n)
    keep = areas >= min_area_px
    keep[0] = False
    remap = np.zeros(n, dtype=np.int32)
    m = int(keep.sum())
    remap[keep] = np.arange(1, m + 1, dtype=np.int32)
    lab = remap[raw]
    flat[idx] = lab  # dropped components become background
    kept = lab > 0
    return labels, areas[keep].astype(np.float64), idx[kept], lab[kept]


def _centres(
    idx: np.ndarray,
    lab: np.ndarray,
    m: int,
    width: int,
    weights: np.ndarray,
    probability: np.ndarray | None,
    origin: tuple[int, int] = (0, 0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted centres ``(N, 2)``, scores ``(N,)`` and areas ``(N,)`` of labels ``1..m``.

    ``idx``, ``lab``: the flat indices of the labelled pixels and their labels; ``width``:
    the image width (px); ``origin``: ``(row, column)`` of these arrays in the frame, whose
    pixels the centres are in. A marker whose weights sum to 0 gets its unweighted
    centroid; labels left without pixels are dropped.
    """
    wt = weights.ravel()[idx].astype(np.float64)
    u = (idx % width + origin[1]).astype(np.float64)
    v = (idx // width + origin[0]).astype(np.float64)
    count = np.bincount(lab, minlength=m + 1)[1:]
    wsum = np.bincount(lab, weights=wt, minlength=m + 1)[1:]
    su = np.bincount(lab, weights=wt * u, minlength=m + 1)[1:]
    sv = np.bincount(lab, weights=wt * v, minlength=m + 1)[1:]
    mu = np.bincount(lab, weights=u, minlength=m + 1)[1:] / np.maximum(count, 1)
    mv = np.bincount(lab, weights=v, minlength=m + 1)[1:] / np.maximum(count, 1)
    ok = wsum > 0
    cu = np.where(ok, su / np.where(ok, wsum, 1.0), mu)
    cv_ = np.where(ok, sv / np.where(ok, wsum, 1.0), mv)
    if probability is not None:
        pr = probability.ravel()[idx].astype(np.float64)
        score = np.bincount(lab, weights=pr, minlength=m + 1)[1:] / np.maximum(count, 1)
    else:
        score = np.ones(m)
    present = count > 0
    return np.column_stack([cu, cv_])[present], score[present], count[present].astype(np.int64)


def extract_markers(
    mask: np.ndarray,
    weights: np.ndarray,
    probability: np.ndarray | None = None,
    density: np.ndarray | None = None,
    options: ExtractOptions | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Marker centres from a binary mask and centroid weights, splitting merged markers.

    Args:
        mask: ``(H, W)`` bool marker mask.
        weights: ``(H, W)`` float32 non-negative centroid weights (e.g.
            :func:`component_weights`); a component whose weights sum to 0 falls back
            to its unweighted centroid.
        probability: ``(H, W)`` marker probability for the scores (None: score 1).
        density: ``(H, W)`` marker density (markers per pixel; sums to the number of
            markers over a component), from the network's second head; None: count by
            the integral and area ratios (:class:`ExtractOptions`).
        options: :class:`ExtractOptions`.

    Returns:
        ``uv (N, 2)`` float64 centres (px), ``score (N,)`` float64 (mean probability over
        the marker's pixels), ``area (N,)`` int64 (px), ``labels (H, W)`` int32 (0
        background, ``k + 1`` for marker ``k``; split components are relabelled).
    """
    return extract_marker_pixels(mask, weights, probability, density, options)[:4]


def extract_marker_pixels(
    mask: np.ndarray,
    weights: np.ndarray,
    probability: np.ndarray | None = None,
    density: np.ndarray | None = None,
    options: ExtractOptions | None = None,
    origin: tuple[int, int] = (0, 0),
    counts_hook: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`extract_markers` and ``pixels (n,)`` int64: the labelled pixels' flat indices.

    ``pixels`` is ``np.flatnonzero(labels)`` (row-major), known here without a pass over
    the label image. Only one labelling pass is made; everything after it works on the
    mask's pixels (a few hundred), apart from the OpenCV filters of the density and peak
    rules.

    ``origin``: ``(row, column)`` of the arrays in a larger frame when they are a crop of
    it (:func:`seed_box`): the centres (and the k-means splits) are then in the frame's
    pixels, computed as on the whole frame; ``labels`` and ``pixels`` stay the crop's.

    ``counts_hook(uv, counts)``: decides how many markers each component holds instead of
    the rules, from the components' (unsplit) weighted centres ``uv (m, 2)`` (frame
    pixels) and the rules' ``counts (m,)``; returns ``(m,)`` ints >= 1 (the shape
    classifier's ``pair`` class, :mod:`~stent_instantiation.detect.shape_classifier`:
    the rules take a large single marker, a ring, for two).
    """
    opts = options or ExtractOptions()
    width = mask.shape[1]
    labels, area, idx, lab = _label_components(mask, opts.min_area_px)
    m = len(area)
    if m == 0:
        empty = np.zeros((0,), dtype=np.float64)
        return np.zeros((0, 2)), empty, np.zeros((0,), dtype=np.int64), labels, idx
    flat = labels.ravel()  # a view: relabelling ``flat`` relabels ``labels``
    counts = _marker_counts(labels, idx, lab, m, area, weights, density, opts)
    peaks = _peak_counts(labels, weights, idx, area, counts, opts)
    if counts_hook is not None:
        uv0 = _centres(idx, lab, m, width, weights, probability, origin)[0]
        new = np.asarray(counts_hook(uv0, counts.copy()), dtype=np.int64).reshape(-1)
        if new.shape != (m,) or (new < 1).any():
            raise ValueError(f"counts_hook must return {m} counts >= 1, got {new!r}")
        # As for the rules: a component too large to be markers is never split.
        counts = np.where(area <= opts.max_split_area_px, new, 1)
        counts = np.minimum(counts, opts.max_markers_per_component)
        peaks = {c: p for c, p in peaks.items() if counts[c - 1] == len(p)}
    if (counts > 1).any():
        m = _split_merged(flat, idx, lab, counts, peaks, weights, width, opts, origin)
        lab = flat[idx]
    uv, score, count = _centres(idx, lab, m, width, weights, probability, origin)
    return uv, score, count, labels, idx


def box_margin(opts: ExtractOptions) -> int:
    """Pixels around the mask that :func:`extract_markers` reads with ``opts`` (px).

    The density rule's growth, the peak rule's Gaussian (radius ``4 sigma``, OpenCV's
    kernel for float images) and its 3 x 3 maxima, and 16 px more so that OpenCV's
    vectorised filters treat every pixel read as in the whole frame (their scalar tails
    and the crop's reflected border stay outside).
    """
    gauss = math.ceil(4.0 * opts.peak_sigma_px) if opts.peak_split else 0
    return int(max(opts.density_margin_px, gauss + 1) + 16)


def seed_box(mask: np.ndarray, margin: int) -> tuple[slice, slice]:
    """``(rows, columns)`` slices of ``mask (H, W)``'s pixels' bounding box grown by ``margin``.

    Clipped to the frame, the start rounded down to an even row and column, so that
    OpenCV's labelling (2 x 2 blocks) numbers the components of the crop in the frame's
    order. The whole frame for an empty mask.
    """
    h, w = mask.shape
    x, y, bw, bh = cv2.boundingRect(np.ascontiguousarray(mask, dtype=bool).view(np.uint8))
    if bw == 0 or bh == 0:
        return slice(0, h), slice(0, w)
    y0, x0 = max(0, y - margin) & ~1, max(0, x - margin) & ~1
    return slice(y0, min(h, y + bh + margin)), slice(x0, min(w, x + bw + margin))
