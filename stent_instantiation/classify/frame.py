"""One frame's detections as every classification stage sees them (:class:`_Frame`).

The detections in fx-pixel coordinates with the principal point at 0, the isocenter
magnification, the head direction, the design's compressed centre spacing and the known
labels, computed once per call of
:func:`~stent_instantiation.classify.classify_markers`.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np

from stent_instantiation.classify.config import ClassifierConfig
from stent_instantiation.classify.pattern import _Model
from stent_instantiation.geometry.carm import CArm


class _Frame:
    """Everything about one frame's detections that the stages share.

    Args:
        model: the design's pattern tables.
        carm: the C-arm of the frame (intrinsics, and the view angles for the head).
        uv: ``(N, 2)`` detected centres (pixels).
        cfg: the classifier settings.
        known: ``(N, 2)`` int ``(segment, type)`` known per detection, -1 unknown, or
            None.

    Attributes:
        q: ``(N, 2)`` detections as ``(u - cu, (v - cv) fx / fy)`` (fx-pixels), so that
            ``q = fx X_xy / X_z`` for a point ``X`` of the X-ray source frame.
        fx: focal length (px); ``v_scale``: ``fx / fy``.
        N: number of detections.
        s0: image scale at the isocenter (fx-pixels per mm).
        pitch: compressed design centre spacing between consecutive segments (mm).
        head: ``(3,)`` head direction in the camera frame, or None (no head prior).
        cfg: the configuration the stages read (``drift_mm`` the effective drift).
        check_cfg: the configured noise model (equal to ``cfg`` unless widened).
        widened: the costs assume the drift check's wider model (:meth:`widen`).
        known_taken: ``(N,)`` bool, the detection has a known label.
        known_seg: ``(N,)`` its known segment, -1 when unknown.
        forced: ``(n, m)`` the detection known for each (segment, type), -1 if none.
        det_cost: ``(N, m)`` evidence cost of detection ``d`` as type ``k`` (shape
            probabilities, scores), or None.
        shape_probs: ``(N, K)`` normalised shape probabilities, or None.
    """

    def __init__(
        self,
        model: _Model,
        carm: CArm,
        uv: np.ndarray,
        cfg: ClassifierConfig,
        known: np.ndarray | None,
    ) -> None:
        self.model = model
        # The costs use one isotropic drift per image coordinate (``cfg.drift_mm`` as
        # the stages read it): the mean of the axial and circumferential variances.
        self.cfg = replace(cfg, drift_mm=effective_drift_mm(cfg, float(model.radius_mm.mean())))
        # The configured noise model, which the drift check (:mod:`.drift_check`) and the
        # calibration features measure residuals against, also when ``cfg`` is widened.
        self.check_cfg = self.cfg
        self.widened = False
        self.uv = uv
        fx, fy = (float(v) for v in carm.f_px)
        cu, cv = carm.principal_point_px
        self.fx = fx
        self.v_scale = fx / fy
        # Compressed centre spacing between consecutive segments (mm), Python floats.
        self.pitch = [
            float(d)
            for d in model.centre_offset(
                np.arange(model.n - 1), np.arange(1, model.n), cfg.gap_compression
            )
        ]
        self.q = np.column_stack([uv[:, 0] - cu, (uv[:, 1] - cv) * self.v_scale])
        self.N = uv.shape[0]
        self.s0 = fx / carm.source_to_isocenter_mm
        R_ci, _ = carm.camera_from_isocenter()
        self.head = R_ci[:, 2].copy() if cfg.head_prior else None
        self.known = known
        # Evidence per detection (set by classify_markers): ``(N, m)`` cost of detection
        # d as type k from shape probabilities and scores, and the ``(N, K)`` shapes.
        self.det_cost: np.ndarray | None = None
        self.shape_probs: np.ndarray | None = None
        # Known labels: which detections are taken, and the forced table per segment.
        self.known_taken = np.zeros(self.N, bool)
        self.known_seg = np.full(self.N, -1, dtype=np.int64)
        self.forced = np.full((model.n, model.m), -1, dtype=np.int64)
        if known is not None:
            rows = np.flatnonzero(known[:, 0] >= 0)
            self.known_taken[rows] = True
            self.known_seg[rows] = known[rows, 0]
            self.forced[known[rows, 0], known[rows, 1]] = rows

    def widen(self, drift_mm: float) -> _Frame:
        """A copy whose costs assume an extra isotropic drift ``drift_mm`` (mm).

        The drift check's wider model: its variance adds to the configured one's;
        ``check_cfg`` stays the configured model.
        """
        out = copy.copy(self)
        out.cfg = replace(self.cfg, drift_mm=float(np.hypot(self.cfg.drift_mm, drift_mm)))
        out.widened = True
        return out

    def step_offset(self, j0: int, p_from: int, p_to: int) -> float:
        """Predicted axial distance (mm) from chain position p_from to p_to.

        Positions map to segments ``j0 + p``; beyond the design's ends the end spacing
        is repeated (a chain whose index guess is off by one still predicts sensibly).
        """
        pitch = self.pitch
        if not pitch or p_from == p_to:
            return 0.0
        lo, hi = (p_from, p_to) if p_to > p_from else (p_to, p_from)
        last = len(pitch) - 1
        total = 0.0
        for p in range(j0 + lo, j0 + hi):
            total += pitch[0 if p < 0 else (last if p > last else p)]
        return total if p_to > p_from else -total

    def model_index(self, j0: int, p: int) -> int:
        """Design segment of chain position ``p`` with index guess ``j0`` (clipped)."""
        return int(np.clip(j0 + p, 0, self.model.n - 1))

    def excluded_for(self, chain_used: np.ndarray | None, index: int | None) -> np.ndarray:
        """``(N,)`` bool, the detections a request may not use.

        Those of the chain's other segments (``chain_used``) and, when the request's
        segment ``index`` is known, the detections with a known label (its own known
        ones are forced, not searched).
        """
        ex = np.zeros(self.N, bool) if chain_used is None else chain_used.copy()
        if index is not None:
            ex |= self.known_taken
        return ex


def effective_drift_mm(cfg: ClassifierConfig, radius_mm: float) -> float:
    """Isotropic per-coordinate drift (mm) equivalent to ``cfg``'s drift model.

    ``sqrt((axial^2 + (radius x circ)^2) / 2 + drift_mm^2)``: the axial and
    circumferential standard deviations averaged over the two image coordinates, plus
    the isotropic part.
    """
    circ_mm = radius_mm * np.radians(cfg.drift_circ_deg)
    return float(np.sqrt(0.5 * (cfg.drift_axial_mm**2 + circ_mm**2) + cfg.drift_mm**2))
