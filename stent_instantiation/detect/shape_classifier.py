"""Which shape each detected marker is: a small patch classifier after the plain network.

Shape-coded designs (``docs/design-format.md``, "Marker shapes") give each marker type its
own shape, so a detection's shape names its type (issue #15, item 5). The markers are
1-3 mm, 2-6 px at the network's pixel size: the shape is a question about the few pixels
around each detection, asked once per detection instead of once per pixel. So the plain
marker network finds the markers (its mask is the shipped one's) and
:class:`ShapeClassifier`, a second ONNX network of a few thousand parameters, reads a
``P x P`` patch around each detection and gives ``(K,)`` shape probabilities. Its logits
are divided by a temperature fitted on validation frames (the probabilities are evidence
for the classifier, ``-2 log(K p)``: an over-confident wrong read costs the true labels
more than a right one helps, so calibration matters more than accuracy).

The patch has :data:`PATCH_CHANNELS` channels, cut at the network's working resolution
around the detection's centre rounded to a pixel (edge pixels repeated outside the frame):

- ``excess``: the normalised image minus the detector's local background
  (``x - background``, :func:`~stent_instantiation.detect.preprocessing.network_input`);
- ``contrast``: the network input's contrast channel (the excess in units of the noise);
- ``probability``: the network's marker probability.

**Counting.** A component of the marker mask may hold two overlapping markers; for
plain markers the detector's ratio rule splits a component whose area and signal stand
well above the frame's median component. Shape-coded markers differ in size by design
(a 2.5 mm ring has about twice a dot's footprint), so that rule splits rings in two. A
classifier with the ``pair`` output (metadata ``pair_class``, one more logit after the
shapes) decides instead: every component of the mask is read once, unsplit
(:meth:`ShapeClassifier.component_counts`, the detector's ``counts_hook``); one read as
``pair`` is split into ``max(2, the rule's count)``, any other is one marker. The
``pair`` probability needed is :attr:`ShapeClassifier.pair_threshold` (0.5), or the lower
:attr:`ShapeClassifier.pair_threshold_rule` for a component the rules count as several
(their count is evidence too; chosen on validation frames when the model is trained).
The pieces are then read for their shapes; the
``pair`` probability is left out of ``shape_probs`` (the shapes renormalised).

The model file (``models/marker_shape_classifier.onnx``) is written by
:mod:`stent_instantiation.train.shape_classifier`; its metadata carries ``shape_names``,
``patch_px``, ``temperature`` and ``network_sha256``, the marker network whose
probabilities it was trained on (the detector applies it with that network only).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stent_instantiation.errors import DetectionError

__all__ = [
    "PAIR_THRESHOLD",
    "PAIR_THRESHOLD_RULE",
    "PATCH_CHANNELS",
    "SHAPE_CLASSIFIER_PATH",
    "ShapeClassifier",
    "shape_patches",
    "softmax",
]

#: The shipped classifier.
SHAPE_CLASSIFIER_PATH: Path = (
    Path(__file__).resolve().parent.parent / "models" / "marker_shape_classifier.onnx"
)
#: The patch's channels, in order.
PATCH_CHANNELS: tuple[str, ...] = ("excess", "contrast", "probability")
#: A component read as ``pair`` with at least this probability holds two or more markers;
#: one that the detector's rules count as several, with at least the second (defaults of
#: a model whose metadata does not say; the training command chooses the second).
PAIR_THRESHOLD = 0.5
PAIR_THRESHOLD_RULE = 0.5


def shape_patches(
    image: np.ndarray,
    background: np.ndarray,
    contrast: np.ndarray,
    probability: np.ndarray,
    uv: np.ndarray,
    patch_px: int,
) -> np.ndarray:
    """``(n, 3, P, P)`` float32 patches (:data:`PATCH_CHANNELS`) around each centre.

    Args:
        image: ``(H, W)`` the normalised image at the network's resolution.
        background: ``(H, W)`` the detector's local background there (the ``excess``
            channel is ``image - background``, taken on the patches only).
        contrast: ``(H, W)`` the network input's contrast channel.
        probability: ``(H, W)`` the network's marker probability.
        uv: ``(n, 2)`` centres (column, row) in those maps' pixels; each is rounded to
            a pixel, which is the patch's pixel ``(P // 2, P // 2)``.
        patch_px: ``P``.

    Pixels outside the maps repeat the nearest edge pixel (vectorised gather, no loop).
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    h, w = probability.shape
    for name, arr in (("image", image), ("background", background), ("contrast", contrast)):
        if arr.shape != (h, w):
            raise DetectionError(
                f"shape_patches: {name} has shape {arr.shape}, probability {(h, w)}"
            )
    off = np.arange(patch_px) - patch_px // 2
    col = np.clip(np.rint(uv[:, 0]).astype(np.int64)[:, None] + off[None, :], 0, w - 1)
    row = np.clip(np.rint(uv[:, 1]).astype(np.int64)[:, None] + off[None, :], 0, h - 1)
    flat = row[:, :, None] * w + col[:, None, :]  # (n, P, P)
    out = np.empty((len(uv), len(PATCH_CHANNELS), patch_px, patch_px), dtype=np.float32)

    def cut(arr: np.ndarray) -> np.ndarray:
        return np.asarray(arr, dtype=np.float32).ravel()[flat]

    out[:, 0] = cut(image) - cut(background)
    out[:, 1] = cut(contrast)
    out[:, 2] = cut(probability)
    return out


