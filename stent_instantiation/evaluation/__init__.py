"""Offline evaluation: the paper's protocol, the detector's held-out set, run comparison.

Owns metrics, the evaluation protocols and their reports (JSON, Markdown, plots):

- ``protocol``: the paper's protocol on the simulator (presets, frames solved in the
  manual and automatic modes, :func:`run_evaluation` behind ``stent-instantiation
  evaluate``);
- ``metrics``: its measures per frame (:class:`FrameResult`) and per design;
- ``report``: its ``evaluation.json``, ``evaluation.md`` and plots;
- ``detection``: the marker detectors on a held-out simulated set
  (``python -m stent_instantiation.evaluation.detection``);
- ``detection_metrics``: its measures (IoU, recall and precision within 1 mm, centre
  error, false positives, latency);
- ``calibration_fit``: the classifier's confidence model fitted on simulated frames
  disjoint from the protocol's (``python -m stent_instantiation.evaluation.calibration_fit
  --write`` writes ``classify/calibration_table.py``);
- ``streams``: simulated streams solved frame by frame through the stream tracker
  (``stent-instantiation evaluate --streams N``, docs/tracking.md);
- ``drift_calibration``: the true-pose angle floor per graft and drift preset against the
  paper's measured errors (``python -m stent_instantiation.evaluation.drift_calibration``);
- ``compare``: two protocol runs compared frame by frame
  (``python -m stent_instantiation.evaluation.compare``);
- ``graft_views``: the instantiated graft seen from two viewpoints, coloured by its
  distance to the ground truth, with the centreline and the target paths (``make demo``);
- ``status_strip``: the per-frame strip of segment statuses (``make demo``).

May import: every core package, ``sim``, matplotlib. Never imports ROS; nothing on the
frame path imports it.

The public names are loaded on first use, so ``python -m`` on a module of this package
does not import it twice (and ``import stent_instantiation.evaluation`` stays light).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from stent_instantiation.lazy_exports import lazy_exports

#: Public name -> the module that defines it (imported lazily, PEP 562).
_PUBLIC = {
    "PRESETS": "stent_instantiation.evaluation.protocol",
    "EvaluationPreset": "stent_instantiation.evaluation.protocol",
    "evaluate": "stent_instantiation.evaluation.protocol",
    "run_evaluation": "stent_instantiation.evaluation.protocol",
    "MODES": "stent_instantiation.evaluation.metrics",
    "FrameResult": "stent_instantiation.evaluation.metrics",
    "per_design": "stent_instantiation.evaluation.metrics",
    "summary_table": "stent_instantiation.evaluation.report",
    "write_evaluation": "stent_instantiation.evaluation.report",
    "DETECTOR_KINDS": "stent_instantiation.evaluation.detection",
    "evaluate_detector": "stent_instantiation.evaluation.detection",
    "heldout_frames": "stent_instantiation.evaluation.detection",
    "make_detector": "stent_instantiation.evaluation.detection",
}

__all__ = [
    "DETECTOR_KINDS",
    "MODES",
    "PRESETS",
    "EvaluationPreset",
    "FrameResult",
    "evaluate",
    "evaluate_detector",
    "heldout_frames",
    "make_detector",
    "per_design",
    "run_evaluation",
    "summary_table",
    "write_evaluation",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from stent_instantiation.evaluation.detection import (
        DETECTOR_KINDS,
        evaluate_detector,
        heldout_frames,
        make_detector,
    )
    from stent_instantiation.evaluation.metrics import MODES, FrameResult, per_design
    from stent_instantiation.evaluation.protocol import (
        PRESETS,
        EvaluationPreset,
        evaluate,
        run_evaluation,
    )
    from stent_instantiation.evaluation.report import summary_table, write_evaluation

__getattr__, __dir__ = lazy_exports(__name__, _PUBLIC)
