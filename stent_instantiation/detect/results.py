"""What a detector returns for one frame: :class:`Detections`.

Pixels follow DESIGN.md: ``(u, v)`` = (column, row), ``(0, 0)`` the centre of the
top-left pixel, always in the frame's own pixels (also when the frame was detected at
another pixel size).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Detections:
    """Markers found in one image.

    Attributes:
        uv: ``(N, 2)`` float64 marker centres, pixels (column, row; (0, 0) = centre of
            the top-left pixel).
        score: ``(N,)`` float64 confidence in [0, 1] (network: mean marker probability
            over the marker's pixels; classical: peak SNR ``s`` mapped to ``s / (s + 6)``).
        area: ``(N,)`` int64 marker pixels (after splitting).
        probability: ``(H, W)`` float32 per-pixel marker probability (classical: a
            pseudo-probability from the SNR).
        mask: ``(H, W)`` bool marker mask (what the IoU is measured on).
        timings_ms: wall time of the stages (``normalize``, ``network`` or ``filter``,
            ``extract``, ``total``; ``resample``, inside ``normalize``, when the frame was
            resampled; the maps' way back is in ``extract``), ms.
        detector: ``"onnx"`` or ``"classical"``.
        shape_probs: ``(N, K)`` float64 per-detection shape probabilities (rows sum to
            1), columns in ``shape_names`` order: the shape classifier's
            (:mod:`~stent_instantiation.detect.shape_classifier`), or the mean of a shapes
            network's per-pixel shape softmax over each marker's pixels; None for a
            detector without either (and the classical detector).
        shape_names: the shape classes of ``shape_probs``' columns
            (:data:`~stent_instantiation.geometry.marker_shapes.MARKER_SHAPES`); ``()``
            when there is no shape head.
        candidate_features: ``(N, F)`` float64 the second-stage features of each marker
            (:data:`~stent_instantiation.detect.candidates.CANDIDATE_FEATURES`); None
            unless a second-stage check ran or the detector keeps them
            (``MarkerDetector.keep_candidate_features``), and for the classical detector
            and a 1-channel network.
        marker_probability: ``(N,)`` float64 the second-stage check's probability that
            each marker is a stent marker (every one is at or above its threshold: the
            others were removed); None when no check ran.
    """

    uv: np.ndarray
    score: np.ndarray
    area: np.ndarray
    probability: np.ndarray
    mask: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)
    detector: str = "onnx"
    shape_probs: np.ndarray | None = None
    shape_names: tuple[str, ...] = ()
    candidate_features: np.ndarray | None = None
    marker_probability: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.uv)

    def to_json(self) -> dict[str, Any]:
        """The ``detect --json`` document: ``{"markers": [{"u", "v", "score", "area"}], ...}``.

        Also ``detector``, ``image_size_px`` ``[width, height]`` and ``timings_ms``
        (rounded to µs). With a shape head, every marker also has ``"shape_probs"``
        (``{shape name: probability}``) and the document ``"shape_names"``; with the
        second-stage check, ``"marker_probability"``.
        """
        markers = [
            {"u": float(u), "v": float(v), "score": float(s), "area": int(a)}
            for (u, v), s, a in zip(self.uv, self.score, self.area, strict=True)
        ]
        if self.shape_probs is not None:
            for m, row in zip(markers, self.shape_probs, strict=True):
                m["shape_probs"] = {
                    n: round(float(p), 6) for n, p in zip(self.shape_names, row, strict=True)
                }
        if self.marker_probability is not None:
            for m, p in zip(markers, self.marker_probability, strict=True):
                m["marker_probability"] = round(float(p), 6)
        doc: dict[str, Any] = {
            "detector": self.detector,
            "markers": markers,
            "image_size_px": [int(self.mask.shape[1]), int(self.mask.shape[0])],
            "timings_ms": {k: round(float(t), 3) for k, t in self.timings_ms.items()},
        }
        if self.shape_probs is not None:
            doc["shape_names"] = list(self.shape_names)
        return doc
