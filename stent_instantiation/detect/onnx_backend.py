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
   frames), by :func:`~stent_instantiation.detect.components.extract_markers`, run on
   the seeds' bounding box only (``seed_box``: the same results as on the whole frame).
   The network input and the background are written into arrays the detector keeps
   between frames (:mod:`.workspace`).
4. With a **shape classifier** (:mod:`.shape_classifier`, for shape-coded designs: the
   shipped ``models/marker_shape_classifier.onnx``), every unsplit component of the
   mask is read once (``pair``: it holds several markers, else one; the
   ``counts_hook`` of :func:`extract_marker_pixels`) and every marker's patch gives its
   ``shape_probs``; ``MarkerDetector.load(shapes=True)`` and, for a shape-coded design,
   :meth:`MarkerDetector.for_design` give this detector. For the earlier **shapes
   network** (a model with the output ``shape_logits_s2d`` ``(1, 4 K, H / 2, W / 2)``,
   the shape logits before the network's pixel shuffle, and the metadata
   ``shape_names``; :data:`SHAPES_MODEL_PATH`), each marker's shape probabilities are
   the mean of the per-pixel shape softmax over the marker's pixels
   (:func:`pixel_shape_logits` reads the logits of those pixels only,
   :func:`component_shape_probs` takes the softmax there).

