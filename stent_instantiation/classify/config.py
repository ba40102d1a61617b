"""The classifier's settings (:class:`ClassifierConfig`) and its input error.

Every threshold and search size of :func:`~stent_instantiation.classify.classify_markers`
lives here, with its unit; the pipeline and the ``segment_pose`` node set them by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from stent_instantiation.errors import StentInstantiationError


class ClassificationError(StentInstantiationError):
    """Bad input to :func:`~stent_instantiation.classify.classify_markers`.

    Raised for wrong shapes, non-finite values, labels out of range, a (segment, type)
    given to two detections, and invalid :class:`ClassifierConfig` fields.
    """


@dataclass(frozen=True)
class ClassifierConfig:
    """Thresholds and search sizes of ``classify_markers`` (pixels, mm, degrees).

    Attributes:
        noise_px: standard deviation of detected centres assumed by the costs (px).
        drift_axial_mm: standard deviation of a marker's drift along the segment axis
            assumed by the costs (mm; the ``"paper"`` deployment preset draws 0.25-0.75).
        drift_circ_deg: standard deviation of a marker's drift around the segment axis,
            as an angle (deg; the ``"paper"`` preset draws 1.5-3.5), an arc of
            ``radius x angle`` on the design's mean marker radius.
        drift_mm: an isotropic drift per surface direction added to the two above (mm;
            the model of earlier versions, which assumed 1.25 alone).
        drift_check_chi2: a cold frame whose chosen chain's reduced chi-square under
            this noise model (:func:`~.drift_check.frame_chi2`) exceeds this is
            classified again with the wider model ``wide_drift_mm`` (inf: never).
        wide_drift_mm: the isotropic drift (mm) the wider model adds.
        gate_px: radius around a predicted marker (after the common-shift correction)
            within which detections are candidates for it (px).
        shift_gate_px: largest common shift of a predicted segment accepted (px).
        missing_cost: cost of leaving one marker type of a segment unassigned.
        duplicate_cost: cost of one detection explaining two markers (a merge).
        seed_window: detections (the anchor included) searched for a seed at each end.
        seeds_per_end: seed hypotheses tried from each end.
        seed_anchors: detections at each end of the cloud that seeds start from (the
            most extreme ones; with evidence, those of marker-like evidence first).
        anchor_max_evidence: a detection whose smallest evidence cost (shape, score)
            exceeds this is passed over as an anchor while others are left.
        beam_width: chains kept after the first growth step (ranked by the seed's cost
            plus its best neighbour's) and grown to full length.
        seed_fits: seed sets (best affine-dependency residuals) given a pose fit.
        seed_affine_sigma: gate on the affine-dependency residual of seed sets, in
            units of the residual's standard deviation.
        seed_scale_sigma: prior standard deviation of log(scale) of a seed about the
            isocenter magnification.
        growth_swing_sigma_deg: continuity prior between neighbouring segments: tilt of
            the axis (bending in the gap plus the error of a segment's rotation).
        growth_twist_sigma_deg: continuity prior: rotation about the axis (twist).
        growth_centre_sigma_px: continuity prior: image position of the segment centre.
        growth_scale_sigma: continuity prior: log image scale.
        gap_compression: assumed deployed/design gap length when predicting neighbours.
        refine_passes: passes of re-matching around the chosen chain and its neighbours'
            predictions (each followed by the chain DP).
        warm_refine_passes: the same for warm starts (0: match around the previous
            frame's poses only).
        enum_passes: passes of exhaustive local search around the chosen chain (every
            combination of each marker's ``enum_nearest`` nearest detections, or
            missing), each followed by the chain DP; ``enum_keep`` best kept per pose.
        warm_enum_passes: the same for warm starts.
        enum_nearest: candidate detections per marker type in the exhaustive search.
        enum_keep: assignments kept per searched pose in the exhaustive search.
        depth_prior_weight: weight (in segments) of the isocenter magnification in the
            depth given to predicted segments (one segment's image scale is biased by
            radial compression and uncertain by 10-20 %).
        accept_cost: largest cost of a segment accepted while growing a chain.
        missing_segment_cost: cost of a segment the chain leaves unexplained.
        shared_detection_cost: cost of one detection explaining markers of two
            neighbouring segments.
        warm_min_fraction: warm start falls back to a cold start when fewer segments
            than this fraction are found from the previous frame's poses.
        ambiguity_margin: a segment whose second-best assignment costs less than this
            much more than the best is ``ambiguous``.
        ok_needs_neighbours: a segment is ``ok`` only inside a run of three segments
            that are ``ok`` on their own margins (wrong assignments come in runs along
            the chain).
        head_prior: use the anatomical prior that a segment's axis (distal to proximal)
            points toward the patient's head (aortic and iliac grafts are deployed
            proximal end cranial); the head direction comes from the C-arm angles. It
            removes the "pattern read backwards" alias of symmetric-looking patterns.
        head_max_angle_deg: axes up to this angle from the head direction cost nothing.
        head_sigma_deg: beyond it, cost ((angle - max) / sigma)².
        shape_weight: weight of the shape evidence (``shape_probs``) in the costs: a
            detection taken as type ``k`` costs ``-shape_weight log(K p(shape of k))``
            (0: ignore shapes).
        shape_max_cost: the largest shape cost of one detection (before the weight).
        score_weight: weight of the detection-score evidence (``scores``): a detection
            costs ``-score_weight (logit s - logit s_ref)`` (0: ignore scores).
        score_max_cost: the largest score cost (or reward) of one detection.
        calibrated: the status ``ok`` and the confidence come from the calibration
            model (:mod:`~stent_instantiation.classify.calibration`): ``ok`` iff the
            estimated probability that the segment is right is at least
            ``ok_probability``; False: the margin rule of earlier versions.
        ok_probability: the calibrated probability threshold of ``ok`` (None: the
            calibration table's, chosen for <= 0.1 % wrong ``ok`` on its fitting set).
        fail_probability: in a frame the drift check classified with the wide drift
            model, a posed segment whose calibrated probability of being right is below
            this is ``failed``, not ``ambiguous`` (the wide model finds patterns in frames
            of noise; nothing almost surely wrong is published, even with
            ``publish_ambiguous``). 0 turns it off.
        ok_rms_px: largest RPnP reprojection RMS (px) of an ``ok`` segment.
        max_rms_px: largest RMS of any pose; above it the segment is ``failed``.
        pose_solver: ``"rpnp"`` (batched RPnP, refined) or ``"gauss_newton"`` (refine
            the weak-perspective fit directly) for cold starts.
        warm_pose_solver: the same choice for warm starts (default Gauss-Newton from the
            previous pose: the same minimum as refined RPnP, without its fixed cost).
        gauss_newton_iterations: iterations of the Gauss-Newton pose solver.
        shift_agree_fraction: two markers of a predicted segment agree on its common
            image shift when their offsets to their nearest detections differ by less
            than this fraction of ``gate_px``; the largest agreeing group sets the shift.
        similarity_nearest_ratio: the in-plane similarity correction of a predicted
            segment uses the markers whose nearest detection (within ``gate_px``) is at
            least this many times closer than their second nearest (a distance ratio;
            2 means squared distances 4 times smaller).
        similarity_min_scale: smallest image scale factor of that in-plane similarity
            accepted (a smaller one is not applied).
        similarity_max_scale: largest image scale factor of that similarity accepted.
        similarity_max_rotation_rad: largest in-plane rotation of that similarity
            accepted (radians).

    Raises:
        ClassificationError: a field out of its range (names the field and the value).
    """

    noise_px: float = 1.0
    drift_axial_mm: float = 0.5
    drift_circ_deg: float = 2.5
    drift_mm: float = 0.0
    drift_check_chi2: float = 1.2
    wide_drift_mm: float = 1.25
    gate_px: float = 12.0
    shift_gate_px: float = 25.0
    missing_cost: float = 20.0
    duplicate_cost: float = 8.0
    seed_window: int = 8
    seeds_per_end: int = 8
    seed_anchors: int = 2
    anchor_max_evidence: float = 1.5
    beam_width: int = 4
    seed_fits: int = 96
    seed_affine_sigma: float = 4.0
    seed_scale_sigma: float = 0.2
    growth_swing_sigma_deg: float = 15.0
    growth_twist_sigma_deg: float = 10.0
    growth_centre_sigma_px: float = 8.0
    growth_scale_sigma: float = 0.15
    gap_compression: float = 0.85
    refine_passes: int = 1
    warm_refine_passes: int = 0
    enum_passes: int = 1
    warm_enum_passes: int = 0
    enum_nearest: int = 3
    enum_keep: int = 24
    depth_prior_weight: float = 4.0
    accept_cost: float = 60.0
    missing_segment_cost: float = 80.0
    shared_detection_cost: float = 20.0
    warm_min_fraction: float = 0.5
    ambiguity_margin: float = 14.0
    ok_needs_neighbours: bool = True
    head_prior: bool = True
    head_max_angle_deg: float = 80.0
    head_sigma_deg: float = 10.0
    shape_weight: float = 1.0
    shape_max_cost: float = 8.0
    score_weight: float = 1.0
    score_max_cost: float = 3.0
    calibrated: bool = True
    ok_probability: float | None = None
    fail_probability: float = 0.01
    ok_rms_px: float = 4.0
    max_rms_px: float = 8.0
    pose_solver: str = "rpnp"
    warm_pose_solver: str = "gauss_newton"
    gauss_newton_iterations: int = 4
    shift_agree_fraction: float = 0.4
    similarity_nearest_ratio: float = 2.0
    similarity_min_scale: float = 0.8
    similarity_max_scale: float = 1.25
    similarity_max_rotation_rad: float = 0.5

    def __post_init__(self) -> None:
        self._check_floats()
        self._check_ints()
        if not 0.0 <= self.warm_min_fraction <= 1.0:
            raise ClassificationError(
                "ClassifierConfig.warm_min_fraction must be in [0, 1], got "
                f"{self.warm_min_fraction!r}"
            )
        self._check_choices()

    def _check_floats(self) -> None:
        """Raise on a real-valued field out of range."""
        positive = (
            "noise_px",
            "gate_px",
            "shift_gate_px",
            "shift_agree_fraction",
            "similarity_nearest_ratio",
            "similarity_min_scale",
            "similarity_max_scale",
            "similarity_max_rotation_rad",
            "missing_cost",
            "duplicate_cost",
            "seed_affine_sigma",
            "seed_scale_sigma",
            "growth_swing_sigma_deg",
            "growth_twist_sigma_deg",
            "growth_centre_sigma_px",
            "growth_scale_sigma",
            "gap_compression",
            "depth_prior_weight",
            "accept_cost",
            "missing_segment_cost",
            "shared_detection_cost",
            "ambiguity_margin",
            "head_max_angle_deg",
            "head_sigma_deg",
            "ok_rms_px",
            "max_rms_px",
            "anchor_max_evidence",
            "shape_max_cost",
            "score_max_cost",
        )
        for key in positive:
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ClassificationError(f"ClassifierConfig.{key} must be > 0, got {value!r}")
        if not (
            isinstance(self.drift_check_chi2, (int, float))
            and not math.isnan(self.drift_check_chi2)
            and self.drift_check_chi2 > 0
        ):
            raise ClassificationError(
                f"ClassifierConfig.drift_check_chi2 must be > 0 (inf: no check), got "
                f"{self.drift_check_chi2!r}"
            )
        for key in (
            "drift_mm",
            "wide_drift_mm",
            "drift_axial_mm",
            "drift_circ_deg",
            "shape_weight",
            "score_weight",
        ):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ClassificationError(f"ClassifierConfig.{key} must be >= 0, got {value!r}")
        if self.ok_probability is not None and not (
            isinstance(self.ok_probability, (int, float)) and 0.0 < self.ok_probability < 1.0
        ):
            raise ClassificationError(
                f"ClassifierConfig.ok_probability must be None or in (0, 1), got "
                f"{self.ok_probability!r}"
            )
        if not (
            isinstance(self.fail_probability, (int, float))
            and 0.0 <= self.fail_probability < (self.ok_probability or 1.0)
        ):
            raise ClassificationError(
                f"ClassifierConfig.fail_probability must be in [0, ok_probability), got "
                f"{self.fail_probability!r}"
            )
        if not self.similarity_min_scale < self.similarity_max_scale:
            raise ClassificationError(
                "ClassifierConfig.similarity_min_scale must be < similarity_max_scale, got "
                f"{self.similarity_min_scale!r} and {self.similarity_max_scale!r}"
            )

    def _check_ints(self) -> None:
        """Raise on a count field that is not an int or is below its minimum."""
        for key, low in (
            ("seeds_per_end", 1),
            ("seed_anchors", 1),
            ("seed_fits", 1),
            ("beam_width", 1),
            ("refine_passes", 0),
            ("warm_refine_passes", 0),
            ("enum_passes", 0),
            ("warm_enum_passes", 0),
            ("enum_nearest", 1),
            ("enum_keep", 1),
        ):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ClassificationError(
                    f"ClassifierConfig.{key} must be an int >= {low}, got {value!r}"
                )
        if not isinstance(self.seed_window, int) or self.seed_window < 4:
            raise ClassificationError(
                f"ClassifierConfig.seed_window must be an int >= 4, got {self.seed_window!r}"
            )
        if not isinstance(self.gauss_newton_iterations, int) or self.gauss_newton_iterations < 1:
            raise ClassificationError(
                "ClassifierConfig.gauss_newton_iterations must be an int >= 1, got "
                f"{self.gauss_newton_iterations!r}"
            )

    def _check_choices(self) -> None:
        """Raise on an unknown pose solver name."""
        for key in ("pose_solver", "warm_pose_solver"):
            if getattr(self, key) not in ("rpnp", "gauss_newton"):
                raise ClassificationError(
                    f"ClassifierConfig.{key} must be 'rpnp' or 'gauss_newton', got "
                    f"{getattr(self, key)!r}"
                )
