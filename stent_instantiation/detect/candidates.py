"""Second-stage check of the network's marker candidates: hard negatives rejected (issue #16).

The segmentation network fires on texture it never saw: lung vessels seen end-on, rib
crossings, edge-enhanced bone borders. What such texture lacks is what makes a stent
marker a marker: a compact object whose attenuation stands far above its surroundings and
above the noise. :func:`candidate_features` measures that per candidate, on the arrays
the detector already has, and a small model (:class:`CandidateModel`: standardised
features, one hidden layer of ``tanh`` units, a logistic output) gives each candidate the
probability of being a stent marker. Candidates below the model's threshold are removed
(:class:`~stent_instantiation.detect.MarkerDetector`, ``verify=True`` by default when the
model file exists).

Features (all dimensionless: the normalised image ``x`` is gain- and offset-free, the
contrast channel is in units of the frame's noise), :data:`CANDIDATE_FEATURES`:

- ``score``, ``max_prob``: mean and largest network probability over the candidate;
- ``log_area``: ``log(1 + pixels)``;
- ``peak_contrast``, ``log_integral``: the largest ``x − background`` and ``log(1 + Σ
  max(x − background, 0) · 100)`` over its pixels (``background``: the detector's local
  background, a grey opening);
- ``peak_snr``: the largest contrast-channel value (contrast over the noise, scaled);
- ``elongation``: ``log`` of the ratio of the principal second moments of its pixels;
- ``ring_snr_p90``, ``ring_snr_std``: the 90th percentile and the standard deviation of
  the contrast channel on a ring 4-8 px around the centre (how busy the surroundings are);
- ``peak_over_ring``: ``peak_snr`` over ``max(ring_snr_p90, 1)``.

The model is a JSON file (``models/marker_candidates.json``) written by
:mod:`stent_instantiation.train.candidates`; 16 hidden units make it a few microseconds
per candidate in numpy, so no second onnxruntime session is needed.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CANDIDATE_FEATURES",
    "CANDIDATE_MODEL_PATH",
    "CandidateModel",
    "candidate_features",
    "load_candidate_model",
]

#: The features, in column order.
CANDIDATE_FEATURES: tuple[str, ...] = (
    "score",
    "max_prob",
    "log_area",
    "peak_contrast",
    "log_integral",
    "peak_snr",
    "elongation",
    "ring_snr_p90",
    "ring_snr_std",
    "peak_over_ring",
)
#: The shipped model.
CANDIDATE_MODEL_PATH: Path = (
    Path(__file__).resolve().parent.parent / "models" / ("marker_candidates.json")
)
#: Format version of the model file.
CANDIDATE_FORMAT_VERSION = 1
#: Ring around a candidate's centre on which its surroundings are measured, px.
RING_PX = (4.0, 8.0)


def _ring_offsets(inner: float, outer: float) -> tuple[np.ndarray, np.ndarray]:
    r = math.ceil(outer)
    dv, du = np.mgrid[-r : r + 1, -r : r + 1]
    d = np.hypot(du, dv)
    keep = (d >= inner) & (d <= outer)
    return dv[keep].astype(np.int64), du[keep].astype(np.int64)


_RING_DV, _RING_DU = _ring_offsets(*RING_PX)


def candidate_features(
    contrast: np.ndarray,
    snr: np.ndarray,
    probability: np.ndarray,
    labels: np.ndarray,
    pixels: np.ndarray,
    uv_local: np.ndarray,
) -> np.ndarray:
    """``(N, F)`` float64 features of the candidates labelled ``1..N`` (module docstring).

    All arrays are the same crop of the frame (the detector's seed box).

    Args:
        contrast: ``(H, W)`` float32 ``x − background`` (normalised image units).
        snr: ``(H, W)`` float32 the network's contrast channel (noise units, scaled).
        probability: ``(H, W)`` float32 network probability.
        labels: ``(H, W)`` int32, ``k + 1`` on candidate ``k``'s pixels, 0 elsewhere.
        pixels: ``(n,)`` int64 flat indices of the labelled pixels.
        uv_local: ``(N, 2)`` candidate centres in the crop's pixels ``(u, v)``.
    """
    n = len(uv_local)
    F = len(CANDIDATE_FEATURES)
    if n == 0:
        return np.zeros((0, F))
    H, W = labels.shape
    lab = labels.ravel()[pixels].astype(np.int64) - 1
    c = contrast.ravel()[pixels].astype(np.float64)
    s = snr.ravel()[pixels].astype(np.float64)
    p = probability.ravel()[pixels].astype(np.float64)
    count = np.bincount(lab, minlength=n).astype(np.float64)
    safe = np.maximum(count, 1.0)
    score = np.bincount(lab, weights=p, minlength=n) / safe
    pmax = np.full(n, -np.inf)
    np.maximum.at(pmax, lab, p)
    cmax = np.full(n, -np.inf)
    np.maximum.at(cmax, lab, c)
    smax = np.full(n, -np.inf)
    np.maximum.at(smax, lab, s)
    integral = np.bincount(lab, weights=np.maximum(c, 0.0), minlength=n)
    # second moments of the pixels (unweighted: the shape of the segmented blob)
    u = (pixels % W).astype(np.float64)
    v = (pixels // W).astype(np.float64)
    mu = np.bincount(lab, weights=u, minlength=n) / safe
    mv = np.bincount(lab, weights=v, minlength=n) / safe
    du, dv = u - mu[lab], v - mv[lab]
    suu = np.bincount(lab, weights=du * du, minlength=n) / safe + 1.0 / 12.0
    svv = np.bincount(lab, weights=dv * dv, minlength=n) / safe + 1.0 / 12.0
    suv = np.bincount(lab, weights=du * dv, minlength=n) / safe
    half_tr = 0.5 * (suu + svv)
    disc = np.sqrt(np.maximum(half_tr**2 - (suu * svv - suv**2), 0.0))
    elong = 0.5 * np.log((half_tr + disc) / np.maximum(half_tr - disc, 1e-6))
    # the ring around each centre, clipped to the crop
    cu = np.rint(uv_local[:, 0]).astype(np.int64)
    cv_ = np.rint(uv_local[:, 1]).astype(np.int64)
    ru = np.clip(cu[:, None] + _RING_DU[None], 0, W - 1)
    rv = np.clip(cv_[:, None] + _RING_DV[None], 0, H - 1)
    ring = snr[rv, ru].astype(np.float64)  # (N, R)
    ring_p90 = np.percentile(ring, 90, axis=1)
    ring_std = ring.std(axis=1)
    out = np.column_stack(
        [
            score,
            pmax,
            np.log1p(count),
            cmax,
            np.log1p(100.0 * integral),
            smax,
            elong,
            ring_p90,
            ring_std,
            smax / np.maximum(ring_p90, 1.0),
        ]
    )
    return out


@dataclass(frozen=True, eq=False)
class CandidateModel:
    """The candidate check: ``P = σ(w2 · tanh(W1ᵀ ((f − mean) / scale) + b1) + b2)``.

    Attributes:
        feature_names: the feature columns it takes (must be :data:`CANDIDATE_FEATURES`).
        mean, scale: ``(F,)`` standardisation.
        W1: ``(F, K)``; b1: ``(K,)``; w2: ``(K,)``; b2: float.
        threshold: candidates with ``P < threshold`` are rejected.
        metadata: how it was trained and chosen (decoded JSON).
    """

    feature_names: tuple[str, ...]
    mean: np.ndarray
    scale: np.ndarray
    W1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: float
    threshold: float
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if tuple(self.feature_names) != CANDIDATE_FEATURES:
            raise ValueError(
                f"CandidateModel.feature_names {tuple(self.feature_names)} are not this "
                f"code's {CANDIDATE_FEATURES}"
            )
        F = len(CANDIDATE_FEATURES)
        W1 = np.asarray(self.W1, dtype=np.float64)
        if W1.ndim != 2 or W1.shape[0] != F:
            raise ValueError(f"CandidateModel.W1 must be ({F}, K), got {W1.shape}")
        K = W1.shape[1]
        for name, value, shape in (
            ("mean", self.mean, (F,)),
            ("scale", self.scale, (F,)),
            ("b1", self.b1, (K,)),
            ("w2", self.w2, (K,)),
        ):
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                raise ValueError(f"CandidateModel.{name} must be finite {shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)
        if np.any(self.scale <= 0):
            raise ValueError("CandidateModel.scale must be > 0")
        if not 0.0 <= float(self.threshold) <= 1.0:
            raise ValueError(f"CandidateModel.threshold must be in [0, 1], got {self.threshold}")
        object.__setattr__(self, "W1", W1)

    def probability(self, features: np.ndarray) -> np.ndarray:
        """``(N,)`` probability that each candidate is a stent marker."""
        f = np.asarray(features, dtype=np.float64)
        if f.ndim != 2 or f.shape[1] != len(CANDIDATE_FEATURES):
            raise ValueError(f"features must be (N, {len(CANDIDATE_FEATURES)}), got {f.shape}")
        z = (f - self.mean) / self.scale
        h = np.tanh(z @ self.W1 + self.b1)
        logit = h @ self.w2 + self.b2
        return 1.0 / (1.0 + np.exp(-np.clip(logit, -60.0, 60.0)))

    def to_json(self) -> dict[str, Any]:
        """The model file's content."""
        return {
            "format_version": CANDIDATE_FORMAT_VERSION,
            "feature_names": list(self.feature_names),
            "mean": self.mean.tolist(),
            "scale": self.scale.tolist(),
            "W1": self.W1.tolist(),
            "b1": self.b1.tolist(),
            "w2": self.w2.tolist(),
            "b2": float(self.b2),
            "threshold": float(self.threshold),
            "metadata": self.metadata,
        }

    def save(self, path: str | Path) -> None:
        """Write :meth:`to_json` to ``path``."""
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n", encoding="utf-8")


def load_candidate_model(path: str | Path | None = None) -> CandidateModel:
    """Read a model file (default: the shipped one).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: not a candidate model of this format version and these features.
    """
    path = Path(path) if path is not None else CANDIDATE_MODEL_PATH
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("format_version") != CANDIDATE_FORMAT_VERSION:
        raise ValueError(
            f"{path}: candidate model format_version "
            f"{doc.get('format_version') if isinstance(doc, dict) else None!r}, this code "
            f"reads {CANDIDATE_FORMAT_VERSION}"
        )
    try:
        return CandidateModel(
            feature_names=tuple(doc["feature_names"]),
            mean=doc["mean"],
            scale=doc["scale"],
            W1=doc["W1"],
            b1=doc["b1"],
            w2=doc["w2"],
            b2=float(doc["b2"]),
            threshold=float(doc["threshold"]),
            metadata=doc.get("metadata", {}),
        )
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: candidate model lacks or mistypes {exc}") from exc
