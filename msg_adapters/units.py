"""The one place where millimetres (core) become metres (ROS messages, REP 103) and back."""

from __future__ import annotations

import numpy as np

MM_PER_M = 1000.0
"""Millimetres per metre."""


def mm_to_m(values_mm: np.ndarray) -> np.ndarray:
    """Millimetres to metres (any shape, float64): ``values_mm / 1000``."""
    return np.asarray(values_mm, dtype=np.float64) / MM_PER_M


def m_to_mm(values_m: np.ndarray) -> np.ndarray:
    """Metres to millimetres (any shape, float64): ``values_m * 1000``."""
    return np.asarray(values_m, dtype=np.float64) * MM_PER_M
