"""Detection-like marker centres from a scene's ground truth (no image), and their scoring.

Used by the evaluation protocol, the classification benchmark and the tests, so that all
three build the same cases and judge a classification the same way. A case is made by
projecting the 3D markers into a view, adding Gaussian centre noise, dropping one marker
of some segments (hidden or lost), adding projected distractor markers, merging
detections closer than ``merge_px`` into their mean (as two overlapping blobs in an image
give one centre), and shuffling. Every detection also has its true marker shape
(``shape_index``, the shape class of
:data:`~stent_instantiation.geometry.marker_shapes.MARKER_SHAPES`), the evidence a shapes
network gives (:mod:`stent_instantiation.sim.shape_evidence`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from stent_instantiation.geometry.carm import CArm, project_points

#: Detections closer than this (px) merge into one by default.
DEFAULT_MERGE_PX = 2.0


@dataclass(frozen=True)
class SyntheticDetections:
    """Detections with their ground truth.

    Attributes:
        uv: ``(N, 2)`` detected centres (pixels), shuffled.
        gt: ``(n, m)`` detection index of each (segment, type), -1 when dropped.
        merged: ``(N,)`` True where a detection explains two or more markers.
        labels: ``(N, 2)`` (segment, type) of the first marker each detection explains,
            (-1, -1) for distractors.
        shape_index: ``(N,)`` int64 true shape class of each detection: that of the
            marker type it explains (a merged detection: the lowest type's), the
            distractor shape for distractors (default -1: not a stent marker), -1 for
            false positives. Empty when not given.
    """

    uv: np.ndarray
    gt: np.ndarray
    merged: np.ndarray
    labels: np.ndarray
    shape_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


def synthetic_detections(
    markers_iso: np.ndarray,
    view: CArm,
    rng: np.random.Generator,
    noise_px: float,
    distractors_iso: np.ndarray | None = None,
    drop_segments: Sequence[int] = (),
    merge_px: float = DEFAULT_MERGE_PX,
    drop_share: float | None = None,
    marker_shapes: Sequence[int] | None = None,
    distractor_shape: int = -1,
) -> SyntheticDetections:
    """Detections of markers ``(n, m, 3)`` (isocenter frame, mm) in ``view``.

    Args:
        markers_iso: ground-truth marker centres.
        view: the C-arm view.
        rng: random generator (noise, dropped markers, order).
        noise_px: centre noise standard deviation (px).
        distractors_iso: ``(k, 3)`` distractor centres, or None.
        drop_segments: segments that lose one (random) marker.
        merge_px: merge detections closer than this (px); 0 for none.
        drop_share: instead of ``drop_segments``, each segment loses one marker with this
            probability.
        marker_shapes: ``(m,)`` shape class of each marker type
            (``Design.marker_shape_ids``); None: every type a ``bar`` (class 0, a plain
            design).
        distractor_shape: the shape class given to distractor detections (-1: not a
            stent marker; the simulator draws them as ``dot``s, ``sim.scene``).

    ``shape_index`` takes no random numbers: the detections are the same with and without
    shapes.
    """
    R_ci, t_ci = view.camera_from_isocenter()
    n, m, _ = markers_iso.shape
    uv = project_points(markers_iso.reshape(-1, 3) @ R_ci.T + t_ci, view)
    uv = uv + rng.normal(0.0, noise_px, uv.shape) if noise_px > 0 else uv
    owner: list[list[tuple[int, int]]] = [[(i, k)] for i in range(n) for k in range(m)]
    keep = np.ones(n * m, bool)
    if drop_share is not None:
        for i in range(n):
            if rng.random() < drop_share:
                keep[i * m + int(rng.integers(m))] = False
    for i in drop_segments:
        keep[i * m + int(rng.integers(m))] = False
    uv = uv[keep]
    owner = [o for o, k in zip(owner, keep, strict=True) if k]
    if distractors_iso is not None and len(distractors_iso):
        ud = project_points(distractors_iso @ R_ci.T + t_ci, view)
        uv = np.vstack([uv, ud + rng.normal(0.0, noise_px, ud.shape) if noise_px > 0 else ud])
        owner += [[] for _ in range(len(ud))]
    while merge_px > 0 and len(uv) > 1:
        d = np.linalg.norm(uv[:, None] - uv[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        a, b = np.unravel_index(np.argmin(d), d.shape)
        if d[a, b] >= merge_px:
            break
        uv[a] = 0.5 * (uv[a] + uv[b])
        owner[a] = owner[a] + owner[b]
        uv = np.delete(uv, b, axis=0)
        del owner[b]
    perm = rng.permutation(len(uv))
    uv = uv[perm]
    owner = [owner[p] for p in perm]
    gt = np.full((n, m), -1, dtype=np.int64)
    for det, markers in enumerate(owner):
        for i, k in markers:
            gt[i, k] = det
    labels = np.array([o[0] if o else (-1, -1) for o in owner], dtype=np.int64).reshape(-1, 2)
    merged = np.array([len(o) > 1 for o in owner], dtype=bool)
    shapes = _type_shapes(marker_shapes, m)
    shape_index = np.array(
        [shapes[min(k for _, k in o)] if o else distractor_shape for o in owner], dtype=np.int64
    )
    return SyntheticDetections(uv, gt, merged, labels, shape_index)


def _type_shapes(marker_shapes: Sequence[int] | None, m: int) -> np.ndarray:
    """``(m,)`` shape class of each marker type (None: all ``bar``, class 0)."""
    if marker_shapes is None:
        return np.zeros(m, dtype=np.int64)
    shapes = np.asarray(marker_shapes, dtype=np.int64).reshape(-1)
    if len(shapes) != m:
        raise ValueError(
            f"marker_shapes must have one shape per marker type ({m}), got {len(shapes)}"
        )
    return shapes


def segments_correct(
    segment_detections: Sequence[np.ndarray], failed: Sequence[bool], truth: SyntheticDetections
) -> np.ndarray:
    """``(n,)`` bool: each segment got exactly its ground-truth detections.

    Args:
        segment_detections: per segment, the ``(m,)`` detection index chosen for each
            marker type (-1 missing).
        failed: per segment, whether it failed (a failed segment is never right).
        truth: the case.

    A type whose detection was merged with another marker's may be left missing (the
    segment then uses 4 markers) and still count as right.
    """
    out = []
    for i, (chosen, bad) in enumerate(zip(segment_detections, failed, strict=True)):
        g = truth.gt[i]
        ok = not bad
        for k in range(len(g)):
            p = chosen[k]
            if p != g[k] and not (p == -1 and g[k] >= 0 and truth.merged[g[k]]):
                ok = False
        out.append(ok)
    return np.array(out, dtype=bool)


def match_detections(
    uv: np.ndarray,
    markers_uv: np.ndarray,
    gate_px: float,
    marker_shapes: Sequence[int] | None = None,
) -> SyntheticDetections:
    """The ground truth of real detector output, as :class:`SyntheticDetections`.

    Each marker ``(segment, type)`` is explained by the nearest detection within
    ``gate_px`` of its projected centre (none: dropped, -1); a detection that explains two
    or more markers counts as merged; a detection that explains none is a distractor or a
    false positive (label ``(-1, -1)``). :func:`segments_correct` then judges a
    classification of detector output by the same rule as synthetic cases.

    Args:
        uv: ``(N, 2)`` detected centres (pixels).
        markers_uv: ``(n, m, 2)`` projected ground-truth marker centres (pixels).
        gate_px: largest centre distance (pixels) at which a detection explains a marker.
        marker_shapes: ``(m,)`` shape class of each type (None: all ``bar``); a
            detection's ``shape_index`` is that of the lowest type it explains, -1 for one
            that explains none.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    markers_uv = np.asarray(markers_uv, dtype=np.float64)
    if markers_uv.ndim != 3 or markers_uv.shape[2] != 2:
        raise ValueError(f"markers_uv must have shape (n, m, 2), got {markers_uv.shape}")
    if not gate_px > 0:
        raise ValueError(f"gate_px must be > 0, got {gate_px}")
    n, m, _ = markers_uv.shape
    gt = np.full((n, m), -1, dtype=np.int64)
    owners = np.zeros(len(uv), dtype=np.int64)
    labels = np.full((len(uv), 2), -1, dtype=np.int64)
    shapes = _type_shapes(marker_shapes, m)
    shape_index = np.full(len(uv), -1, dtype=np.int64)
    lowest = np.full(len(uv), m, dtype=np.int64)
    if len(uv):
        d = np.linalg.norm(markers_uv.reshape(-1, 1, 2) - uv[None], axis=-1)  # (n*m, N)
        nearest = np.argmin(d, axis=1)
        hit = d[np.arange(n * m), nearest] <= gate_px
        gt.reshape(-1)[hit] = nearest[hit]
        for flat in np.flatnonzero(hit):
            det = nearest[flat]
            if owners[det] == 0:
                labels[det] = divmod(int(flat), m)
            owners[det] += 1
            lowest[det] = min(lowest[det], int(flat) % m)
    hit_any = lowest < m
    shape_index[hit_any] = shapes[lowest[hit_any]]
    return SyntheticDetections(uv.copy(), gt, owners > 1, labels, shape_index)