The model's settings are read from the session's own metadata
(``session.get_modelmeta()``): the detector is built from a session, which need not come
from a file; reading a model file's metadata without a detector is
:func:`stent_instantiation.io.onnx_model.model_metadata`. onnxruntime is imported only
when a session is made.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from stent_instantiation.detect.candidates import (
    CANDIDATE_MODEL_PATH,
    CandidateModel,
    candidate_features,
    load_candidate_model,
)
from stent_instantiation.detect.classical import ClassicalDetector
from stent_instantiation.detect.components import (
    ExtractOptions,
    box_margin,
    component_weights,
    extract_marker_pixels,
    seed_box,
)
from stent_instantiation.detect.preprocessing import (
    CONTRAST_NOISE_MODES,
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
from stent_instantiation.detect.shape_classifier import SHAPE_CLASSIFIER_PATH, ShapeClassifier
from stent_instantiation.detect.workspace import Workspace
from stent_instantiation.errors import DetectionError
from stent_instantiation.io.file_hash import sha256_of
from stent_instantiation.io.onnx_model import inference_session
from stent_instantiation.io.resources import DEFAULT_MODEL_PATH
from stent_instantiation.stopwatch import Stopwatch, elapsed_ms

#: The shipped shapes network (a shape head beside the marker and density heads).
SHAPES_MODEL_PATH = DEFAULT_MODEL_PATH.with_name("marker_unet_shapes.onnx")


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


def _shape_names(meta: dict[str, str], model_path: str | Path | None) -> tuple[str, ...]:
    """The metadata's ``shape_names`` (a JSON list of names), ``()`` when absent.

    Raises:
        DetectionError: not a JSON list of strings.
    """
    raw = meta.get("shape_names")
    if raw is None:
        return ()
    try:
        names = json.loads(raw)
    except ValueError:
        names = None
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise DetectionError(
            f"model {model_path} metadata shape_names must be a JSON list of names, got {raw!r}"
        )
    return tuple(names)


def pixel_shape_logits(s2d: np.ndarray, pixels: np.ndarray, width: int) -> np.ndarray:
    """``(K, n)`` shape logits of the flat pixel indices ``pixels`` of a ``width``-wide map.

    Args:
        s2d: ``(4 K, H2, W2)`` logits before the pixel shuffle: channel ``4 k + 2 i + j``
            at ``(h, w)`` is shape ``k`` at pixel ``(2 h + i, 2 w + j)``.
        pixels: ``(n,)`` flat indices ``row * width + col``.
        width: the full-resolution map's width (px).
    """
    k = s2d.shape[0] // 4
    rows, cols = np.divmod(pixels, width)
    sub = 2 * (rows % 2) + (cols % 2)
    chan = 4 * np.arange(k)[:, None] + sub[None, :]
    return s2d[chan, (rows // 2)[None, :], (cols // 2)[None, :]]


def component_shape_probs(
    labels: np.ndarray,
    shape_maps: np.ndarray | None,
    n: int,
    logits: bool = False,
    pixel_maps: np.ndarray | None = None,
    pixels: np.ndarray | None = None,
) -> np.ndarray:
    """``(n, K)`` mean shape probabilities over each marker's pixels.

    Args:
        labels: ``(H, W)`` int marker labels (0 background, ``k + 1`` marker ``k``) from
            :func:`extract_markers`; labels left without pixels are dropped, as there.
        shape_maps: ``(K, H, W)`` float32 per-pixel shape probabilities, or with
            ``logits`` their logits (the softmax over the shapes is then taken on the
            labelled pixels).
        n: the number of markers ``extract_markers`` returned.
        logits: ``shape_maps`` are logits.
        pixel_maps: instead of ``shape_maps`` (pass None there), the ``(K, n_pixels)``
            values of the labelled pixels in flat order (:func:`pixel_shape_logits` of
            ``np.flatnonzero(labels)``).
        pixels: ``np.flatnonzero(labels)`` when the caller has it
            (:func:`~stent_instantiation.detect.components.extract_marker_pixels`).

    Returns:
        float64 rows renormalised to sum to 1 (uniform for a marker without pixels).
    """
    flat = labels.ravel()
    idx = np.flatnonzero(flat) if pixels is None else pixels
    lab = flat[idx]
    m = int(lab.max()) if lab.size else 0
    count = np.bincount(lab, minlength=m + 1)[1:]
    present = count > 0
    if pixel_maps is not None:
        k = pixel_maps.shape[0]
        maps = np.asarray(pixel_maps, dtype=np.float64)
    elif shape_maps is not None:
        k = shape_maps.shape[0]
        maps = shape_maps.reshape(k, -1)[:, idx].astype(np.float64)
    else:
        raise ValueError("component_shape_probs needs shape_maps or pixel_maps")
    if logits and maps.size:
        maps = np.exp(maps - maps.max(axis=0, keepdims=True))
        maps /= maps.sum(axis=0, keepdims=True)
    sums = np.stack([np.bincount(lab, weights=maps[c], minlength=m + 1)[1:] for c in range(k)], 1)
    sums = sums[present]
    if len(sums) != n:
        raise DetectionError(
            f"shape probabilities: {len(sums)} labelled markers for {n} detections"
        )
    total = sums.sum(axis=1, keepdims=True)
    return np.where(total > 0, sums / np.where(total > 0, total, 1.0), 1.0 / k)


def _default_candidates(model_path: Path | None) -> CandidateModel | None:
    """The shipped candidate model if it was trained on ``model_path``'s network."""
    if model_path is None or not CANDIDATE_MODEL_PATH.is_file() or not model_path.is_file():
        return None
    model = load_candidate_model(CANDIDATE_MODEL_PATH)
    if model.metadata.get("network_sha256") != sha256_of(model_path):
        return None
    return model


def _drop_components(
    seeds: np.ndarray,
    box: tuple[slice, slice],
    labels: np.ndarray,
    pixels: np.ndarray,
    keep: np.ndarray,
) -> np.ndarray:
    """``seeds`` (a copy) without the pixels of the candidates not kept."""
    out = seeds.copy()
    lab = labels.ravel()[pixels] - 1
    drop = pixels[~keep[lab]]
    crop = out[box]
    w = labels.shape[1]
    crop[drop // w, drop % w] = False
    return out


def _check_trained_after(classifier: Any, model_path: Path | None) -> None:
    """Refuse a shape classifier trained after another network than ``model_path``'s.

    Raises:
        DetectionError: the classifier's ``network_sha256`` is not the model file's.
    """
    want = getattr(classifier, "network_sha256", "")
    if not want or model_path is None or not model_path.is_file():
        return
    have = sha256_of(model_path)
    if have != want:
        raise DetectionError(
            f"shape classifier {getattr(classifier, 'path', '')} was trained on the "
            f"probabilities of another network (sha256 {want[:12]}...), not {model_path} "
            f"({have[:12]}...)"
        )


def _relabel(
    labels: np.ndarray, pixels: np.ndarray, keep: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``labels`` and ``pixels`` of the kept candidates only, renumbered ``1..kept``."""
    remap = np.zeros(len(keep) + 1, dtype=np.int32)
    remap[1:][keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    flat = labels.ravel()
    new = remap[flat[pixels]]
    out = np.zeros_like(labels)
    out.ravel()[pixels] = new
    return out, pixels[new > 0]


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
        candidates: the second-stage check of the candidates
            (:class:`~stent_instantiation.detect.candidates.CandidateModel`): candidates
            it gives a probability below its threshold are removed, the others carry it
            in ``Detections.marker_probability``. ``"default"``: the shipped model
            (:data:`~stent_instantiation.detect.candidates.CANDIDATE_MODEL_PATH`) when it
            was trained on this network's candidates (its metadata ``network_sha256`` is
            the model file's sha256), else none. None: no check (every candidate kept).
        keep_candidate_features: compute ``Detections.candidate_features`` even without
            a check (fitting one: :mod:`stent_instantiation.train.candidates`); with a
            check they are always there. Off by default: nothing is spent on them then.
        shape_classifier: the patch classifier of marker shapes
            (:class:`~stent_instantiation.detect.shape_classifier.ShapeClassifier`, or
            any object with its ``classify`` and ``shape_names``): the detections then
            carry its ``shape_probs``. Refused with a network that has its own shape
            head, and with one other than the network it was trained after (its
            ``network_sha256``, when this detector knows its model file).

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
        candidates: CandidateModel | str | None = "default",
        keep_candidate_features: bool = False,
        shape_classifier: Any | None = None,
    ) -> None:
        self.session = session
        self.keep_candidate_features = bool(keep_candidate_features)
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
        self.contrast_noise = meta.get("contrast_noise", "mad")
        if self.contrast_noise not in CONTRAST_NOISE_MODES:
            raise DetectionError(
                f"model {model_path}: metadata contrast_noise must be one of "
                f"{CONTRAST_NOISE_MODES}, got {self.contrast_noise!r}"
            )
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
        has_shapes = "shape_logits_s2d" in names
        self.shape_names = _shape_names(meta, model_path) if has_shapes else ()
        self._shape_head = bool(self.shape_names)
        if self._shape_head:
            self._outputs.append("shape_logits_s2d")
        self._workspace = Workspace()
        if isinstance(candidates, str):
            if candidates != "default":
                raise DetectionError(
                    f"MarkerDetector candidates must be a CandidateModel, 'default' or None, "
                    f"got {candidates!r}"
                )
            candidates = _default_candidates(self.model_path)
        self.candidates: CandidateModel | None = candidates
        self.shape_classifier = shape_classifier
        if shape_classifier is not None:
            if self._shape_head:
                raise DetectionError(
                    f"model {model_path} has its own shape head: no shape classifier is "
                    "applied after it"
                )
            _check_trained_after(shape_classifier, self.model_path)
            if self.channels != 2:
                raise DetectionError(
                    f"a shape classifier needs the 2-channel network input, model "
                    f"{model_path} has {self.channels}"
                )
            self.shape_names = tuple(shape_classifier.shape_names)

    @classmethod
    def load(
        cls,
        model_path: str | Path | None = None,
        intra_op_threads: int = 2,
        threshold: float | None = None,
        fallback: bool = True,
        allow_spinning: bool = True,
        resample: bool = True,
        shapes: bool = False,
        candidates: CandidateModel | str | None = "default",
        shape_classifier: Any | None = None,
    ) -> MarkerDetector | ClassicalDetector:
        """The detector of ``model_path`` (default: the shipped ``models/marker_unet.onnx``).

        ``intra_op_threads`` and ``allow_spinning`` go to :func:`make_session`;
        ``resample``, ``candidates``: see the class. ``shapes`` (with no
        ``model_path``): a detector whose detections carry ``shape_probs``: the plain
        network and the shipped shape classifier
        (:data:`~stent_instantiation.detect.shape_classifier.SHAPE_CLASSIFIER_PATH`), or,
        where that file is missing, the shapes network ``models/marker_unet_shapes.onnx``
        (:data:`SHAPES_MODEL_PATH`). ``shape_classifier``: a
        :class:`~stent_instantiation.detect.shape_classifier.ShapeClassifier`, a path to
        one, ``"default"`` (the shipped one) or None.

        If the model file is missing (or onnxruntime is not installed) and ``fallback``
        is true, warns (``RuntimeWarning``) and returns a :class:`ClassicalDetector`;
        with ``fallback=False`` raises ``FileNotFoundError`` / ``ImportError``.
        """
        if shapes and model_path is None and shape_classifier is None:
            shape_classifier = "default" if SHAPE_CLASSIFIER_PATH.is_file() else None
        if model_path is not None:
            path = Path(model_path)
        elif shapes and shape_classifier is None:
            path = SHAPES_MODEL_PATH
        else:
            path = DEFAULT_MODEL_PATH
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
        if isinstance(shape_classifier, (str, Path)):
            shape_classifier = ShapeClassifier.load(
                None if str(shape_classifier) == "default" else shape_classifier
            )
        return cls(
            session,
            threshold=threshold,
            model_path=path,
            resample=resample,
            candidates=candidates,
            shape_classifier=shape_classifier,
        )

    @classmethod
    def for_design(cls, design: Any, **kwargs: Any) -> MarkerDetector | ClassicalDetector:
        """The shipped detector for ``design``: with shape probabilities when it is shape-coded.

        ``design.shape_coded`` (:class:`~stent_instantiation.geometry.design.Design`)
        gives :meth:`load` ``shapes=True`` (the plain network and the shipped shape
        classifier), else the plain model; ``kwargs`` go to :meth:`load` (not
        ``model_path`` / ``shapes``).
        """
        return cls.load(shapes=bool(getattr(design, "shape_coded", False)), **kwargs)

    @property
    def has_shapes(self) -> bool:
        """Whether the detections carry ``shape_probs`` (a shape head or classifier)."""
        return bool(self.shape_names)

    def predict(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Network outputs for its input ``(C, H, W)`` (:func:`network_input`).

        Returns ``probability (H, W)`` float32 and, when the model has the second head,
        ``density (H, W)`` float32 (markers per pixel), else None. Pads (edge
        replication) to a multiple of the stride.
        """
        prob, density, _ = self.predict_maps(inputs)
        return prob, density

    def predict_maps(
        self, inputs: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """:meth:`predict` and, for the shapes network, ``shape_logits_s2d``.

        ``(4 K, ceil(H / 2), ceil(W / 2))`` float32 (:func:`pixel_shape_logits`), None for
        a model without a shape head.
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
        shapes = None
        if self._shape_head:
            shapes = np.asarray(outs[2][0, :, : (h + 1) // 2, : (w + 1) // 2], dtype=np.float32)
        return prob, density, shapes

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
        with self._workspace.borrow() as buffers:
            return self._detect(image, carm, polarity, buffers)

    def _detect(
        self, image: np.ndarray, carm: Any | None, polarity: str, buffers: Workspace | None
    ) -> Detections:
        """:meth:`detect` with the input buffers of ``buffers`` (None: new arrays)."""
        watch = Stopwatch()
        start = time.perf_counter()
        with watch.stage("normalize"):
            arr = validate_image(image)
            check_image_size(arr, carm)
            size = self.detection_size(arr.shape, carm)
            inp = bg = None
            if buffers is not None and self.channels == 2:
                inp = buffers.get("input", (2, *size))
                bg = buffers.get("background", size)
            # Not resampled: normalised straight into the network input's channel 0.
            direct = inp is not None and size == arr.shape
            x = normalize_image(arr, polarity, out=inp[0] if direct else None)
            x, mm_per_px = resample(x, size, carm, self.mm_per_px, watch)
            inputs, background = network_input(
                x, self.channels, out=inp, background=bg, noise=self.contrast_noise
            )
        prob, density, shape_maps = self.predict_maps(inputs)
        watch.lap("network")
        seeds = prob > self.detection_threshold
        opts = self.options.scaled(DEFAULT_MM_PER_PX / mm_per_px)
        # The extraction reads only the seeds' bounding box (with the filters' margin).
        box = seed_box(seeds, box_margin(opts))
        origin = (box[0].start, box[1].start)
        weights = component_weights(x[box], background[box], prob[box])
        dens = density[box] if density is not None and self.count_by == "density" else None
        hook = None
        cache: dict[str, np.ndarray] = {}
        if getattr(self.shape_classifier, "pair_class", False):

            def hook(uv0: np.ndarray, counts: np.ndarray) -> np.ndarray:
                return self.shape_classifier.component_counts(
                    x, background, inputs[1], prob, uv0, counts, cache
                )

        uv, score, area, labels, pixels = extract_marker_pixels(
            seeds[box], weights, prob[box], dens, opts, origin, hook
        )
        features = verified = None
        if self.channels == 2 and (self.candidates is not None or self.keep_candidate_features):
            features = candidate_features(
                x[box] - background[box],
                inputs[1][box],
                prob[box],
                labels,
                pixels,
                uv - np.array([origin[1], origin[0]], dtype=np.float64),
            )
        if self.candidates is not None and features is not None and len(uv):
            verified = self.candidates.probability(features)
            keep = verified >= self.candidates.threshold
            if not keep.all():
                seeds = _drop_components(seeds, box, labels, pixels, keep)
                labels, pixels = _relabel(labels, pixels, keep)
                uv, score, area = uv[keep], score[keep], area[keep]
                features, verified = features[keep], verified[keep]
        shape_probs = None
        if self.shape_classifier is not None:
            kw = {"cache": cache} if cache else {}
            shape_probs = self.shape_classifier.classify(x, background, inputs[1], prob, uv, **kw)
        elif shape_maps is not None:
            width = labels.shape[1]
            frame_px = (pixels // width + origin[0]) * seeds.shape[1] + pixels % width + origin[1]
            logit = pixel_shape_logits(shape_maps, frame_px, seeds.shape[1])
            shape_probs = component_shape_probs(
                labels, None, len(uv), logits=True, pixel_maps=logit, pixels=pixels
            )
        uv, area = to_frame(uv, area, size, arr.shape)
        if size == arr.shape and self.threshold == self.detection_threshold:
            mask = seeds  # the same threshold on the same map: no second pass
        else:
            prob = upsample(prob, arr.shape)
            mask = prob > self.threshold
        watch.lap("extract")
        watch.ms["total"] = elapsed_ms(start)
        return Detections(
            uv,
            score,
            area,
            prob,
            mask,
            watch.ms,
            detector=self.kind,
            shape_probs=shape_probs,
            shape_names=self.shape_names,
            candidate_features=features,
            marker_probability=verified,
        )
