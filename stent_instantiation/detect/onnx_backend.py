"""The Focal U-Net marker detector, run by onnxruntime: :class:`MarkerDetector`.

Pipeline of :meth:`MarkerDetector.detect` (numpy, OpenCV and onnxruntime only; no torch):

1. The frame checked, normalised and, at another pixel size, resampled; the network's
   input built (:mod:`.preprocessing`, :mod:`.resampling`).
2. Padding (edge replication) to a multiple of the network stride, one onnxruntime run
   (the sigmoid is inside the model), crop back: ``probability (H, W)`` and the marker
   ``density (H, W)`` (:meth:`MarkerDetector.predict`).
3. ``mask = probability > threshold`` (the marker mask, what the IoU is measured on);
   the markers come from the components of ``probability > detection_threshold`` (both
   thresholds and the counting rule are in the model's metadata, chosen on validation
   frames), by :func:`~stent_instantiation.detect.components.extract_markers`.

The model's settings are read from the session's own metadata
(``session.get_modelmeta()``): the detector is built from a session, which need not come
from a file; reading a model file's metadata without a detector is
:func:`stent_instantiation.io.onnx_model.model_metadata`. onnxruntime is imported only
when a session is made.
"""

from __future__ import annotations

import math
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from stent_instantiation.detect.classical import ClassicalDetector
from stent_instantiation.detect.components import (
    ExtractOptions,
    component_weights,
    extract_markers,
)
from stent_instantiation.detect.preprocessing import (
    NORMALIZATION_ID,
    check_image_size,
    network_input,
    normalize_image,
    validate_image,
)
from stent_instantiation.detect.resampling import (
    DEFAULT_MM_PER_PX,
    resample,
    to_frame,
    upsample,
    working_size,
)
from stent_instantiation.detect.results import Detections
from stent_instantiation.errors import DetectionError
from stent_instantiation.io.onnx_model import inference_session
from stent_instantiation.io.resources import DEFAULT_MODEL_PATH
from stent_instantiation.stopwatch import Stopwatch, elapsed_ms


