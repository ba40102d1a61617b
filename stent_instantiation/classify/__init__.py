"""Stage 2 of the frame path: detected 2D marker centres -> (segment, marker type).

Owns the automatic marker classification with its status and confidence: the settings
(``config``), the result types (``results``), the design's pattern tables
(``pattern``), the weak-perspective fit (``weak_perspective``) and cost terms
(``costs``), matching (``matching``), seeds (``seeds``), chain growth (``chains``), the
candidate pools and the chain DP (``pools``, ``chain_dp``), the choice per segment
(``selection``), the final poses (``poses``) and the result's statuses (``assembly``,
with the confidence model ``calibration`` and its coefficients ``calibration_table``);
``classifier`` holds the entry point :func:`classify_markers` with its cold, warm and
known-label paths and the drift check (``drift_check``: a frame whose residuals exceed
the noise model is classified again with a wider one), and ``tracking`` the stream
tracker (:class:`~.tracking.StreamTracker`, docs/tracking.md) that locks on and
re-verifies a stream frame by frame. Before it, ``noise_frame`` refuses a frame whose
detections look like noise and ``isolated_detections`` leaves out detections too far
from any others to be markers (both called by
:func:`stent_instantiation.pipeline.classify_frame`). Only the names in ``__all__`` are
public; the underscored names of the modules are this package's internals.

May import: ``geometry``, ``pose``, ``errors``, ``stopwatch``, numpy, scipy. Never
imports ``detect``, ``shape``, ``evaluation``, ``sim`` or ROS.
"""

from stent_instantiation.classify.classifier import classify_markers
from stent_instantiation.classify.config import ClassificationError, ClassifierConfig
from stent_instantiation.classify.results import Classification, SegmentAssignment

__all__ = [
    "Classification",
    "ClassificationError",
    "ClassifierConfig",
    "SegmentAssignment",
    "classify_markers",
]
