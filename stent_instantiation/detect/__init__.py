"""Stage 1 of the frame path: marker detection in a fluoroscopy frame.

Owns the frame normalisation, the onnxruntime Focal U-Net and the classical detector, and
the sub-pixel marker centres they return (:class:`Detections`). Modules, in the order a
frame meets them:

- ``preprocessing``: input checks, polarity, normalisation, the network's input;
- ``resampling``: the detector's pixel size, resampling to it and back;
- ``onnx_backend``: :class:`MarkerDetector` (onnxruntime session, metadata, network run);
- ``classical``: :class:`ClassicalDetector` (top-hat filters, the fallback);
- ``components``: connected components to centres, areas and scores, the counting and
  splitting rules (:func:`extract_markers`);
- ``results``: :class:`Detections`;
- ``workspace``: the arrays a detector reuses from frame to frame;
- ``loading``: a detector by name (:func:`load_detector`), one image file
  (:func:`detect_file`).

Image files are read by :mod:`stent_instantiation.io.images`, a model file's metadata by
:mod:`stent_instantiation.io.onnx_model`.

May import: ``geometry``, ``io``, ``errors``, numpy, OpenCV, onnxruntime. Never imports
``classify``, ``pose``, ``shape``, ROS or torch.
"""

from stent_instantiation.detect.classical import ClassicalDetector
from stent_instantiation.detect.components import (
    ExtractOptions,
    component_weights,
    extract_markers,
)
from stent_instantiation.detect.loading import detect_file, load_detector
from stent_instantiation.detect.onnx_backend import (
    SHAPES_MODEL_PATH,
    MarkerDetector,
    component_shape_probs,
    make_session,
    pixel_shape_logits,
)
from stent_instantiation.detect.preprocessing import (
    NORMALIZATION_ID,
    POLARITIES,
    check_polarity,
    local_background,
    network_input,
    normalize_image,
    validate_image,
)
from stent_instantiation.detect.resampling import DEFAULT_MM_PER_PX, mm_per_px_at_isocenter
from stent_instantiation.detect.results import Detections
from stent_instantiation.errors import DetectionError
from stent_instantiation.io.resources import DEFAULT_MODEL_PATH

__all__ = [
    "DEFAULT_MM_PER_PX",
    "DEFAULT_MODEL_PATH",
    "NORMALIZATION_ID",
    "POLARITIES",
    "SHAPES_MODEL_PATH",
    "ClassicalDetector",
    "DetectionError",
    "Detections",
    "ExtractOptions",
    "MarkerDetector",
    "check_polarity",
    "component_shape_probs",
    "component_weights",
    "detect_file",
    "extract_markers",
    "load_detector",
    "local_background",
    "make_session",
    "mm_per_px_at_isocenter",
    "network_input",
    "normalize_image",
    "pixel_shape_logits",
    "validate_image",
]
