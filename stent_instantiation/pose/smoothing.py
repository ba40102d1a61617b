"""Short-window pose smoothing over a stream, with jump detection (pure numpy, no ROS).

Per segment, the last ``window`` accepted poses are averaged (translation: mean;
rotation: the chordal L2 mean, the SVD projection of the summed matrices,
:func:`stent_instantiation.pose.so3.chordal_mean`). A pose that
moved more than ``jump_mm`` or ``jump_deg`` from the previous frame's is a *jump*: it is
flagged, the window of that segment restarts from it, and it is not averaged with the
poses before it (a real move of the graft or a wrong classification must not be smeared
over several frames).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from stent_instantiation.pose.so3 import chordal_mean


@dataclass(frozen=True)
class SmoothedPoses:
    """Output of :meth:`PoseSmoother.update`.

    Attributes:
        R: ``(n, 3, 3)`` smoothed rotations (NaN where the input was invalid).
        t: ``(n, 3)`` smoothed translations, mm.
        jump: ``(n,)`` bool, the segment jumped this frame.
    """

    R: np.ndarray
    t: np.ndarray
    jump: np.ndarray


class PoseSmoother:
    """Per-segment smoothing windows (module docstring).

    Args:
        n_segments: segments per frame.
        window: poses averaged (1 = no smoothing, jumps still flagged).
        jump_mm: translation change (mm) between frames that counts as a jump.
        jump_deg: rotation change (deg) between frames that counts as a jump.
    """

    def __init__(self, n_segments: int, window: int, jump_mm: float, jump_deg: float) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.window = int(window)
        self.jump_mm = float(jump_mm)
        self.jump_deg = float(jump_deg)
        self._hist: list[deque] = [deque(maxlen=self.window) for _ in range(n_segments)]

    def reset(self) -> None:
        """Forget every window (e.g. after a change of view)."""
        for h in self._hist:
            h.clear()

    def update(self, R: np.ndarray, t: np.ndarray, valid: np.ndarray) -> SmoothedPoses:
        """Add one frame: ``R (n, 3, 3)``, ``t (n, 3)`` mm, ``valid (n,)`` bool."""
        n = len(self._hist)
        if R.shape != (n, 3, 3) or t.shape != (n, 3) or valid.shape != (n,):
            raise ValueError(
                f"expected R ({n}, 3, 3), t ({n}, 3), valid ({n},); got {R.shape}, {t.shape}, "
                f"{valid.shape}"
            )
        R_out = np.full_like(R, np.nan)
        t_out = np.full_like(t, np.nan)
        jump = np.zeros(n, dtype=bool)
        for i in range(n):
            if not valid[i]:
                continue
            hist = self._hist[i]
            if hist:
                R_prev, t_prev = hist[-1]
                moved = np.linalg.norm(t[i] - t_prev)
                c = np.clip(0.5 * (np.trace(R_prev.T @ R[i]) - 1.0), -1.0, 1.0)
                if moved > self.jump_mm or np.degrees(np.arccos(c)) > self.jump_deg:
                    jump[i] = True
                    hist.clear()
            hist.append((R[i].copy(), t[i].copy()))
            if len(hist) == 1:
                R_out[i], t_out[i] = R[i], t[i]
            else:
                R_out[i] = chordal_mean(np.array([h[0] for h in hist]))
                t_out[i] = np.mean([h[1] for h in hist], axis=0)
        return SmoothedPoses(R_out, t_out, jump)