def make_session(path: str | Path, intra_op_threads: int = 2, allow_spinning: bool = True) -> Any:
    """An onnxruntime CPU session tuned for one small model on a few cores.

    Sequential execution, ``intra_op_threads`` threads inside operators (2 on this
    project's 2-core machines), one thread between operators, all graph optimisations
    (conv + batch-norm + ReLU fusion, NCHWc layout). ``allow_spinning=False`` stops idle
    operator threads from busy-waiting: slower alone, but it leaves the cores to the other
    stages when the whole graph shares one process.
    """
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = int(intra_op_threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3
    if not allow_spinning:
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return inference_session(path, sess_options=so, providers=["CPUExecutionProvider"])


def _model_pixel_size(meta: dict[str, str], model_path: str | Path | None) -> float:
    """The metadata's ``mm_per_px_at_isocenter`` (default :data:`DEFAULT_MM_PER_PX`), mm/px.

    Raises:
        DetectionError: not a number > 0.
    """
    raw = meta.get("mm_per_px_at_isocenter", str(DEFAULT_MM_PER_PX))
    try:
        mm_per_px = float(raw)
    except ValueError:
        mm_per_px = math.nan
    if not (math.isfinite(mm_per_px) and mm_per_px > 0):
        raise DetectionError(
            f"model {model_path} metadata mm_per_px_at_isocenter must be a number > 0, got {raw!r}"
        )
    return mm_per_px


class MarkerDetector:
    """The Focal U-Net marker detector (onnxruntime). Build it with :meth:`load`.

    Args:
        session: an onnxruntime ``InferenceSession`` of a model exported by
            :func:`stent_instantiation.train.export.export_onnx`.
        threshold: probability threshold of the marker mask, the one the IoU is measured
            on (default: the model's metadata ``threshold``, chosen on validation frames
            for the highest IoU).
        options: centre extraction options (at the default pixel size).
        model_path: where the model came from (for messages).
        detection_threshold: probability threshold of the components that become
            markers (default: metadata ``detection_threshold``, chosen on validation
            frames for recall; else ``threshold``).
        resample: run the network at its training pixel size (metadata
            ``mm_per_px_at_isocenter``, else :data:`DEFAULT_MM_PER_PX`) when a C-arm is
            given whose pixel size at the isocentre differs by more than
            :data:`~stent_instantiation.detect.resampling.RESAMPLE_TOLERANCE` (a 1024 x
            1024 frame of the same field of view is run at 512 x 512; centres, areas,
            probability and mask are returned at the frame's own size).

    The model metadata ``count_by`` (``"density"`` or ``"ratio"``, chosen on validation
    frames) says how merged markers are counted (:func:`extract_markers`).

    Raises:
        DetectionError: the model's metadata names another normalisation than
            :data:`NORMALIZATION_ID`, an unknown ``count_by`` or a bad pixel size.
    """

    kind = "onnx"

    def __init__(
        self,
        session: Any,
        threshold: float | None = None,
        options: ExtractOptions | None = None,
        model_path: str | Path | None = None,
        detection_threshold: float | None = None,
        resample: bool = True,
    ) -> None:
        self.session = session
        meta = dict(session.get_modelmeta().custom_metadata_map)
        self.metadata: dict[str, str] = meta
        norm = meta.get("normalization")
        if norm is not None and norm != NORMALIZATION_ID:
            raise DetectionError(
                f"model {model_path} was trained with normalisation {norm!r}, this detector "
                f"applies {NORMALIZATION_ID!r}"
            )
        self.stride = int(meta.get("stride", "16"))
        self.threshold = float(meta.get("threshold", "0.5")) if threshold is None else threshold
        if detection_threshold is None:
            detection_threshold = float(meta.get("detection_threshold", self.threshold))
        self.detection_threshold = detection_threshold
        self.count_by = meta.get("count_by", "density")
        if self.count_by not in ("density", "ratio"):
            raise DetectionError(
                f"model metadata count_by must be density or ratio, got {self.count_by!r}"
            )
        self.options = options or ExtractOptions()
        self.model_path = Path(model_path) if model_path is not None else None
        self.resample = resample
        self.mm_per_px = _model_pixel_size(meta, model_path)
        self._input = session.get_inputs()[0].name
        self.channels = int(meta.get("input_channels", "1"))
        names = [o.name for o in session.get_outputs()]
        self._outputs = [n for n in ("probability", "density") if n in names] or names[:1]

    @classmethod
    def load(
        cls,
        model_path: str | Path | None = None,
        intra_op_threads: int = 2,
        threshold: float | None = None,
        fallback: bool = True,
        allow_spinning: bool = True,
        resample: bool = True,
    ) -> MarkerDetector | ClassicalDetector:
        """The detector of ``model_path`` (default: the shipped ``models/marker_unet.onnx``).

        ``intra_op_threads`` and ``allow_spinning`` go to :func:`make_session`;
        ``resample``: see the class.

        If the model file is missing (or onnxruntime is not installed) and ``fallback``
        is true, warns (``RuntimeWarning``) and returns a :class:`ClassicalDetector`;
        with ``fallback=False`` raises ``FileNotFoundError`` / ``ImportError``.
        """
        path = DEFAULT_MODEL_PATH if model_path is None else Path(model_path)
        problem: Exception | None = None
        if not path.is_file():
            problem = FileNotFoundError(f"marker model not found: {path}")
        else:
            try:
                import onnxruntime  # noqa: F401
            except ImportError as exc:
                problem = exc
        if problem is not None:
            if not fallback:
                raise problem
            warnings.warn(
                f"{problem}; falling back to the classical (top-hat) marker detector, "
                "which is less accurate (docs/detection.md)",
                RuntimeWarning,
                stacklevel=2,
            )
            return ClassicalDetector()
        session = make_session(path, intra_op_threads, allow_spinning)
        return cls(session, threshold=threshold, model_path=path, resample=resample)

    def predict(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Network outputs for its input ``(C, H, W)`` (:func:`network_input`).

        Returns ``probability (H, W)`` float32 and, when the model has the second head,
        ``density (H, W)`` float32 (markers per pixel), else None. Pads (edge
        replication) to a multiple of the stride.
        """
        _, h, w = inputs.shape
        s = self.stride
        ph, pw = (-h) % s, (-w) % s
        x = inputs
        if ph or pw:
            x = np.pad(inputs, ((0, 0), (0, ph), (0, pw)), mode="edge")
        outs = self.session.run(self._outputs, {self._input: np.ascontiguousarray(x[None])})
        prob = np.ascontiguousarray(outs[0][0, 0, :h, :w], dtype=np.float32)
        density = None
        if len(outs) > 1:
            density = np.ascontiguousarray(outs[1][0, 0, :h, :w], dtype=np.float32)
        return prob, density

    def detection_size(self, shape: tuple[int, int], carm: Any | None) -> tuple[int, int]:
        """``(H, W)`` the network runs at for a frame of ``shape`` seen by ``carm``.

        :func:`working_size` at the model's pixel size; the frame's size when
        ``resample`` is off.
        """
        return working_size(shape, carm, self.mm_per_px) if self.resample else shape

    def detect(
        self, image: np.ndarray, carm: Any | None = None, polarity: str = "bright"
    ) -> Detections:
        """Markers in ``image`` (``(H, W)`` uint8/uint16/float).

        Args:
            image: the frame, any size (padded internally to a multiple of the stride).
            carm: the C-arm geometry, optional; when given, the image size must match its
                ``image_size_px``, and its pixel size at the isocentre scales the
                size-dependent extraction parameters and decides whether the frame is
                resampled to the network's pixel size (:meth:`detection_size`; the
                ``timings_ms`` then have a ``resample`` entry, inside ``normalize``).
                Without one the frame is taken to have the network's pixel size.
            polarity: ``"bright"`` (more attenuation is brighter, as the simulator writes
                it) or ``"dark"`` (markers dark: a transmission / fluoroscopy display).

        Raises:
            DetectionError: a bad image (:func:`validate_image`), a size mismatch or an
                unknown polarity.
        """
        watch = Stopwatch()
        start = time.perf_counter()
        with watch.stage("normalize"):
            arr = validate_image(image)
            check_image_size(arr, carm)
            x = normalize_image(arr, polarity)
            size = self.detection_size(x.shape, carm)
            x, mm_per_px = resample(x, size, carm, self.mm_per_px, watch)
            inputs, background = network_input(x, self.channels)
        prob, density = self.predict(inputs)
        watch.lap("network")
        seeds = prob > self.detection_threshold
        weights = component_weights(x, background, prob)
        opts = self.options.scaled(DEFAULT_MM_PER_PX / mm_per_px)
        dens = density if self.count_by == "density" else None
        uv, score, area, _ = extract_markers(seeds, weights, prob, dens, opts)
        uv, area = to_frame(uv, area, size, arr.shape)
        if size == arr.shape and self.threshold == self.detection_threshold:
            mask = seeds  # the same threshold on the same map: no second pass
        else:
            prob = upsample(prob, arr.shape)
            mask = prob > self.threshold
        watch.lap("extract")
        watch.ms["total"] = elapsed_ms(start)
        return Detections(uv, score, area, prob, mask, watch.ms, detector=self.kind)
