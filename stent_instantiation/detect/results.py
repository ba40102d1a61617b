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
    """

    uv: np.ndarray
    score: np.ndarray
    area: np.ndarray
    probability: np.ndarray
    mask: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)
    detector: str = "onnx"

    def __len__(self) -> int:
        return len(self.uv)

    def to_json(self) -> dict[str, Any]:
        """The ``detect --json`` document: ``{"markers": [{"u", "v", "score", "area"}], ...}``.

        Also ``detector``, ``image_size_px`` ``[width, height]`` and ``timings_ms``
        (rounded to µs).
        """
        return {
            "detector": self.detector,
            "markers": [
                {"u": float(u), "v": float(v), "score": float(s), "area": int(a)}
                for (u, v), s, a in zip(self.uv, self.score, self.area, strict=True)
            ],
            "image_size_px": [int(self.mask.shape[1]), int(self.mask.shape[0])],
            "timings_ms": {k: round(float(t), 3) for k, t in self.timings_ms.items()},
        }
