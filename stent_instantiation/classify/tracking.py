"""Streams that lock on: track a confidently classified graft from frame to frame.

A :class:`StreamTracker` is kept per stream (one graft, one C-arm view). Until it is
*locked* every frame is classified cold (the caller's ``classify`` callable, e.g.
:func:`stent_instantiation.pipeline.classify_frame`). A cold classification *locks*
the tracker when its chain offset is determined, both end segments and at least
``lock_min_fraction`` of the segments are posed, and the tracker's own re-verification
(below) of its labels passes. From then on each frame is tracked instead of classified:

1. **Predict** every segment's pose with a damped constant-velocity model in pose space
   (camera frame): ``t' = t + d v``, ``R' = exp(d w) R`` with ``v`` (mm per frame) and
   ``w`` (rad per frame, a rotation vector) the last frame-to-frame change and ``d`` the
   damping (:attr:`TrackerConfig.velocity_damping`). The simulated streams move the
   graft by well under 1 px per frame at 15 fps (respiration 2.5 mm over 4 s, heartbeat
   0.4 mm over 0.8 s), so the model only has to keep the prediction inside the gate.
2. **Associate** the predicted markers (design markers with each segment's radial scale)
   with the detections: globally nearest first, one detection per marker, within
   ``gate_px``; refit every pose (:func:`~stent_instantiation.pose.refine.refine_poses`,
   the package's one Gauss-Newton) and associate again within ``outlier_px``.
3. **Re-verify** the assignment against the alternatives a wrong lock would have:

   - *local*: every marker moved to the next-nearest detection (or swapped with the
     marker that has it); the segment's local margin is the smallest cost increase
     (squared residuals over ``sigma_px``², plus the shape-likelihood term when the
     detector gives per-detection shape probabilities);
   - *pattern aliases*: the segment's detections relabelled by each alias of the
     pattern (and its inverse) and solved by RPnP; the alias margin is the cost
     increase of the best alias;
   - *chain shift by +-1 segment*: a wrong offset leaves a real segment beyond one end
     of the tracked chain and an end segment on nothing. A virtual segment is predicted
     one spacing beyond each end; if markers fitting a whole pattern are found there, or
     an end segment is lost, the chain offset is not verified;
   - *a cold re-classification* every ``recheck_every`` frames, and whenever the
     mean residual jumps (``residual_jump_px``): a determined cold chain that places the
     tracked segments at other indices releases the lock.

A locked segment is ``ok`` only if it is re-verified in this frame: at least
``min_markers`` markers, residual RMS <= ``ok_rms_px``, every margin above its
threshold, the chain verified, its pose within ``jump_mm`` / ``jump_deg`` of the
prediction, and the lock confirmed by at least ``confirm_frames`` frames. Temporal
evidence only decides *where to look* and when a segment may be ``ok``; the margins are
those of the current frame alone, so a wrong lock cannot borrow confidence from the past:
an alias or a shifted chain fails its check in the first frame where its alternative is
visible, and the lock is released (:attr:`TrackResult.event`). A lock is also released
when fewer than ``lock_min_fraction`` of the segments are found.

Units: pixels for image quantities, mm and radians for poses (``p_cam = R p_seg + t``,
X-ray source frame), frames for time (velocities are per frame).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from stent_instantiation.classify.config import ClassificationError
from stent_instantiation.classify.pattern import _model
from stent_instantiation.classify.results import Classification, SegmentAssignment
from stent_instantiation.geometry.carm import CArm, pixels_to_normalized
from stent_instantiation.geometry.design import Design
from stent_instantiation.pose import so3
from stent_instantiation.pose.refine import LMOptions, refine_poses
from stent_instantiation.pose.status import SegmentStatus, cap_ambiguous
from stent_instantiation.stopwatch import Stopwatch

__all__ = [
    "SegmentEvidence",
    "SegmentTrack",
    "StreamTracker",
    "TrackResult",
    "TrackState",
    "TrackerConfig",
]

_POSED = (SegmentStatus.OK, SegmentStatus.AMBIGUOUS)
#: Tracked frames between cold re-classifications while the chain offset is unverified.
_UNVERIFIED_RECHECK = 3
_LM = LMOptions(iterations=4, stop_rtol=1e-10, halvings=2)
#: Refits of local alternatives and aliases: they start next to their minimum.
_LM_ALT = LMOptions(iterations=2, stop_rtol=1e-8, halvings=1)
#: Alias refits start up to the alias tolerance (2.5 mm) away: more steps.
_LM_ALIAS = LMOptions(iterations=4, stop_rtol=1e-8, halvings=1)


@dataclass(frozen=True)
class TrackerConfig:
    """Thresholds of :class:`StreamTracker` (pixels, mm, degrees, frames).

    Attributes:
        gate_px: association radius around a predicted marker (px).
        outlier_px: association radius around a refitted marker (px).
        alternative_gate_px: a free detection this near a refitted marker (px) is a local
            alternative for it (wider than ``gate_px``: a wrong detection pulls the fit
            toward itself, away from the right one).
        sigma_px: residual standard deviation of the costs (centre noise and marker
            drift together, px).
        min_markers: markers a segment needs to be tracked (and ``ok``).
        ok_rms_px: largest reprojection RMS of an ``ok`` segment (px).
        max_residual_px: largest residual of any marker of an ``ok`` segment (px).
        local_margin: smallest cost increase of a local alternative for ``ok``.
        alias_margin: smallest cost increase of a pattern alias for ``ok``.
        shape_weight: weight of ``-2 log p`` of the detector's shape probability in the
            costs (0: shape probabilities ignored).
        end_gate_px: association radius of the virtual segments beyond the ends (px).
        end_fit_rms_px: a virtual segment whose markers fit to this RMS (px) is a
            real segment beyond the end: the chain offset is not verified.
        velocity_damping: factor ``d`` of the constant-velocity prediction (0: still).
        jump_px: largest image move of a segment's markers from their prediction for
            ``ok`` (px; in the image, as a segment's depth is poorly determined).
        jump_deg: largest turn of a segment from its prediction for ``ok`` (deg).
        velocity_gain: weight of the newest frame-to-frame change in the velocity
            estimate (exponential smoothing; 1: the last change alone).
        lock_min_fraction: fraction of the segments that must be found to lock and to
            stay locked.
        confirm_frames: tracked frames after the locking frame before ``ok``.
        recheck_every: a cold re-classification every this many tracked frames (0:
            never, except on a residual jump).
        residual_jump_px: a cold re-classification when the mean RMS exceeds the
            lock's running mean by this much (px).
        max_lost_frames: frames a segment may go unfound before its track is dropped.
    """

    gate_px: float = 8.0
    outlier_px: float = 4.5
    alternative_gate_px: float = 12.0
    sigma_px: float = 0.75
    min_markers: int = 4
    ok_rms_px: float = 3.0
    max_residual_px: float = 3.0
    local_margin: float = 16.0
    alias_margin: float = 16.0
    shape_weight: float = 1.0
    end_gate_px: float = 10.0
    end_fit_rms_px: float = 3.0
    velocity_damping: float = 0.8
    jump_px: float = 6.0
    jump_deg: float = 30.0
    velocity_gain: float = 0.3
    lock_min_fraction: float = 0.6
    confirm_frames: int = 1
    recheck_every: int = 30
    residual_jump_px: float = 1.5
    max_lost_frames: int = 2

    def __post_init__(self) -> None:
        for key in (
            "gate_px",
            "outlier_px",
            "alternative_gate_px",
            "sigma_px",
            "ok_rms_px",
            "max_residual_px",
            "end_gate_px",
            "end_fit_rms_px",
            "jump_px",
            "jump_deg",
            "residual_jump_px",
        ):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ClassificationError(f"TrackerConfig.{key} must be > 0, got {v!r}")
        for key in (
            "local_margin",
            "alias_margin",
            "shape_weight",
            "velocity_damping",
            "velocity_gain",
        ):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ClassificationError(f"TrackerConfig.{key} must be >= 0, got {v!r}")
        if not 0.0 < self.lock_min_fraction <= 1.0:
            raise ClassificationError(
                f"TrackerConfig.lock_min_fraction must be in (0, 1], got {self.lock_min_fraction!r}"
            )
        for key, low in (
            ("min_markers", 4),
            ("confirm_frames", 0),
            ("recheck_every", 0),
            ("max_lost_frames", 0),
        ):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ClassificationError(f"TrackerConfig.{key} must be an int >= {low}, got {v!r}")


@dataclass(frozen=True)
class SegmentTrack:
    """One segment's track (X-ray source frame).

    Attributes:
        index: segment index.
        R: ``(3, 3)`` last pose rotation; t: ``(3,)`` last translation (mm).
        radial_scale: the segment's radial scale used to predict its markers.
        velocity_mm: ``(3,)`` translation change per frame (mm / frame).
        angular_velocity_rad: ``(3,)`` rotation change per frame (rotation vector,
            camera frame, rad / frame): ``R_k = exp(w) R_{k-1}``.
        lost_frames: consecutive frames the segment was not found (0: found now).
    """

    index: int
    R: np.ndarray
    t: np.ndarray
    radial_scale: float = 1.0
    velocity_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity_rad: np.ndarray = field(default_factory=lambda: np.zeros(3))
    lost_frames: int = 0


@dataclass(frozen=True)
class TrackState:
    """What a :class:`StreamTracker` carries from frame to frame.

    Attributes:
        locked: whether frames are tracked (else classified cold).
        frame: frames seen since the last reset.
        locked_frames: frames tracked since the lock (0 on the locking frame).
        tracks: per segment its :class:`SegmentTrack`, None when it has none.
        mean_rms_px: running mean of the tracked segments' RMS since the lock (px).
        since_recheck: tracked frames since the last cold re-classification.
    """

    locked: bool = False
    frame: int = 0
    locked_frames: int = 0
    tracks: tuple[SegmentTrack | None, ...] = ()
    mean_rms_px: float = float("nan")
    since_recheck: int = 0


@dataclass(frozen=True)
class SegmentEvidence:
    """The re-verification of one segment in one frame (cost units: chi-square).

    Attributes:
        index: segment index.
        found: the segment was associated with at least ``min_markers`` markers.
        rms_px: reprojection RMS of the refitted pose (px; NaN if not found).
        max_residual_px: the largest marker residual of the refitted pose (px).
        local_margin: smallest cost increase of a local alternative (inf: none).
        alias_margin: smallest cost increase of a pattern alias (inf: none).
        jump_px: largest image distance of a refitted marker from its prediction (px).
        jump_deg: angle of the refitted rotation from the prediction (deg).
        verified: every check of an ``ok`` segment passed.
        reason: why it is not verified ("" when it is).
    """

    index: int
    found: bool
    rms_px: float
    max_residual_px: float
    local_margin: float
    alias_margin: float
    jump_px: float
    jump_deg: float
    verified: bool
    reason: str = ""


@dataclass(frozen=True)
class TrackResult:
    """One frame through the tracker.

    Attributes:
        classification: the frame's classification (the tracked one while locked, else
            the cold one, statuses set by the tracker's rules).
        evidence: per segment its :class:`SegmentEvidence` (empty for an untracked frame).
        chain_verified: both ends found and no pattern beyond them.
        tracked: this frame's labels came from the track (not a cold classification).
        event: ``"lock"``, ``"release: <why>"``, ``"release: <why>; lock"`` or "".
        timings_ms: ``track`` (association, refits and checks), ``cold`` (when a cold
            classification ran) and ``total``.
    """

    classification: Classification
    evidence: tuple[SegmentEvidence, ...]
    chain_verified: bool
    tracked: bool
    event: str
    timings_ms: dict[str, float]


@dataclass(frozen=True)
class _Fit:
    """Association and refit of a set of (possibly virtual) segments."""

    det: np.ndarray  # (B, m) detection per marker, -1 none
    R: np.ndarray  # (B, 3, 3)
    t: np.ndarray  # (B, 3)
    proj: np.ndarray  # (B, m, 2) px, refitted projections
    rms: np.ndarray  # (B,) px, NaN where < min markers


class StreamTracker:
    """The per-stream tracker (module docstring).

    Args:
        design: the design seen.
        carm: the view (intrinsics); a new view needs :meth:`reset`.
        config: thresholds (default :class:`TrackerConfig`).
    """

    def __init__(self, design: Design, carm: CArm, config: TrackerConfig | None = None) -> None:
        self.design = design
        self.carm = carm
        self.config = config or TrackerConfig()
        if not isinstance(self.config, TrackerConfig):
            raise ClassificationError(
                f"config must be a TrackerConfig, got {type(self.config).__name__}"
            )
        self._P = np.stack([design.segment_markers_local(i) for i in range(len(design.segments))])
        self._n, self._m = self._P.shape[:2]
        aliases = [np.asarray(a) for a in _model(design).aliases]
        inverses = [np.argsort(a) for a in aliases]
        uniq: dict[tuple[int, ...], np.ndarray] = {}
        for a in aliases + inverses:
            uniq.setdefault(tuple(int(x) for x in a), a)
        self._aliases = list(uniq.values())
        self._alias_motion = [
            [_rigid_alias(self._P[i], a) for a in self._aliases] for i in range(self._n)
        ]
        self._spacing = np.diff([s.center_height_mm for s in design.segments])
        self._markers_memo: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.state = TrackState(tracks=(None,) * self._n)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the stream (a discontinuity, a new view, a new design)."""
        self.state = TrackState(tracks=(None,) * self._n)

    def lock_to(
        self, classification: Classification, radial_scale: np.ndarray | None = None
    ) -> None:
        """Lock onto ``classification``'s posed segments without verifying them.

        For tests and for a caller that knows the labels (the injected-wrong-lock tests
        use it); a wrong lock set here must be released by the next frames' checks.
        """
        self.state = TrackState(
            locked=True,
            frame=self.state.frame,
            locked_frames=self.config.confirm_frames,
            tracks=self._tracks_from(classification, radial_scale, None),
        )

    def set_radial_scale(self, radial_scale: np.ndarray) -> None:
        """The segments' radial scales of the last frame (the pose stage's), ``(n,)``."""
        s = np.asarray(radial_scale, dtype=float).reshape(-1)
        if len(s) != self._n:
            raise ClassificationError(f"radial_scale must have {self._n} entries, got {len(s)}")
        self.state = replace(
            self.state,
            tracks=tuple(
                None
                if tr is None
                else replace(tr, radial_scale=float(v) if np.isfinite(v) else 1.0)
                for tr, v in zip(self.state.tracks, s, strict=True)
            ),
        )

    # ------------------------------------------------------------------ frames
    def step(
        self,
        uv_px: np.ndarray,
        classify: Callable[[], Classification],
        shape_probs: np.ndarray | None = None,
    ) -> TrackResult:
        """One frame: track when locked, else classify cold (``classify()``) and try to lock.

        Args:
            uv_px: ``(N, 2)`` the frame's detected centres (px).
            classify: the cold classification of this frame (called only when needed).
            shape_probs: ``(N, K)`` per detection the probability of each marker shape
                (``K`` the number of marker types; row sums 1), or None.

        Returns:
            :class:`TrackResult`.
        """
        sw = Stopwatch()
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        logp = self._shape_cost(shape_probs, len(uv))
        st = self.state
        event = ""
        if st.locked:
            with sw.stage("track"):
                fit = self._track(uv, logp)
            why = fit.release
            every = self.config.recheck_every
            recheck = not why and (
                (every and st.since_recheck + 1 >= every)
                or fit.rms_jump
                or (not fit.chain_verified and st.since_recheck + 1 >= _UNVERIFIED_RECHECK)
            )
            if recheck:
                with sw.stage("cold"):
                    cold = classify()
                why = self._disagrees(fit.classification, cold)
                if not why:
                    self.state = replace(self.state, since_recheck=0)
            if not why:
                self.state = replace(self.state, frame=st.frame + 1)
                return TrackResult(
                    fit.classification, fit.evidence, fit.chain_verified, True, "", sw.ms
                )
            event = f"release: {why}"
            self.reset()
            self.state = replace(self.state, frame=st.frame)
        with sw.stage("cold"):
            cold = classify()
        with sw.stage("track"):
            result = self._try_lock(uv, cold, logp)
        if self.state.locked:
            event = f"{event}; lock" if event else "lock"
        self.state = replace(self.state, frame=st.frame + 1)
        return TrackResult(
            result.classification, result.evidence, result.chain_verified, False, event, sw.ms
        )

    # ------------------------------------------------------------------ internals
    def _shape_cost(self, shape_probs: np.ndarray | None, n_det: int) -> np.ndarray | None:
        """``(N, m)`` cost of detection ``d`` being marker type ``k``, or None.

        ``-2 w log(K p[d, shape(k)])`` (``w`` = ``shape_weight``, ``K`` shapes): twice the
        log-likelihood ratio of "type ``k``" against a detection of no particular shape,
        clipped to ``[-2 w log K, 2 w log 100]``; None unless the design is shape-coded
        and the probabilities are given.
        """
        if shape_probs is None or self.config.shape_weight == 0:
            return None
        if not getattr(self.design, "shape_coded", False):
            return None
        p = np.asarray(shape_probs, dtype=float)
        ids = np.asarray(self.design.marker_shape_ids, dtype=np.int64)
        if (
            p.ndim != 2
            or p.shape[0] != n_det
            or p.shape[1] <= ids.max()
            or not np.isfinite(p).all()
        ):
            raise ClassificationError(
                f"shape_probs must be a finite ({n_det}, K) array with K > {int(ids.max())}, "
                f"got shape {p.shape}"
            )
        k = p.shape[1]
        llr = -np.log(np.clip(p[:, ids] * k, 1e-12, None))
        w = 2.0 * self.config.shape_weight
        return w * np.clip(llr, -math.log(k), math.log(100.0))

    def _tracks_from(
        self,
        cls: Classification,
        radial_scale: np.ndarray | None,
        old: tuple[SegmentTrack | None, ...] | None,
    ) -> tuple[SegmentTrack | None, ...]:
        out: list[SegmentTrack | None] = []
        for s in cls.segments:
            ok = s.status in _POSED and np.isfinite(s.R).all() and np.isfinite(s.t).all()
            prev = old[s.index] if old is not None else None
            if not ok:
                if prev is not None and prev.lost_frames < self.config.max_lost_frames:
                    out.append(self._predicted(prev, lost=True))
                else:
                    out.append(None)
                continue
            scale = 1.0 if radial_scale is None else float(radial_scale[s.index])
            if prev is not None:
                scale = prev.radial_scale
            R, t = np.asarray(s.R, float), np.asarray(s.t, float)
            v, w = np.zeros(3), np.zeros(3)
            if prev is not None and prev.lost_frames == 0:
                v = t - prev.t
                w = so3.log(R @ prev.R.T)
            out.append(SegmentTrack(s.index, R, t, scale if np.isfinite(scale) else 1.0, v, w))
        return tuple(out)

    def _predicted(self, tr: SegmentTrack, lost: bool = False) -> SegmentTrack:
        d = self.config.velocity_damping
        R = so3.exp(d * tr.angular_velocity_rad) @ tr.R
        t = tr.t + d * tr.velocity_mm
        return replace(
            tr,
            R=R,
            t=t,
            velocity_mm=d * tr.velocity_mm,
            angular_velocity_rad=d * tr.angular_velocity_rad,
            lost_frames=tr.lost_frames + 1 if lost else tr.lost_frames,
        )

    def _predicted_all(self, tracks: tuple[SegmentTrack | None, ...]) -> list[SegmentTrack | None]:
        """:meth:`_predicted` of every track (None stays None), the rotations in one batch."""
        live = [tr for tr in tracks if tr is not None]
        if not live:
            return [None] * len(tracks)
        d = self.config.velocity_damping
        turn = so3.exp(np.stack([d * tr.angular_velocity_rad for tr in live]))
        out: list[SegmentTrack | None] = []
        k = 0
        for tr in tracks:
            if tr is None:
                out.append(None)
                continue
            out.append(  # the constructor, not dataclasses.replace: ~5x cheaper per call
                SegmentTrack(
                    tr.index,
                    turn[k] @ tr.R,
                    tr.t + d * tr.velocity_mm,
                    tr.radial_scale,
                    d * tr.velocity_mm,
                    d * tr.angular_velocity_rad,
                    tr.lost_frames,
                )
            )
            k += 1
        return out

    def _markers(self, index: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """``(B, m, 3)`` the segments' design markers with their radial scales (read-only).

        A frame asks for the same segments' markers four or five times (association,
        local search, aliases, verification): the last answer is kept, keyed by the
        identity of ``index`` and ``scale`` (arrays a frame creates once and never
        changes; the key holds them, so their ids cannot be reused meanwhile).
        """
        memo = self._markers_memo
        if memo is not None and memo[0] is index and memo[1] is scale:
            return memo[2]
        P = self._P[np.clip(index, 0, self._n - 1)].copy()
        P[..., :2] *= np.asarray(scale, float)[:, None, None]
        P.flags.writeable = False
        self._markers_memo = (index, scale, P)
        return P

    def _project(self, R: np.ndarray, t: np.ndarray, P: np.ndarray) -> np.ndarray:
        X = np.einsum("bij,bmj->bmi", R, P) + t[:, None, :]
        z = np.maximum(X[..., 2:3], 1e-6)
        return X[..., :2] / z * self.carm.f_px + np.asarray(self.carm.principal_point_px)

    def _associate(
        self, proj: np.ndarray, uv: np.ndarray, gate: float, used: np.ndarray | None = None
    ) -> np.ndarray:
        """``(B, m)`` detection per marker: globally nearest first, each detection once."""
        B, m = proj.shape[:2]
        det = np.full((B, m), -1, dtype=np.int64)
        if not len(uv):
            return det
        d = np.linalg.norm(proj.reshape(-1, 1, 2) - uv[None], axis=-1)  # (B*m, N)
        if used is not None:
            d[:, used] = np.inf
        rows, cols = np.nonzero(d <= gate)
        order = np.argsort(d[rows, cols], kind="stable")
        taken_r = [False] * (B * m)
        taken_c = [False] * len(uv)
        flat = det.reshape(-1)
        rows_l, cols_l = rows.tolist(), cols.tolist()
        for k in order.tolist():  # Python lists: this loop runs per candidate pair
            r, c = rows_l[k], cols_l[k]
            if taken_r[r] or taken_c[c]:
                continue
            taken_r[r] = taken_c[c] = True
            flat[r] = c
        return det

    def _refit(
        self,
        R: np.ndarray,
        t: np.ndarray,
        P: np.ndarray,
        det: np.ndarray,
        uv: np.ndarray,
        options: LMOptions = _LM,
    ):
        """Refined poses and RMS (px) of segments ``(B,)`` from their associations."""
        seen = det >= 0
        xy = np.zeros((*det.shape, 2))
        if len(uv):
            xy = pixels_to_normalized(uv, self.carm)[np.maximum(det, 0)]
        enough = seen.sum(1) >= self.config.min_markers
        R2, t2 = R.copy(), t.copy()
        if enough.any():
            res = refine_poses(
                R[enough],
                t[enough],
                P[enough],
                xy[enough],
                weights=seen[enough].astype(float),
                focal=tuple(float(f) for f in self.carm.f_px),
                options=options,
            )
            R2[enough], t2[enough] = res.R, res.t
        proj = self._project(R2, t2, P)
        rms = np.full(len(det), np.nan)
        if len(uv):
            r2 = np.sum((proj - uv[np.maximum(det, 0)]) ** 2, axis=-1)
            n = seen.sum(1)
            with np.errstate(invalid="ignore", divide="ignore"):
                rms = np.where(
                    enough, np.sqrt(np.sum(np.where(seen, r2, 0.0), 1) / np.maximum(n, 1)), np.nan
                )
        return R2, t2, proj, rms

    def _fit(self, index, R, t, scale, uv, used=None) -> _Fit:
        """Associate within the gate, refit, associate within the outlier radius, refit."""
        cfg = self.config
        P = self._markers(index, scale)
        det = self._associate(self._project(R, t, P), uv, cfg.gate_px, used)
        R1, t1, proj, rms = self._refit(R, t, P, det, uv)
        det2 = self._associate(proj, uv, cfg.outlier_px, used)
        if np.array_equal(det2, det):
            return _Fit(det, R1, t1, proj, rms)
        R2, t2, proj, rms = self._refit(R1, t1, P, det2, uv)
        return _Fit(det2, R2, t2, proj, rms)

    def _track(self, uv: np.ndarray, logp: np.ndarray | None) -> _Tracked:
        st, cfg = self.state, self.config
        pred = self._predicted_all(st.tracks)
        idx = np.array([i for i, p in enumerate(pred) if p is not None], dtype=np.int64)
        if len(idx) < max(1, math.ceil(cfg.lock_min_fraction * self._n)):
            return _Tracked.released("too few segments tracked")
        Rp = np.array([pred[i].R for i in idx])
        tp = np.array([pred[i].t for i in idx])
        sc = np.array([pred[i].radial_scale for i in idx])
        fit, local = self._local_search(idx, self._fit(idx, Rp, tp, sc, uv), sc, uv, logp)
        verdict = self._verify(idx, fit, local, Rp, tp, sc, uv, logp)
        if verdict.release:
            return verdict
        tracks = list(st.tracks)
        found = {int(i): k for k, i in enumerate(idx) if verdict.evidence[int(i)].found}
        # the turns since the last frame of the found segments, in one batch
        turns = {}
        if found:
            keys = sorted(found)
            logs = so3.log(np.stack([fit.R[found[i]] @ st.tracks[i].R.T for i in keys]))
            turns = dict(zip(keys, logs, strict=True))
        for i, p in enumerate(pred):
            if p is None:
                continue
            if i in found:
                k = found[i]
                tr = st.tracks[i]
                a = cfg.velocity_gain
                tracks[i] = SegmentTrack(
                    p.index,
                    fit.R[k],
                    fit.t[k],
                    p.radial_scale,
                    a * (fit.t[k] - tr.t) + (1 - a) * tr.velocity_mm,
                    a * turns[i] + (1 - a) * tr.angular_velocity_rad,
                    0,
                )
            elif p.lost_frames + 1 > cfg.max_lost_frames:
                tracks[i] = None
            else:
                tracks[i] = replace(p, lost_frames=p.lost_frames + 1)
        for i, (R, t) in verdict.regained.items():  # a lost segment found next to the chain
            if tracks[i] is None:
                scale = float(np.mean([p.radial_scale for p in pred if p is not None]))
                tracks[i] = SegmentTrack(i, R, t, scale)
        rms = np.array([e.rms_px for e in verdict.evidence if e.found])
        mean_rms = float(rms.mean()) if len(rms) else float("nan")
        old = st.mean_rms_px
        jump = bool(np.isfinite(old) and mean_rms > old + cfg.residual_jump_px)
        k = st.locked_frames + 1
        running = mean_rms if not np.isfinite(old) else old + (mean_rms - old) / min(k, 30)
        self.state = replace(
            st,
            locked_frames=k,
            tracks=tuple(tracks),
            mean_rms_px=running,
            since_recheck=st.since_recheck + 1,
        )
        return replace(verdict, rms_jump=jump)

    def _verify(
        self, idx, fit: _Fit, local, Rp, tp, sc, uv, logp, locking: bool = False
    ) -> _Tracked:
        """The checks of the module docstring on ``fit`` of segments ``idx``."""
        cfg = self.config
        n, m = self._n, self._m
        n_found = (fit.det >= 0).sum(1)
        found = n_found >= cfg.min_markers
        if found.sum() < max(1, math.ceil(cfg.lock_min_fraction * n)):
            return _Tracked.released(f"only {int(found.sum())} of {n} segments found")
        alias, alias_markers = self._alias_margins(idx, fit, sc, uv, logp)
        chain_ok, chain_why, regained = self._chain_check(idx, fit, found, sc, uv)
        # an alias that explains every marker and fits clearly better is a wrong lock;
        # one that leaves a marker out fits as well by construction: only a doubt
        bad_alias = found & (alias_markers == m) & (alias < -cfg.alias_margin)
        if bad_alias.any():
            which = ", ".join(str(int(i)) for i in idx[bad_alias])
            return _Tracked.released(f"a pattern alias fits segment(s) {which} better")
        if not chain_ok and chain_why.startswith("a marker pattern"):
            return _Tracked.released(chain_why)
        confirmed = locking is False and self.state.locked_frames + 1 >= cfg.confirm_frames
        evidence: list[SegmentEvidence] = []
        segments: list[SegmentAssignment] = []
        labels = np.full((len(uv), 2), -1, dtype=np.int64)
        pos = {int(i): k for k, i in enumerate(idx)}
        pred_uv = self._project(Rp, tp, self._markers(idx, sc))
        jump_px = np.max(np.linalg.norm(fit.proj - pred_uv, axis=-1), axis=1)
        jump_deg = np.degrees(np.linalg.norm(so3.log(fit.R @ np.swapaxes(Rp, 1, 2)), axis=-1))
        resid = np.linalg.norm(fit.proj - uv[np.maximum(fit.det, 0)], axis=-1) if len(uv) else None
        for i in range(n):
            k = pos.get(i)
            if k is None or not found[k]:
                why = "not tracked" if k is None else f"only {int(n_found[k])} markers found"
                evidence.append(
                    SegmentEvidence(i, False, float("nan"), float("nan"), 0, 0, 0, 0, False, why)
                )
                segments.append(_failed(i, m, why))
                continue
            jpx, jdeg = float(jump_px[k]), float(jump_deg[k])
            reasons = []
            worst = float(np.max(resid[k][fit.det[k] >= 0]))
            if worst > cfg.max_residual_px:
                reasons.append(f"a marker {worst:.1f} px from its fit > {cfg.max_residual_px:g}")
            if fit.rms[k] > cfg.ok_rms_px:
                reasons.append(f"reprojection RMS {fit.rms[k]:.1f} px > {cfg.ok_rms_px:g}")
            if local[k] < cfg.local_margin:
                reasons.append(f"another detection is almost as near (margin {local[k]:.1f})")
            if alias[k] < cfg.alias_margin:
                reasons.append(f"a pattern alias fits almost as well (margin {alias[k]:.1f})")
            if not chain_ok:
                reasons.append(chain_why)
            if not locking and (jpx > cfg.jump_px or jdeg > cfg.jump_deg):
                reasons.append(f"moved {jpx:.1f} px / {jdeg:.1f} deg from its prediction")
            if not confirmed:
                reasons.append("lock not yet confirmed by a tracked frame")
            ok = not reasons
            why = "; ".join(reasons)
            evidence.append(
                SegmentEvidence(
                    i,
                    True,
                    float(fit.rms[k]),
                    worst,
                    float(local[k]),
                    float(alias[k]),
                    jpx,
                    jdeg,
                    ok,
                    why,
                )
            )
            margin = float(min(local[k], alias[k]))
            conf = 1.0 - math.exp(-0.5 * max(margin, 0.0)) if math.isfinite(margin) else 1.0
            det = fit.det[k].copy()
            for typ, d in enumerate(det):
                if d >= 0:
                    labels[d] = (i, typ)
            segments.append(
                SegmentAssignment(
                    index=i,
                    detections=det,
                    status=SegmentStatus.OK if ok else SegmentStatus.AMBIGUOUS,
                    confidence=conf if ok else cap_ambiguous(conf),
                    R=fit.R[k],
                    t=fit.t[k],
                    reprojection_rms_px=float(fit.rms[k]),
                    n_markers=int(n_found[k]),
                    margin=margin,
                    reason="" if ok else f"tracked: {why}",
                )
            )
        cls = Classification(tuple(segments), labels, {}, True, chain_ok)
        return _Tracked(cls, tuple(evidence), chain_ok, "", False, regained)

    def _costs(self, P, R, t, det, uv, logp) -> tuple[np.ndarray, np.ndarray]:
        """Chi-square cost ``(B,)`` and projections ``(B, m, 2)`` of assignments ``det``."""
        proj = self._project(R, t, P)
        seen = det >= 0
        r2 = np.sum((proj - uv[np.maximum(det, 0)]) ** 2, axis=-1) / self.config.sigma_px**2
        cost = np.sum(np.where(seen, r2, 0.0), axis=1) + self._missing_cost * (~seen).sum(1)
        if logp is not None:
            types = np.broadcast_to(np.arange(det.shape[1]), det.shape)
            cost = cost + np.sum(np.where(seen, logp[np.maximum(det, 0), types], 0.0), axis=1)
        return cost, proj

    def _alternatives(self, det: np.ndarray, proj: np.ndarray, uv: np.ndarray, taken: np.ndarray):
        """Local alternatives of the segments' assignments ``det (B, m)``: swaps, moves, drops.

        Returns ``(rows (A,), alternatives (A, m), is_drop (A,), is_foreign (A,))`` with
        ``rows`` the segment of each; a drop (one marker left out) may be adopted when
        cheaper but does not count in the margin: leaving a marker out does not change
        which detections the others are. A foreign move takes a detection another
        segment holds: it counts in the margin (priced without that segment's loss, so
        the margin errs low) but is never adopted. Only segments with ``min_markers``
        markers get alternatives.
        """
        cfg = self.config
        B, m = det.shape
        on = det >= 0
        live = on.sum(1) >= cfg.min_markers
        rows, alts, drops, foreign = [], [], [], []
        # swap two markers' detections (pairs within twice the gate)
        pa, pb = np.triu_indices(m, 1)
        x = uv[np.maximum(det, 0)]  # (B, m, 2)
        near = np.linalg.norm(x[:, pa] - x[:, pb], axis=-1) <= 2.0 * cfg.gate_px
        ok = live[:, None] & on[:, pa] & on[:, pb] & near
        kb, kp = np.nonzero(ok)
        if len(kb):
            sw = det[kb].copy()
            r = np.arange(len(kb))
            sw[r, pa[kp]] = det[kb, pb[kp]]
            sw[r, pb[kp]] = det[kb, pa[kp]]
            rows.append(kb)
            alts.append(sw)
            drops.append(np.zeros(len(kb), bool))
            foreign.append(np.zeros(len(kb), bool))
        # move a marker to another free detection within alternative_gate_px
        d = np.linalg.norm(proj[:, :, None] - uv[None, None], axis=-1)  # (B, m, N)
        d[~live] = np.inf
        # a detection another segment holds is an alternative too, for the margin only
        # (taking it would leave that segment's marker without one)
        own = np.zeros((B, len(uv)), bool)
        kb, ka = np.nonzero(on)
        own[kb, det[kb, ka]] = True
        d[np.broadcast_to(own[:, None, :], d.shape)] = np.inf
        kb, ka, kc = np.nonzero(d <= cfg.alternative_gate_px)
        if len(kb):
            mv = det[kb].copy()
            mv[np.arange(len(kb)), ka] = kc
            rows.append(kb)
            alts.append(mv)
            drops.append(np.zeros(len(kb), bool))
            foreign.append(taken[kc])
        # leave one marker out (only one that fits badly can be cheaper without)
        resid = np.linalg.norm(proj - x, axis=-1)
        bad = resid > 0.5 * cfg.outlier_px
        kb, ka = np.nonzero(on & bad & (live & (on.sum(1) > cfg.min_markers))[:, None])
        if len(kb):
            dr = det[kb].copy()
            dr[np.arange(len(kb)), ka] = -1
            rows.append(kb)
            alts.append(dr)
            drops.append(np.ones(len(kb), bool))
            foreign.append(np.zeros(len(kb), bool))
        if not rows:
            empty = np.zeros(0, bool)
            return np.zeros(0, np.int64), np.zeros((0, m), np.int64), empty, empty
        return (
            np.concatenate(rows),
            np.concatenate(alts),
            np.concatenate(drops),
            np.concatenate(foreign),
        )

    def _local_search(self, idx, fit: _Fit, sc, uv, logp, rounds: int = 2):
        """Refit every local alternative; adopt a cheaper one; ``(fit, margins (B,))``.

        Each alternative's pose is refitted (from the current one) before its cost is
        compared, so the margin is not biased toward the labels the pose was fitted to.
        """
        B = len(idx)
        margins = np.full(B, np.inf)
        if not len(uv):
            return fit, margins
        P = self._markers(idx, sc)
        det, R, t = fit.det.copy(), fit.R.copy(), fit.t.copy()
        rounds_done = 0
        for _ in range(rounds):
            cur, proj = self._costs(P, R, t, det, uv, logp)
            taken = np.zeros(len(uv), bool)
            taken[det[det >= 0]] = True
            rows_a, A, drops, foreign = self._alternatives(det, proj, uv, taken)
            if not len(A):
                break
            Ra, ta, _, _ = self._refit(R[rows_a], t[rows_a], P[rows_a], A, uv, _LM_ALT)
            cost, _ = self._costs(P[rows_a], Ra, ta, A, uv, logp)
            changed = False
            margins = np.full(B, np.inf)
            for k in range(B):
                sel = np.flatnonzero(rows_a == k)
                if not len(sel):
                    continue
                mine = sel[~foreign[sel]]
                j = mine[np.argmin(cost[mine])] if len(mine) else -1
                if j >= 0 and cost[j] < cur[k] - 1e-9:
                    det[k], R[k], t[k] = A[j], Ra[j], ta[j]
                    changed = True
                    continue
                sel = sel[~drops[sel]]
                if len(sel):
                    margins[k] = float(cost[sel].min() - cur[k])
            if not changed:
                if rounds_done == 0:
                    return fit, margins
                break
            rounds_done += 1
        else:
            # the last round changed something: score the adopted assignments' margins
            return self._local_search(idx, _Fit(det, R, t, fit.proj, fit.rms), sc, uv, logp, 1)
        _, _, proj, rms = self._refit(R, t, P, det, uv)
        return _Fit(det, R, t, proj, rms), margins

    def _alias_margins(self, idx, fit: _Fit, sc, uv, logp) -> tuple[np.ndarray, np.ndarray]:
        """Per segment the cost increase of its best pattern alias, and that alias's markers.

        Each alias is started from the segment's pose moved by the alias's rigid motion
        (precomputed per segment) and refined on the relabelled detections; a marker the
        relabelling leaves without a detection takes the nearest unused one within
        ``outlier_px`` of its refitted projection (an alias may explain a detection the
        current labels leave out). Returns ``(margins (B,), markers (B,))``.
        """
        B = len(fit.det)
        out = np.full(B, np.inf)
        count = np.zeros(B, dtype=np.int64)
        A = len(self._aliases)
        if not A or not len(uv):
            return out, count
        P = self._markers(idx, sc)
        cur, _ = self._costs(P, fit.R, fit.t, fit.det, uv, logp)
        perms = np.array(self._aliases)  # (A, m): type j takes the detection of type a[j]
        det_a = fit.det[:, perms]  # (B, A, m)
        usable = ((fit.det >= 0).sum(1) >= self.config.min_markers)[:, None] & (
            (det_a >= 0).sum(-1) >= 4
        )  # (B, A)
        kb, ka = np.nonzero(usable)
        if not len(kb):
            return out, count
        Ra = np.array([self._alias_motion[int(i)][a][0] for i, a in zip(idx[kb], ka, strict=True)])
        ta = np.array([self._alias_motion[int(i)][a][1] for i, a in zip(idx[kb], ka, strict=True)])
        R0 = fit.R[kb] @ Ra
        t0 = np.einsum("bij,bj->bi", fit.R[kb], ta) + fit.t[kb]
        D = det_a[kb, ka]  # (Q, m)
        xy = pixels_to_normalized(uv, self.carm)[np.maximum(D, 0)]
        res = refine_poses(
            R0,
            t0,
            P[kb],
            xy,
            weights=(D >= 0).astype(float),
            focal=tuple(float(f) for f in self.carm.f_px),
            options=_LM_ALIAS,
        )
        proj = self._project(res.R, res.t, P[kb])
        free = np.ones(len(uv), bool)
        free[fit.det[fit.det >= 0]] = False
        if free.any():  # markers without a detection take the nearest free one
            fd = np.flatnonzero(free)
            d2 = np.sum((proj[:, :, None] - uv[fd][None, None]) ** 2, axis=-1)  # (Q, m, F)
            near = np.argmin(d2, axis=-1)
            hit = (D < 0) & (
                np.take_along_axis(d2, near[..., None], -1)[..., 0]
                <= self.config.alternative_gate_px**2
            )
            D = np.where(hit, fd[near], D)
        Rq, tq = res.R, res.t
        grown = np.flatnonzero((D >= 0).sum(1) > (det_a[kb, ka] >= 0).sum(1))
        if len(grown):  # refit the relabellings that found another marker, with it
            Rg, tg, _, _ = self._refit(Rq[grown], tq[grown], P[kb][grown], D[grown], uv, _LM)
            Rq, tq = Rq.copy(), tq.copy()
            Rq[grown], tq[grown] = Rg, tg
        cost, _ = self._costs(P[kb], Rq, tq, D, uv, logp)
        # the refitted pose's projections were used for the costs of the kept markers
        inc = cost - cur[kb]
        for q in np.argsort(-inc):  # smallest last wins
            k = kb[q]
            if np.isfinite(inc[q]) and inc[q] <= out[k]:
                out[k] = inc[q]
                count[k] = int((D[q] >= 0).sum())
        return out, count

    #: Cost of a marker left unassigned (chi-square units), for alias comparisons.
    _missing_cost = 20.0

    def _chain_check(self, idx, fit: _Fit, found, sc, uv) -> tuple[bool, str, dict]:
        """The chain offset: ``(verified, why not, regained)``.

        A virtual segment is predicted one design spacing beyond each end of the found
        chain (the end's rotation, its centre moved along its axis) and matched with the
        unused detections. Beyond an end of the design, a pattern found there means the
        labels are shifted (why starts "a marker pattern beyond"); inside the design it is
        a lost segment found again (``regained``: index -> ``(R, t)``). The offset is
        verified when both end segments of the design are found and no pattern lies
        beyond them.
        """
        n = self._n
        rows = [k for k in range(len(idx)) if found[k]]
        if not rows:
            return False, "no segment found", {}
        lo_k = min(rows, key=lambda k: idx[k])
        hi_k = max(rows, key=lambda k: idx[k])
        used = np.zeros(len(uv), bool)
        used[fit.det[fit.det >= 0]] = True
        cz = np.array([seg.center_height_mm for seg in self.design.segments])
        default = (
            float(np.mean(self._spacing)) if n > 1 else float(self.design.segments[0].height_mm)
        )
        virt_R, virt_t, virt_i, virt_k = [], [], [], []
        for k, step in ((lo_k, -1), (hi_k, 1)):
            i, j = int(idx[k]), int(idx[k]) + step
            spacing = abs(cz[j] - cz[i]) if 0 <= j < n else default
            virt_R.append(fit.R[k])
            virt_t.append(fit.t[k] + step * spacing * fit.R[k][:, 2])
            virt_i.append(j)
            virt_k.append(k)
        vs = np.array([sc[k] for k in virt_k])
        P = self._markers(np.array([int(idx[k]) for k in virt_k]), vs)
        Rv, tv = np.array(virt_R), np.array(virt_t)
        det = self._associate(self._project(Rv, tv, P), uv, self.config.end_gate_px, used)
        R2, t2, _, rms = self._refit(Rv, tv, P, det, uv)
        regained = {}
        for q, j in enumerate(virt_i):
            if not (np.isfinite(rms[q]) and rms[q] <= self.config.end_fit_rms_px):
                continue
            if 0 <= j < n:
                regained[j] = (R2[q], t2[q])
                continue
            side = "distal" if j < 0 else "proximal"
            return (
                False,
                f"a marker pattern beyond the {side} end (RMS {rms[q]:.1f} px): "
                "the chain is shifted by one segment",
                {},
            )
        if int(idx[lo_k]) != 0 or int(idx[hi_k]) != n - 1:
            end = 0 if int(idx[lo_k]) != 0 else n - 1
            return False, f"end segment {end} not found: the chain offset is not verified", regained
        return True, "", regained

    def _try_lock(self, uv, cold: Classification, logp) -> _Tracked:
        """Verify ``cold``'s labels; lock on them when they pass (statuses: not yet ok)."""
        cfg = self.config
        idx = np.array(
            [
                s.index
                for s in cold.segments
                if s.status in _POSED and np.isfinite(s.R).all() and np.isfinite(s.t).all()
            ],
            dtype=np.int64,
        )
        cold_result = _Tracked(cold, (), False, "", False)
        need = max(1, math.ceil(cfg.lock_min_fraction * self._n))
        if not cold.chain_offset_unique or len(idx) < need:
            return cold_result
        R = np.array([cold.segments[i].R for i in idx])
        t = np.array([cold.segments[i].t for i in idx])
        sc = np.ones(len(idx))
        fit, local = self._local_search(idx, self._fit(idx, R, t, sc, uv), sc, uv, logp)
        verdict = self._verify(idx, fit, local, R, t, sc, uv, logp, locking=True)
        if verdict.release or not verdict.chain_verified:
            return cold_result
        self.state = TrackState(
            locked=True,
            frame=self.state.frame,
            locked_frames=0,
            tracks=self._tracks_from(verdict.classification, None, None),
        )
        # the locking frame reports the cold statuses, capped: a lock is first confirmed
        segs = tuple(
            replace(s, status=SegmentStatus.AMBIGUOUS, confidence=cap_ambiguous(s.confidence))
            if s.status == SegmentStatus.OK and cfg.confirm_frames > 0
            else s
            for s in verdict.classification.segments
        )
        return replace(verdict, classification=replace(verdict.classification, segments=segs))

    def _disagrees(self, tracked: Classification, cold: Classification) -> str:
        """Why a determined cold classification contradicts the tracked labels ("" if not)."""
        if not cold.chain_offset_unique:
            return ""
        moved = []
        for s in tracked.segments:
            if s.status not in _POSED:
                continue
            mine = set(int(d) for d in s.detections if d >= 0)
            best, best_j = 0, -1
            for c in cold.segments:
                if c.status not in _POSED:
                    continue
                ov = len(mine & set(int(d) for d in c.detections if d >= 0))
                if ov > best:
                    best, best_j = ov, c.index
            if best >= 3 and best_j != s.index:
                moved.append(s.index)
        posed = sum(s.status in _POSED for s in tracked.segments)
        if moved and 2 * len(moved) >= posed:
            return "a cold re-classification places the tracked segments at other indices"
        return ""


@dataclass(frozen=True)
class _Tracked:
    """The tracker's verdict on one frame (internal)."""

    classification: Classification | None
    evidence: tuple[SegmentEvidence, ...]
    chain_verified: bool
    release: str
    rms_jump: bool
    regained: dict = field(default_factory=dict)

    @staticmethod
    def released(why: str) -> _Tracked:
        return _Tracked(None, (), False, why, False)


def _rigid_alias(P: np.ndarray, alias: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(Ra (3, 3), ta (3,))`` with ``P[alias[j]] ~ Ra P[j] + ta`` on the best ``m - 1`` markers.

    The rigid motion of the segment frame under which the relabelled pattern lands on the
    pattern (Kabsch on every choice of one marker left out, the best kept).
    """
    m = len(P)
    best = (np.inf, np.eye(3), np.zeros(3))
    for drop in range(m):
        k = [j for j in range(m) if j != drop]
        A, Bm = P[k], P[alias[k]]
        ca, cb = A.mean(0), Bm.mean(0)
        U, _, Vt = np.linalg.svd((Bm - cb).T @ (A - ca))
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
        Ra = U @ D @ Vt
        r = float(np.sum(((A - ca) @ Ra.T - (Bm - cb)) ** 2))
        if r < best[0]:
            best = (r, Ra, cb - Ra @ ca)
    return best[1], best[2]


def _failed(index: int, m: int, reason: str) -> SegmentAssignment:
    nan3 = np.full(3, np.nan)
    return SegmentAssignment(
        index=index,
        detections=np.full(m, -1, dtype=np.int64),
        status=SegmentStatus.FAILED,
        confidence=0.0,
        R=np.full((3, 3), np.nan),
        t=nan3,
        reprojection_rms_px=float("nan"),
        n_markers=0,
        margin=0.0,
        reason=f"tracked: {reason}",
    )
