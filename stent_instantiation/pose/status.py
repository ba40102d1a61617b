"""Per-segment status of an instantiation (shared by classification, shape and nodes)."""

from __future__ import annotations

from enum import Enum


class SegmentStatus(str, Enum):
    """How far a stent segment's pose can be trusted.

    - ``ok``: markers classified unambiguously, pose from RPnP with a small reprojection
      error;
    - ``ambiguous``: a pose was found but another marker assignment explains the image
      almost as well (or the error is high): use with care;
    - ``failed``: no usable pose from this segment's markers;
    - ``interpolated``: no usable pose from its own markers; the pose was interpolated
      from its neighbours (the shape stage does this for failed segments).
    """

    OK = "ok"
    AMBIGUOUS = "ambiguous"
    FAILED = "failed"
    INTERPOLATED = "interpolated"

    def __str__(self) -> str:
        return self.value


#: The highest confidence a segment that is not ``ok`` may carry: below one half, so a
#: consumer that thresholds the confidence at 0.5 never trusts an ``ambiguous`` segment.
AMBIGUOUS_CONFIDENCE_MAX = 0.49


def cap_ambiguous(confidence: float) -> float:
    """``confidence`` capped to :data:`AMBIGUOUS_CONFIDENCE_MAX` (a demoted segment's)."""
    return min(confidence, AMBIGUOUS_CONFIDENCE_MAX)
