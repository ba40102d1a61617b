"""Validation of the arguments of :func:`~stent_instantiation.classify.classify_markers`.

Every check raises :class:`~stent_instantiation.classify.config.ClassificationError`
with a message that names the argument and the bad value.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from stent_instantiation.classify.config import ClassificationError
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.geometry.design import Design

#: Largest ``|u|`` or ``|v|`` accepted (px): far outside any detector (8192 px a side at
#: most, docs/design-format.md "Limits"), and small enough that the solvers' products of
#: coordinates cannot overflow.
MAX_ABS_PX = 1.0e6


def _check_inputs(
    design: Design,
    carm: CArm,
    uv_px: Any,
    scores: Any,
    known: Any,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Validated ``(uv (N, 2) float, scores (N,) or None, known (N, 2) int64 or None)``.

    ``known`` comes back None when it labels no detection.

    Args:
        design: must be a :class:`~stent_instantiation.geometry.design.Design`.
        carm: must be a :class:`~stent_instantiation.geometry.carm.CArm`.
        uv_px: ``(N, 2)`` finite pixel coordinates.
        scores: None or ``(N,)`` finite values.
        known: None or ``(N, 2)`` integers, ``(segment, type)`` in range or both -1,
            no (segment, type) on two detections.

    Raises:
        ClassificationError: on the first check that fails.
    """
    if not isinstance(design, Design):
        raise ClassificationError(f"design must be a Design, got {type(design).__name__}")
    if not isinstance(carm, CArm):
        raise ClassificationError(f"carm must be a CArm, got {type(carm).__name__}")
    uv = _check_uv(uv_px)
    n_det = uv.shape[0]
    sc = _check_scores(scores, n_det) if scores is not None else None
    kn = None
    if known is not None:
        kn = _check_known(known, n_det, len(design.segments), len(design.markers))
    return uv, sc, kn


def _check_shape_probs(shape_probs: Any, n_det: int, n_shapes: int) -> np.ndarray:
    """``shape_probs`` as an ``(n_det, n_shapes)`` array of rows summing to 1.

    Each row is normalised; a row must be finite, non-negative and not all zero.
    """
    try:
        p = np.asarray(shape_probs, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ClassificationError(f"shape_probs must be an (N, K) array ({exc})") from exc
    if p.shape != (n_det, n_shapes):
        raise ClassificationError(
            f"shape_probs must have shape ({n_det}, {n_shapes}) (detections x MARKER_SHAPES), "
            f"got {p.shape}"
        )
    if not np.isfinite(p).all() or (p < 0).any():
        raise ClassificationError("shape_probs must be finite and >= 0")
    total = p.sum(axis=1, keepdims=True)
    if n_det and not (total > 0).all():
        raise ClassificationError(
            f"shape_probs row {int(np.flatnonzero(total[:, 0] <= 0)[0])} is all zero"
        )
    return p / np.where(total > 0, total, 1.0)


def _check_uv(uv_px: Any) -> np.ndarray:
    """``uv_px`` as an ``(N, 2)`` float array of finite values."""
    try:
        uv = np.asarray(uv_px, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ClassificationError(f"uv_px must be an (N, 2) array of pixels ({exc})") from exc
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ClassificationError(f"uv_px must have shape (N, 2), got {uv.shape}")
    bad = np.flatnonzero(~np.isfinite(uv).all(axis=1))
    if bad.size:
        raise ClassificationError(
            f"uv_px contains non-finite values (NaN or inf) at detection {int(bad[0])}"
        )
    far = np.flatnonzero((np.abs(uv) > MAX_ABS_PX).any(axis=1))
    if far.size:
        raise ClassificationError(
            f"uv_px at detection {int(far[0])} is {uv[far[0]].tolist()}: beyond "
            f"{MAX_ABS_PX:g} px from the image origin"
        )
    return uv


def _check_scores(scores: Any, n_det: int) -> np.ndarray:
    """``scores`` as an ``(n_det,)`` float array of finite values."""
    try:
        sc = np.asarray(scores, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ClassificationError(f"scores must be an (N,) array ({exc})") from exc
    if sc.shape != (n_det,):
        raise ClassificationError(f"scores must have shape ({n_det},), got {sc.shape}")
    if not np.isfinite(sc).all():
        raise ClassificationError("scores contains non-finite values (NaN or inf)")
    return sc


def _check_known(known: Any, n_det: int, n: int, m: int) -> np.ndarray | None:
    """``known`` as an ``(n_det, 2)`` int64 array of valid labels; None if none labelled.

    Args:
        known: the labels, ``(segment, type)`` per detection, ``(-1, -1)`` unknown.
        n_det: number of detections.
        n: segments of the design.
        m: marker types of the design.
    """
    try:
        kn_f = np.asarray(known)
    except (TypeError, ValueError) as exc:
        raise ClassificationError(f"known must be an (N, 2) int array ({exc})") from exc
    if kn_f.shape != (n_det, 2):
        raise ClassificationError(f"known must have shape ({n_det}, 2), got {kn_f.shape}")
    if not np.issubdtype(kn_f.dtype, np.integer):
        if not np.isfinite(kn_f.astype(float)).all() or (kn_f != np.round(kn_f)).any():
            raise ClassificationError("known must hold integers (-1 for unknown)")
    kn = kn_f.astype(np.int64)
    unknown = (kn[:, 0] == -1) & (kn[:, 1] == -1)
    lab = ~unknown
    bad = np.flatnonzero(
        lab & ((kn[:, 0] < 0) | (kn[:, 0] >= n) | (kn[:, 1] < 0) | (kn[:, 1] >= m))
    )
    if bad.size:
        r = int(bad[0])
        raise ClassificationError(
            f"known[{r}] = {kn[r].tolist()}: segment must be in 0..{n - 1} and type in "
            f"0..{m - 1} (or both -1 for unknown)"
        )
    pairs = kn[lab]
    if len(pairs):
        keys = pairs[:, 0] * m + pairs[:, 1]
        uniq, counts = np.unique(keys, return_counts=True)
        if (counts > 1).any():
            k = int(uniq[np.argmax(counts > 1)])
            raise ClassificationError(
                f"known labels give segment {k // m} type {k % m} to more than one detection"
            )
    return kn if lab.any() else None
