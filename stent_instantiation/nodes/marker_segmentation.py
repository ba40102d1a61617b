"""``marker_segmentation``: the Focal U-Net (ONNX) on each normalised frame.

Subscribes ``stent/image`` (32FC1 from ``fluoro_ingest``; any encoding the adapters
read works), runs :class:`stent_instantiation.detect.MarkerDetector` (or the classical
detector) and publishes the sub-pixel marker centres with their scores on
``stent/markers_2d`` (sensor_msgs/PointCloud2; ``segment`` and ``type`` unknown, -1),
stamped with the image's stamp, in the image's frame (``source_frame`` when it has
none). A frame with fewer than ``min_markers`` markers is reported on ``/diagnostics``
and publishes nothing.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from sensor_msgs.msg import Image, PointCloud2

from msg_adapters import MarkerDetections, markers_to_cloud, msg_to_image
from stent_instantiation.detect import ClassicalDetector, MarkerDetector
from stent_instantiation.nodes.carm_source import CArmSource
from stent_instantiation.nodes.pipeline_node import (
    RELIABLE_QOS,
    FrameRejectedError,
    Param,
    PipelineNode,
    carm_file_param,
)

PARAMS = (
    carm_file_param("pixel size at the isocentre"),
    Param(
        "detector",
        "onnx",
        "marker detector",
        choices=("onnx", "classical"),
    ),
    Param("model_path", "", "ONNX model file ('' = the shipped Focal U-Net)"),
    Param(
        "shape_classifier",
        "",
        "per-detection shape probabilities for shape-coded designs: '' none, 'default' the "
        "shipped patch classifier (models/marker_shape_classifier.onnx), or an ONNX file",
    ),
    Param(
        "threshold",
        0.0,
        "probability threshold of the components that become markers (0 = the model's own)",
        bounds=(0.0, 1.0),
    ),
    Param(
        "resample",
        True,
        "detect at the detector's own pixel size when the C-arm's differs by more than 1.2 x "
        "(a 1024 x 1024 frame of the shipped panel runs at 512 x 512)",
    ),
    Param("intra_op_threads", 2, "onnxruntime intra-op threads", bounds=(1, 64), read_only=True),
    Param(
        "onnx_spinning",
        False,
        "let idle onnxruntime threads busy-wait (faster alone, slower in a shared process)",
        read_only=True,
    ),
    Param("min_markers", 4, "fewer markers than this: no output, a diagnostic", bounds=(0, 1000)),
    Param(
        "max_markers",
        200,
        "more markers than this: no output, a diagnostic (a noise-only frame or the wrong "
        "marker_polarity; 0 = no limit)",
        bounds=(0, 100000),
    ),
)


class MarkerSegmentationNode(PipelineNode):
    """The segmentation node (module docstring)."""

    DIAGNOSTIC_TASK = "marker detection"

    def __init__(self, **kwargs: Any) -> None:
        self._detector: MarkerDetector | ClassicalDetector | None = None
        self._fallback = False
        self._last_count = 0
        super().__init__("marker_segmentation", PARAMS, **kwargs)

    def configure(self) -> None:
        """Load the C-arm and the detector (the ONNX model); create the topics."""
        self.carm_source = CArmSource(self)
        # At start-up a missing model falls back to the classical detector, loudly (log
        # and a WARN diagnostic); a run-time change to a missing model is refused instead.
        self._detector = self._make_detector(
            self.param("detector"),
            self.param("model_path"),
            self.param("threshold"),
            self.param("resample"),
            True,
            self.param("shape_classifier"),
        )
        self._fallback = self.param("detector") == "onnx" and isinstance(
            self._detector, ClassicalDetector
        )
        if self._fallback:
            self.get_logger().warning(
                "marker model not found: using the classical detector (less accurate)"
            )
        self._pub = self.output(PointCloud2, "stent/markers_2d", RELIABLE_QOS)
        self.subscribe(Image, "stent/image", self._on_image, RELIABLE_QOS)

    def release(self) -> None:
        """Drop the detector (the model's session)."""
        self._detector = None

    def _make_detector(
        self,
        kind: str,
        model_path: str,
        threshold: float,
        resample: bool,
        fallback: bool = False,
        shape_classifier: str = "",
    ) -> MarkerDetector | ClassicalDetector:
        if kind == "classical":
            return ClassicalDetector(resample=resample)
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # logged by the caller
            det = MarkerDetector.load(
                model_path or None,
                intra_op_threads=self.param("intra_op_threads"),
                fallback=fallback,
                allow_spinning=self.param("onnx_spinning"),
                resample=resample,
                shape_classifier=shape_classifier or None,
            )
        if threshold > 0 and isinstance(det, MarkerDetector):
            det.detection_threshold = float(threshold)
        return det

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        """Load a new C-arm file, or a new detector (the running one stays on failure)."""
        if "carm_file" in values:
            self.carm_source.set_file(values["carm_file"])
        keys = ("detector", "model_path", "threshold", "shape_classifier")
        if any(k in values for k in keys):
            new = {k: values.get(k, self.param(k)) for k in keys}
            # Loading first: a bad model path is refused and the running detector stays.
            self._detector = self._make_detector(
                new["detector"],
                new["model_path"],
                new["threshold"],
                values.get("resample", self.param("resample")),
                shape_classifier=new["shape_classifier"],
            )
            self._fallback = False
        elif "resample" in values:
            self._detector.resample = bool(values["resample"])

    def diagnostic_values(self) -> dict[str, Any]:
        """The detector class and model, the last frame's marker count, the fallback flag."""
        return {
            "detector": type(self._detector).__name__ if self._detector is not None else "",
            "model": str(getattr(self._detector, "model_path", "") or ""),
            "markers_last_frame": self._last_count,
            "fallback_to_classical": self._fallback,
        }

    def _on_image(self, msg: Image) -> None:
        self.run_frame(msg.header.stamp, lambda: self._process(msg))

    def _process(self, msg: Image) -> bool:
        try:
            image = msg_to_image(msg)
        except Exception as exc:
            raise FrameRejectedError(str(exc)) from exc
        det = self._detector.detect(image, self.carm_source.carm_at(msg.header.stamp))
        for stage, ms in det.timings_ms.items():
            self.stats.add_latency(f"detect_{stage}", ms)
        self._last_count = len(det)
        if len(det) < self.param("min_markers"):
            raise FrameRejectedError(
                f"{len(det)} markers found, fewer than min_markers = {self.param('min_markers')}"
            )
        limit = self.param("max_markers")
        if limit and len(det) > limit:
            raise FrameRejectedError(
                f"{len(det)} markers found, more than max_markers = {limit}: not a marker "
                "image (noise only? the wrong marker_polarity?)"
            )
        cloud = markers_to_cloud(
            # shape_probs (N, K): a shape-coded detector's per-detection shape likelihoods
            MarkerDetections(det.uv, score=det.score, shape_probs=_shape_probs(det)),
            msg.header.stamp,
            self.source_frame_of(msg.header.frame_id),
        )
        self._pub.publish(cloud)
        return True


def _shape_probs(det: Any) -> Any:
    """The detections' ``(N, K)`` shape probabilities, None when the detector gives none."""
    probs = getattr(det, "shape_probs", None)
    if probs is None:
        return None
    probs = np.asarray(probs, dtype=float)
    return probs if probs.ndim == 2 and len(probs) == len(det.uv) else None