def softmax(logits: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """Row-wise softmax of ``logits / temperature`` (float64)."""
    z = np.asarray(logits, dtype=np.float64) / float(temperature)
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


@dataclass
class ShapeClassifier:
    """The patch classifier of marker shapes (onnxruntime). Build it with :meth:`load`.

    Attributes:
        session: the onnxruntime session (input ``patches`` ``(n, 3, P, P)``, output
            ``logits`` ``(n, K)``).
        shape_names: the ``K`` shape names, in the logits' order.
        patch_px: ``P``.
        temperature: the logits are divided by it before the softmax.
        network_sha256: sha256 of the marker network it was trained after ('' unknown).
        path: where it came from (for messages).
        pair_class: the logits have one more column, ``pair`` (module docstring).
        pair_threshold: a component is split when its ``pair`` probability reaches this
            (metadata ``pair_threshold``, default :data:`PAIR_THRESHOLD`) ...
        pair_threshold_rule: ... or this when the detector's rules count it as several
            (metadata ``pair_threshold_rule``, chosen on validation frames by the
            training command; default :data:`PAIR_THRESHOLD_RULE`).
    """

    session: Any
    shape_names: tuple[str, ...]
    patch_px: int
    temperature: float
    network_sha256: str = ""
    path: Path | None = None
    pair_class: bool = False
    pair_threshold: float = PAIR_THRESHOLD
    pair_threshold_rule: float = PAIR_THRESHOLD_RULE

    @classmethod
    def from_session(cls, session: Any, path: str | Path | None = None) -> ShapeClassifier:
        """The classifier of an onnxruntime session, its settings from the metadata.

        Raises:
            DetectionError: metadata missing or malformed (the key and the value named).
        """
        meta = dict(session.get_modelmeta().custom_metadata_map)
        where = f"shape classifier {path}" if path is not None else "shape classifier"

        def need(key: str) -> str:
            if key not in meta:
                raise DetectionError(f"{where}: metadata {key} is missing")
            return meta[key]

        try:
            names = json.loads(need("shape_names"))
        except ValueError:
            names = None
        if (
            not isinstance(names, list)
            or len(names) < 2
            or not all(isinstance(n, str) for n in names)
            or len(set(names)) != len(names)
        ):
            raise DetectionError(
                f"{where}: metadata shape_names must be a JSON list of >= 2 distinct names, "
                f"got {meta.get('shape_names')!r}"
            )
        try:
            patch_px = int(need("patch_px"))
            temperature = float(need("temperature"))
        except ValueError as exc:
            raise DetectionError(f"{where}: bad patch_px / temperature metadata: {exc}") from exc
        if patch_px < 3 or not (temperature > 0.0 and np.isfinite(temperature)):
            raise DetectionError(
                f"{where}: metadata patch_px must be >= 3 and temperature > 0, "
                f"got {patch_px} and {temperature}"
            )
        raw_channels = meta.get("patch_channels", json.dumps(list(PATCH_CHANNELS)))
        try:
            channels = json.loads(raw_channels)
        except ValueError:
            channels = raw_channels
        if not isinstance(channels, list) or tuple(channels) != PATCH_CHANNELS:
            raise DetectionError(
                f"{where}: metadata patch_channels {channels!r}, this detector cuts "
                f"{list(PATCH_CHANNELS)!r}"
            )
        pair = meta.get("pair_class", "false")
        if pair not in ("true", "false"):
            raise DetectionError(
                f"{where}: metadata pair_class must be true or false, got {pair!r}"
            )
        thresholds = []
        for key, default in (
            ("pair_threshold", PAIR_THRESHOLD),
            ("pair_threshold_rule", PAIR_THRESHOLD_RULE),
        ):
            try:
                value = float(meta.get(key, default))
            except ValueError:
                value = float("nan")
            if not 0.0 <= value <= 1.0:
                raise DetectionError(
                    f"{where}: metadata {key} must be in [0, 1], got {meta[key]!r}"
                )
            thresholds.append(value)
        out = cls(
            session,
            tuple(names),
            patch_px,
            temperature,
            meta.get("network_sha256", ""),
            Path(path) if path is not None else None,
            pair == "true",
            *thresholds,
        )
        out._check_io(where)
        return out

    def _check_io(self, where: str) -> None:
        """Refuse a session without input ``patches`` (n, 3, P, P) and output ``logits``.

        Raises:
            DetectionError: the names or the fixed sizes differ from the metadata's.
        """
        inputs = {i.name: i.shape for i in self.session.get_inputs()}
        outputs = {o.name: o.shape for o in self.session.get_outputs()}
        want = [len(PATCH_CHANNELS), self.patch_px, self.patch_px]
        shape = inputs.get("patches")
        if shape is None or len(shape) != 4 or list(shape[1:]) != want:
            raise DetectionError(
                f"{where}: the model's input must be 'patches' of shape (n, {want[0]}, "
                f"{want[1]}, {want[2]}), it has {inputs}"
            )
        out = outputs.get("logits")
        if out is None or len(out) != 2 or out[1] != self.n_outputs:
            raise DetectionError(
                f"{where}: the model's output must be 'logits' of shape (n, {self.n_outputs}), "
                f"it has {outputs}"
            )

    @classmethod
    def load(cls, path: str | Path | None = None, intra_op_threads: int = 1) -> ShapeClassifier:
        """The classifier in ``path`` (default :data:`SHAPE_CLASSIFIER_PATH`).

        One intra-op thread by default: a frame's ~35 patches are ~120 MFLOP, 2-4 ms
        (docs/detection.md, "Shape-coded markers", Speed).

        Raises:
            FileNotFoundError: no such file.
        """
        from stent_instantiation.detect.onnx_backend import make_session

        p = Path(path) if path is not None else SHAPE_CLASSIFIER_PATH
        if not p.is_file():
            raise FileNotFoundError(f"shape classifier not found: {p}")
        return cls.from_session(make_session(p, intra_op_threads), p)

    @property
    def n_shapes(self) -> int:
        """``K``."""
        return len(self.shape_names)

    @property
    def n_outputs(self) -> int:
        """Logits per patch: ``K``, or ``K + 1`` with the ``pair`` class."""
        return self.n_shapes + int(self.pair_class)

    def logits(self, patches: np.ndarray) -> np.ndarray:
        """``(n, K [+ 1])`` float32 raw logits of ``(n, 3, P, P)`` patches (no temperature)."""
        patches = np.ascontiguousarray(patches, dtype=np.float32)
        if patches.ndim != 4 or patches.shape[1:] != (
            len(PATCH_CHANNELS),
            self.patch_px,
            self.patch_px,
        ):
            raise DetectionError(
                f"ShapeClassifier patches must be (n, {len(PATCH_CHANNELS)}, {self.patch_px}, "
                f"{self.patch_px}), got {patches.shape}"
            )
        if len(patches) == 0:
            return np.zeros((0, self.n_outputs), dtype=np.float32)
        out = self.session.run(["logits"], {"patches": patches})[0]
        if out.shape != (len(patches), self.n_outputs):
            raise DetectionError(
                f"shape classifier {self.path}: logits of shape {out.shape}, expected "
                f"({len(patches)}, {self.n_outputs})"
            )
        return out

    def probabilities(self, patches: np.ndarray) -> np.ndarray:
        """``(n, K)`` calibrated shape probabilities (float64, rows sum to 1; no ``pair``)."""
        return self.shapes_from_logits(self.logits(patches))

    def shapes_from_logits(self, logits: np.ndarray) -> np.ndarray:
        """``(n, K)`` shape probabilities from ``(n, K [+ 1])`` raw logits (``pair`` dropped)."""
        p = softmax(logits, self.temperature) if len(logits) else np.zeros((0, self.n_outputs))
        if self.pair_class:
            p = p[:, : self.n_shapes]
            p /= np.maximum(p.sum(axis=1, keepdims=True), 1e-300)
        return p

    def component_counts(
        self,
        image: np.ndarray,
        background: np.ndarray,
        contrast: np.ndarray,
        probability: np.ndarray,
        uv: np.ndarray,
        counts: np.ndarray,
        cache: dict[str, np.ndarray] | None = None,
    ) -> np.ndarray:
        """``(m,)`` markers per unsplit component at ``uv`` (module docstring, *Counting*).

        ``counts``: the detector's rules' counts. Without the ``pair`` class they are
        returned unchanged. ``cache``: a dict that receives the components' centres
        (``"uv"``) and logits (``"logits"``), for :meth:`classify` to reuse on the
        components that are not split (their patches are the same).
        """
        counts = np.asarray(counts, dtype=np.int64)
        if not self.pair_class or len(counts) == 0:
            return counts
        patches = shape_patches(image, background, contrast, probability, uv, self.patch_px)
        z = self.logits(patches)
        if cache is not None:
            cache["uv"] = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
            cache["logits"] = z
        pair = softmax(z, self.temperature)[:, -1]
        # The rules' count is evidence too: a component they take for several markers
        # needs less of the classifier's word.
        threshold = np.where(counts >= 2, self.pair_threshold_rule, self.pair_threshold)
        return np.where(pair >= threshold, np.maximum(counts, 2), 1)

    def classify(
        self,
        image: np.ndarray,
        background: np.ndarray,
        contrast: np.ndarray,
        probability: np.ndarray,
        uv: np.ndarray,
        cache: dict[str, np.ndarray] | None = None,
    ) -> np.ndarray:
        """``(n, K)`` shape probabilities of the detections at ``uv`` (:func:`shape_patches`).

        ``cache`` (:meth:`component_counts`'): a detection at one of its centres takes
        that component's logits; only the others are run.
        """
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        z = np.empty((len(uv), self.n_outputs), dtype=np.float32)
        todo = np.ones(len(uv), dtype=bool)
        if cache and len(uv) and len(cache.get("uv", ())):
            d = np.abs(uv[:, None, :] - cache["uv"][None, :, :]).max(axis=2)
            j = d.argmin(axis=1)
            same = d[np.arange(len(uv)), j] <= 1e-9
            z[same] = cache["logits"][j[same]]
            todo = ~same
        if todo.any():
            patches = shape_patches(
                image, background, contrast, probability, uv[todo], self.patch_px
            )
            z[todo] = self.logits(patches)
        return self.shapes_from_logits(z)
