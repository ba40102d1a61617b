r"""Train the patch classifier of marker shapes (``detect.shape_classifier``).

Frames of the shape-coded grafts are drawn (:func:`shape_conditions`: the shipped plain
network's training conditions on the ``*_coded`` designs, 50-800 quanta, motion blur on
30 % of the frames), the plain network detects the markers, and the patch around each
detection is cut exactly as the detector cuts it at inference (a recorder stands in for
the classifier inside :meth:`MarkerDetector.detect`). A detection matched one to one
within 1 mm (at the isocentre) to a stent marker is labelled with that marker's shape;
the others (distractors, split pieces) are not used. A small CNN (two 3 x 3 conv pairs,
2 x 2 pooling, one hidden layer) is trained with cross-entropy on the patches under the
eight rotations and reflections of the square (every shape class is closed under them:
a mirrored L is an L), and the temperature of its logits is fitted on the validation
frames (minimum negative log-likelihood). Training and validation frames come from
disjoint seed streams; the held-out evaluation
(:mod:`stent_instantiation.evaluation.detection` ``--coded``) uses another.

Command (the shipped ``models/marker_shape_classifier.onnx``, docs/detection.md)::

    .venv/bin/python -m stent_instantiation.train.shape_classifier --seed 0 \\
        --out runs/shape_classifier --ship

PyTorch is needed here only (``pip install .[train]``); the detector runs the exported
ONNX file with onnxruntime.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from stent_instantiation.detect import MarkerDetector
from stent_instantiation.detect.shape_classifier import (
    PATCH_CHANNELS,
    SHAPE_CLASSIFIER_PATH,
    shape_patches,
    softmax,
)
from stent_instantiation.evaluation.detection_metrics import match_markers
from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES
from stent_instantiation.io.file_hash import sha256_of
from stent_instantiation.io.resources import DEFAULT_MODEL_PATH
from stent_instantiation.progress import progress
from stent_instantiation.train.data import (
    CODED_GRAFTS,
    FrameConditions,
    FrameSource,
    network_conditions,
)

__all__ = [
    "PatchRecorder",
    "PatchSet",
    "ShapeTrainConfig",
    "collect_patches",
    "fit_temperature",
    "main",
    "model_card",
    "shape_conditions",
    "train_shape_classifier",
    "tune_pair_threshold",
]

#: Seed-sequence tags of this module's training, validation and threshold frames.
TRAIN_TAG = 7_101
VAL_TAG = 7_102
TUNE_TAG = 7_103
#: The ``pair_threshold_rule`` values tried (:func:`tune_pair_threshold`).
PAIR_RULE_GRID = (0.5, 0.3, 0.2, 0.1, 0.05, 0.02, 0.01, 0.0)

#: A detection is a marker's when matched within this distance at the isocentre, mm.
MATCH_MM = 1.0
#: A true marker belongs to the nearest unsplit component centre within this, mm.
ASSIGN_MM = 2.0
#: The name of the class after the shapes: a component holding several markers.
PAIR_NAME = "pair"


def shape_conditions(network_path: Path = DEFAULT_MODEL_PATH) -> FrameConditions:
    """The network's training conditions on the shape-coded grafts (50-800 quanta, 30 % motion)."""
    base = network_conditions(network_path)
    return replace(
        base,
        grafts=CODED_GRAFTS,
        graft_weights=None,
        quanta=(50.0, 800.0),
        p_motion=max(base.p_motion, 0.3),
        p_marker_form=0.0,
    )


class PatchRecorder:
    """Stands in for the shape classifier inside the detector: records the patches.

    The detector calls :meth:`component_counts` on the unsplit components of the marker
    mask and :meth:`classify` on the markers after the split. Both cut their patches as
    the real classifier would (:func:`shape_patches`) and keep them (:attr:`components`,
    :attr:`last`). The counts returned are the truth's (:attr:`truth_uv`, set per frame):
    each true marker is given to the nearest component centre within
    :data:`ASSIGN_MM`, and a component holds the markers it was given (at least one), so
    the pieces are what an oracle split gives. :meth:`classify` returns uniform
    probabilities.
    """

    pair_class = True

    def __init__(self, patch_px: int, shape_names: Sequence[str] = MARKER_SHAPES) -> None:
        self.patch_px = int(patch_px)
        self.shape_names = tuple(shape_names)
        self.network_sha256 = ""
        self.gate_px = 4.0
        self.reset(np.zeros((0, 2)))

    def reset(self, truth_uv: np.ndarray) -> None:
        """Forget the last frame's patches; ``truth_uv (n, 2)``: the next frame's markers."""
        self.truth_uv = np.asarray(truth_uv, dtype=np.float64).reshape(-1, 2)
        empty = np.zeros((0, len(PATCH_CHANNELS), self.patch_px, self.patch_px), np.float32)
        self.last = empty
        self.components = empty
        self.component_uv = np.zeros((0, 2))
        self.component_markers: list[np.ndarray] = []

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
        """Record the unsplit components' patches; the truth's counts (class docstring)."""
        self.components = shape_patches(image, background, contrast, probability, uv, self.patch_px)
        self.component_uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        m = len(self.component_uv)
        truth = np.asarray(self.truth_uv, dtype=np.float64).reshape(-1, 2)
        owner = np.full(len(truth), -1)
        if m and len(truth):
            d = np.linalg.norm(truth[:, None, :] - self.component_uv[None, :, :], axis=2)
            near = d.argmin(axis=1)
            owner = np.where(d[np.arange(len(truth)), near] <= self.gate_px, near, -1)
        self.component_markers = [np.flatnonzero(owner == c) for c in range(m)]
        return np.maximum(np.array([len(j) for j in self.component_markers], np.int64), 1)

    def classify(
        self,
        image: np.ndarray,
        background: np.ndarray,
        contrast: np.ndarray,
        probability: np.ndarray,
        uv: np.ndarray,
        cache: dict[str, np.ndarray] | None = None,
    ) -> np.ndarray:
        """Record the markers' patches; uniform probabilities."""
        self.last = shape_patches(image, background, contrast, probability, uv, self.patch_px)
        k = len(self.shape_names)
        return np.full((len(self.last), k), 1.0 / k)


@dataclass
class PatchSet:
    """Labelled patches of many frames.

    Attributes:
        patches: ``(N, 3, P, P)`` float32.
        label: ``(N,)`` int64 class: a shape (:data:`MARKER_SHAPES` index) or ``K``
            (``pair``: an unsplit component holding two or more markers).
        frame: ``(N,)`` int64 frame index.
        piece: ``(N,)`` bool: a piece of a split component (else an unsplit component).
        n_frames: frames drawn.
        n_markers: stent markers in them.
    """

    patches: np.ndarray
    label: np.ndarray
    frame: np.ndarray
    piece: np.ndarray
    n_frames: int
    n_markers: int


def collect_patches(
    detector: MarkerDetector,
    source: FrameSource,
    rng: np.random.Generator,
    n_frames: int,
    log: Any = sys.stderr,
    label: str = "patches",
) -> PatchSet:
    """Draw ``n_frames`` frames of coded grafts; labelled patches of components and pieces.

    Every unsplit component that holds a stent marker gives a patch: its marker's shape,
    or ``pair`` when it holds several. Every piece of a split component matched one to
    one within 1 mm to a stent marker gives a patch with that marker's shape. Components
    and pieces without a marker (distractors, texture) are not used. ``detector`` must
    have a :class:`PatchRecorder` as its ``shape_classifier``.
    """
    recorder = detector.shape_classifier
    if not isinstance(recorder, PatchRecorder):
        raise TypeError(
            "collect_patches needs a detector whose shape_classifier is a PatchRecorder"
        )
    pair = len(recorder.shape_names)
    recorder.gate_px = ASSIGN_MM / detector.mm_per_px
    # The recorder's patches are at the network's pixel size, the truth at the frame's.
    size = detector.detection_size(tuple(source.carm.image_size_px[::-1]), source.carm)
    if size != tuple(source.carm.image_size_px[::-1]):
        raise ValueError(
            f"collect_patches needs frames at the network's pixel size: the C-arm's "
            f"{source.carm.image_size_px} would be detected at {size[::-1]}"
        )
    patches, labels, idx, pieces = [], [], [], []
    n_markers = 0
    for k in progress(range(n_frames), desc=label, file=log, unit="frame"):
        frame, graft = source.draw_frame(rng)
        recorder.reset(frame.marker_uv)
        d = detector.detect(frame.image, frame.carm)
        design = source.designs[graft]
        shape_ids = np.asarray(design.marker_shape_ids, dtype=np.int64)
        marker_shape = shape_ids[np.asarray(frame.marker_type, dtype=np.int64)]
        held = recorder.component_markers
        keep = np.array([len(j) > 0 for j in held], dtype=bool)
        comp_label = np.array(
            [marker_shape[j[0]] if len(j) == 1 else pair for j in held], dtype=np.int64
        )
        frame_patches = [recorder.components[keep]]
        frame_labels = [comp_label[keep]]
        frame_pieces = [np.zeros(int(keep.sum()), bool)]
        # Pieces: detections near a split component that are no unsplit component's centre.
        split_parent = np.array([len(j) >= 2 for j in held], dtype=bool)
        if split_parent.any() and len(d.uv):
            near = np.linalg.norm(
                d.uv[:, None, :] - recorder.component_uv[None, split_parent, :], axis=2
            )
            whole = np.linalg.norm(d.uv[:, None, :] - recorder.component_uv[None], axis=2)
            is_piece = (near.min(axis=1) <= 2.0 * recorder.gate_px) & (whole.min(axis=1) > 1e-6)
            pi, ti, _ = match_markers(d.uv, frame.marker_uv, MATCH_MM / detector.mm_per_px)
            sel = is_piece[pi]
            frame_patches.append(recorder.last[pi[sel]])
            frame_labels.append(marker_shape[ti[sel]])
            frame_pieces.append(np.ones(int(sel.sum()), bool))
        patches.extend(frame_patches)
        labels.extend(frame_labels)
        pieces.extend(frame_pieces)
        idx.append(np.full(sum(len(x) for x in frame_labels), k, dtype=np.int64))
        n_markers += len(frame.marker_uv)
    P = recorder.patch_px
    return PatchSet(
        np.concatenate(patches) if patches else np.zeros((0, 3, P, P), np.float32),
        np.concatenate(labels) if labels else np.zeros(0, np.int64),
        np.concatenate(idx) if idx else np.zeros(0, np.int64),
        np.concatenate(pieces) if pieces else np.zeros(0, bool),
        n_frames,
        n_markers,
    )


def fit_temperature(logits: np.ndarray, label: np.ndarray) -> float:
    """The temperature ``T`` minimising the mean negative log-likelihood of ``softmax(z / T)``."""
    from scipy.optimize import minimize_scalar

    z = np.asarray(logits, dtype=np.float64)
    y = np.asarray(label, dtype=np.int64)

    def nll(log_t: float) -> float:
        p = softmax(z, float(np.exp(log_t)))
        return float(-np.mean(np.log(np.maximum(p[np.arange(len(y)), y], 1e-300))))

    res = minimize_scalar(nll, bounds=(np.log(0.05), np.log(20.0)), method="bounded")
    return float(np.exp(res.x))


@dataclass(frozen=True)
class ShapeTrainConfig:
    """How the classifier is trained (every field is recorded in the model's metadata).

    Attributes:
        seed: seed of every random stream (frames, torch initialisation, batches).
        train_frames, val_frames: frames drawn for training and validation.
        tune_frames: frames drawn to choose ``pair_threshold_rule``
            (:func:`tune_pair_threshold`).
        patch_px: patch side ``P`` (px at the network's resolution).
        width: channels of the first conv pair (the second pair has twice as many).
        hidden: units of the hidden layer.
        epochs, batch, lr, weight_decay: Adam with a cosine learning-rate schedule.
        threads: torch threads.
    """

    seed: int = 0
    train_frames: int = 2400
    val_frames: int = 300
    tune_frames: int = 100
    patch_px: int = 16
    width: int = 24
    hidden: int = 64
    epochs: int = 24
    batch: int = 256
    lr: float = 3e-3
    weight_decay: float = 1e-4
    threads: int = 2


def _model(cfg: ShapeTrainConfig, k: int) -> Any:
    from torch import nn

    w, p = cfg.width, cfg.patch_px // 4

    def pair(cin: int, cout: int) -> list[nn.Module]:
        return [
            nn.Conv2d(cin, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
        ]

    return nn.Sequential(
        *pair(len(PATCH_CHANNELS), w),
        *pair(w, 2 * w),
        nn.Flatten(),
        nn.Linear(2 * w * p * p, cfg.hidden),
        nn.ReLU(inplace=True),
        nn.Dropout(0.2),
        nn.Linear(cfg.hidden, k),
    )


def _augment(x: Any, g: Any) -> Any:
    """Each patch under a random element of the square's symmetry group (rotations, flips)."""
    import torch

    n = x.shape[0]
    rot = torch.randint(0, 4, (n,), generator=g)
    flip = torch.randint(0, 2, (n,), generator=g).bool()
    out = torch.where(flip[:, None, None, None], x.flip(-1), x)
    for r in (1, 2, 3):
        sel = rot == r
        if bool(sel.any()):
            out[sel] = torch.rot90(out[sel], r, dims=(-2, -1))
    return out


def _logits(model: Any, patches: np.ndarray, batch: int = 2048) -> np.ndarray:
    import torch

    model.eval()
    outs = []
    with torch.no_grad():
        for i in range(0, len(patches), batch):
            outs.append(model(torch.from_numpy(patches[i : i + batch])).numpy())
    return np.concatenate(outs) if outs else np.zeros((0, len(MARKER_SHAPES) + 1), np.float32)


def _confusion(label: np.ndarray, pred: np.ndarray, k: int) -> np.ndarray:
    c = np.zeros((k, k), dtype=np.int64)
    np.add.at(c, (label, pred), 1)
    return c


def tune_pair_threshold(
    model_path: Path,
    network: Path,
    seed: int,
    n_frames: int,
    log: Any = sys.stderr,
) -> dict[str, Any]:
    """Choose the classifier's ``pair_threshold_rule`` and write it into its metadata.

    ``n_frames`` frames of :func:`shape_conditions` from the stream ``[TUNE_TAG, seed]``
    (disjoint from training and validation) are detected with each value of
    :data:`PAIR_RULE_GRID`; the value with the most markers found within 1 mm less false
    detections is kept (a false detection costs as much as a missed marker: a split-off
    piece next to a marker is a near alternative for the classifier, which is built to
    do without one marker of five; ties: the first, the highest threshold). Returns
    ``{"chosen", "frames", "grid": [{threshold, recall, fp_per_frame, score}]}``
    (``score``: found minus false, per frame).
    """
    import onnx

    from stent_instantiation.detect.shape_classifier import ShapeClassifier
    from stent_instantiation.train.onnx_metadata import set_metadata

    clf = ShapeClassifier.load(model_path)
    detector = MarkerDetector.load(network, fallback=False, shape_classifier=clf)
    source = FrameSource(shape_conditions(network), contrast_noise=detector.contrast_noise)
    rng = np.random.default_rng([TUNE_TAG, seed])
    frames = [
        source.draw_frame(rng)[0]
        for _ in progress(range(n_frames), desc="threshold frames", file=log, unit="frame")
    ]
    gate = MATCH_MM / detector.mm_per_px
    grid = []
    for t in PAIR_RULE_GRID:
        clf.pair_threshold_rule = t
        matched = total = false = 0
        for f in frames:
            d = detector.detect(f.image, f.carm)
            pi, _, _ = match_markers(d.uv, f.marker_uv, gate)
            matched, total, false = (
                matched + len(pi),
                total + len(f.marker_uv),
                false + len(d.uv) - len(pi),
            )
        recall = 100.0 * matched / max(total, 1)
        fp = false / max(len(frames), 1)
        grid.append(
            {
                "threshold": t,
                "recall": recall,
                "fp_per_frame": fp,
                "score": (matched - false) / max(len(frames), 1),
            }
        )
    best = max(grid, key=lambda g: g["score"])  # max keeps the first of equal scores
    proto = onnx.load(str(model_path))
    set_metadata(proto, {"pair_threshold_rule": f"{best['threshold']:g}"})
    onnx.save(proto, str(model_path))
    return {"chosen": best["threshold"], "frames": n_frames, "grid": grid}


def _rate(conf: np.ndarray, c: int, axis: int) -> float:
    """Recall (``axis=1``: over the true class's row) or precision (``axis=0``) of class ``c``."""
    total = conf[c].sum() if axis == 1 else conf[:, c].sum()
    return float(conf[c, c] / total) if total else float("nan")


def _export(model: Any, cfg: ShapeTrainConfig, path: Path, meta: dict[str, str]) -> None:
    import io
    import warnings

    import onnx
    import torch

    from stent_instantiation.train.export import OPSET
    from stent_instantiation.train.onnx_metadata import set_metadata

    model.eval()
    x = torch.zeros(2, len(PATCH_CHANNELS), cfg.patch_px, cfg.patch_px)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (x,),
            buf,
            input_names=["patches"],
            output_names=["logits"],
            dynamic_axes={"patches": {0: "n"}, "logits": {0: "n"}},
            opset_version=OPSET,
            dynamo=False,
            do_constant_folding=True,
        )
    proto = onnx.load_from_string(buf.getvalue())
    set_metadata(proto, meta, keep=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(proto, str(path))


def train_shape_classifier(
    cfg: ShapeTrainConfig,
    out_dir: Path,
    network: Path = DEFAULT_MODEL_PATH,
    log: Any = sys.stderr,
    command: str = "",
) -> dict[str, Any]:
    """Collect the patches, train, calibrate, export ``out_dir/marker_shape_classifier.onnx``.

    Returns the result record (also written to ``out_dir/result.json``): validation
    accuracy, negative log-likelihood before and after the temperature, the confusion
    matrix (rows: true shape), the data sizes, the wall time.
    """
    import torch

    start = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    recorder = PatchRecorder(cfg.patch_px)
    detector = MarkerDetector.load(
        network, fallback=False, candidates=None, shape_classifier=recorder
    )
    conditions = shape_conditions(network)
    source = FrameSource(conditions, contrast_noise=detector.contrast_noise)
    train = collect_patches(
        detector,
        source,
        np.random.default_rng([TRAIN_TAG, cfg.seed]),
        cfg.train_frames,
        log,
        "training frames",
    )
    val = collect_patches(
        detector,
        source,
        np.random.default_rng([VAL_TAG, cfg.seed]),
        cfg.val_frames,
        log,
        "validation frames",
    )
    k = len(MARKER_SHAPES) + 1  # the shapes and "pair"
    model = _model(cfg, k)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, len(train.label) // cfg.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch, pct_start=0.15
    )
    g = torch.Generator().manual_seed(cfg.seed)
    x_all = torch.from_numpy(train.patches)
    y_all = torch.from_numpy(train.label)
    loss_fn = torch.nn.CrossEntropyLoss()
    history = []
    for epoch in progress(range(cfg.epochs), desc="epochs", file=log, unit="epoch"):
        model.train()
        order = torch.randperm(len(y_all), generator=g)
        total = 0.0
        for s in range(steps_per_epoch):
            sel = order[s * cfg.batch : (s + 1) * cfg.batch]
            xb = _augment(x_all[sel], g)
            loss = loss_fn(model(xb), y_all[sel])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item()
        z = _logits(model, val.patches)
        acc = float(np.mean(z.argmax(1) == val.label)) if len(val.label) else float("nan")
        history.append({"epoch": epoch, "train_loss": total / steps_per_epoch, "val_accuracy": acc})
        print(
            f"epoch {epoch}: loss {total / steps_per_epoch:.4f}, val accuracy {acc:.4f}", file=log
        )
    z = _logits(model, val.patches)
    temperature = fit_temperature(z, val.label)
    idx = np.arange(len(val.label))
    nll1 = float(-np.mean(np.log(softmax(z)[idx, val.label])))
    nll_t = float(-np.mean(np.log(softmax(z, temperature)[idx, val.label])))
    conf = _confusion(val.label, z.argmax(1), k)
    result: dict[str, Any] = {
        "config": asdict(cfg),
        "network": str(network),
        "network_sha256": sha256_of(network),
        "conditions": asdict(conditions),
        "train_patches": len(train.label),
        "train_markers": int(train.n_markers),
        "val_patches": len(val.label),
        "val_markers": int(val.n_markers),
        "val_accuracy": float(np.mean(z.argmax(1) == val.label)),
        "val_nll": nll1,
        "val_nll_calibrated": nll_t,
        "temperature": temperature,
        "confusion": conf.tolist(),
        "shape_names": list(MARKER_SHAPES),
        "classes": [*MARKER_SHAPES, PAIR_NAME],
        "pair_recall": _rate(conf, k - 1, axis=1),
        "pair_precision": _rate(conf, k - 1, axis=0),
        "train_pairs": int(np.sum(train.label == k - 1)),
        "val_pairs": int(np.sum(val.label == k - 1)),
        "train_pieces": int(train.piece.sum()),
        "history": history,
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "command": command,
        "wall_min": (time.perf_counter() - start) / 60.0,
    }
    meta = {
        "kind": "marker_shape_classifier",
        "shape_names": json.dumps(list(MARKER_SHAPES)),
        "patch_px": str(cfg.patch_px),
        "patch_channels": json.dumps(list(PATCH_CHANNELS)),
        "pair_class": "true",
        "temperature": f"{temperature:.6g}",
        "network_sha256": result["network_sha256"],
        "seed": str(cfg.seed),
        "config": json.dumps(asdict(cfg)),
        "val_accuracy": f"{result['val_accuracy']:.4f}",
        "command": command,
    }
    _export(model, cfg, out_dir / SHAPE_CLASSIFIER_PATH.name, meta)
    result["pair_threshold_tuning"] = tune_pair_threshold(
        out_dir / SHAPE_CLASSIFIER_PATH.name, network, cfg.seed, cfg.tune_frames, log
    )
    result["wall_min"] = (time.perf_counter() - start) / 60.0
    (out_dir / "result.json").write_text(json.dumps(result, indent=1))
    return result


def model_card(result: dict[str, Any], model_path: Path, heldout_md: str = "") -> str:
    """The Markdown model card of a trained classifier (``result``: its result record).

    ``heldout_md``: the held-out evaluation's Markdown
    (:mod:`stent_instantiation.evaluation.detection` ``--coded --detectors shapes``),
    appended when given.
    """
    cfg = result["config"]
    c = result["conditions"]
    classes = result["classes"]
    conf = np.asarray(result["confusion"])
    n_params = result.get("parameters", 0)
    size_kb = model_path.stat().st_size / 1024 if model_path.is_file() else float("nan")
    lines = [
        f"# {model_path.name} — patch classifier of marker shapes",
        "",
        "Model card (written by `stent_instantiation.train.shape_classifier --ship`; details in "
        '`docs/detection.md`, "Shape-coded markers").',
        "",
        "## What it is",
        "",
        f"- File: `{model_path.name}`, {size_kb:.0f} kB, {n_params:,} parameters, ONNX opset 17, "
        "onnxruntime CPU.",
        f"- Input `patches` (n, 3, {cfg['patch_px']}, {cfg['patch_px']}): around each "
        "detection at the marker network's resolution, the normalised image minus the "
        "detector's local background, the contrast channel and the network's marker "
        "probability (`detect.shape_classifier.shape_patches`). Output `logits` "
        f"(n, {len(classes)}): {', '.join(classes)}; divided by the temperature "
        f"{result['temperature']:.4g} (metadata) before the softmax.",
        f"- Architecture: two pairs of 3 x 3 convolutions ({cfg['width']} and "
        f"{2 * cfg['width']} channels, batch norm, ReLU, 2 x 2 max pooling), a hidden layer "
        f"of {cfg['hidden']} units (dropout 0.2), the output layer.",
        "- Applied after `models/marker_unet.onnx` only (metadata `network_sha256` "
        f"{result['network_sha256'][:16]}...): every unsplit component of its marker mask "
        "is read once (`pair`: it holds several markers and is split), then every marker "
        "for its shape (`Detections.shape_probs`, `pair` left out).",
        "",
        "## Training",
        "",
        f"- Command: `{result['command']}`",
        f"- Seed {cfg['seed']}; wall time {result['wall_min']:.1f} min on this project's 2-core "
        "CPU machine (no GPU); PyTorch, AdamW (lr "
        f"{cfg['lr']:g}, one-cycle, weight decay {cfg['weight_decay']:g}), {cfg['epochs']} "
        f"epochs, batches of {cfg['batch']}, cross-entropy under the 8 rotations and "
        "reflections of the square; temperature fitted on the validation patches.",
        f"- Data: {cfg['train_frames']} simulated training frames and {cfg['val_frames']} "
        "validation frames (separate seed streams) of the shape-coded grafts "
        f"{', '.join(c['grafts'])} (uniformly); deployment presets {', '.join(c['presets'])} "
        f"(uniformly); {c['quanta'][0]:g}-{c['quanta'][1]:g} quanta/px (log-uniform); "
        f"motion blur on {100 * c['p_motion']:.0f} % of the frames; procedural background on "
        f"{100 * c['p_procedural']:.0f} % (else the CT bank); contrast-filled aorta on "
        f"{100 * c['p_contrast']:.0f} %; a delivery catheter on {100 * c['p_catheter']:.0f} %; "
        f"distractor markers on {100 * c['p_distractors']:.0f} % of the scenes; views "
        f"{c['primary_deg'][0]:g}..{c['primary_deg'][1]:g} deg primary, "
        f"{c['secondary_deg'][0]:g}..{c['secondary_deg'][1]:g} deg secondary. The "
        "real-radiograph bank is never used.",
        f"- Patches: {result['train_patches']:,} for training ({result['train_pairs']:,} `pair`, "
        f"{result['train_pieces']:,} pieces of split pairs, the rest single markers), "
        f"{result['val_patches']:,} for validation ({result['val_pairs']:,} `pair`).",
        "",
        "## Validation (simulated, separate stream)",
        "",
        f"Accuracy {100 * result['val_accuracy']:.2f} %; negative log-likelihood "
        f"{result['val_nll']:.4f} -> {result['val_nll_calibrated']:.4f} with the temperature; "
        f"`pair` recall {100 * result['pair_recall']:.1f} %, precision "
        f"{100 * result['pair_precision']:.1f} %.",
        "",
    ]
    tuning = result.get("pair_threshold_tuning")
    if tuning:
        grid = "; ".join(
            f"{g['threshold']:g}: {g['recall']:.2f} %, {g['fp_per_frame']:.2f} FP"
            for g in tuning["grid"]
        )
        lines += [
            f"`pair_threshold_rule` {tuning['chosen']:g} (metadata), chosen on "
            f"{tuning['frames']} frames of their own stream: the most markers found within "
            f"1 mm less false detections (recall, false positives per frame: {grid}).",
            "",
        ]
    lines += [
        "| true \\ read | " + " | ".join(classes) + " |",
        "|---" * (len(classes) + 1) + "|",
    ]
    for name, row in zip(classes, conf, strict=True):
        lines.append(f"| {name} | " + " | ".join(str(int(v)) for v in row) + " |")
    if heldout_md:
        body = heldout_md.strip()
        if body.startswith("# "):  # the report's own title
            body = body.split("\n", 1)[1].strip()
        lines += ["", "## Held-out test set of the shape-coded grafts", "", body]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    defaults = ShapeTrainConfig()
    ap.add_argument("--out", type=Path, default=Path("runs/shape_classifier"))
    ap.add_argument("--network", type=Path, default=DEFAULT_MODEL_PATH)
    for name in (
        "seed",
        "train_frames",
        "val_frames",
        "tune_frames",
        "patch_px",
        "width",
        "hidden",
        "epochs",
        "batch",
        "threads",
    ):
        ap.add_argument(f"--{name.replace('_', '-')}", type=int, default=getattr(defaults, name))
    for name in ("lr", "weight_decay"):
        ap.add_argument(f"--{name.replace('_', '-')}", type=float, default=getattr(defaults, name))
    ap.add_argument(
        "--ship",
        action="store_true",
        help=f"copy the model to {SHAPE_CLASSIFIER_PATH} after training",
    )
    args = ap.parse_args(argv)
    cfg = ShapeTrainConfig(**{f: getattr(args, f) for f in ShapeTrainConfig.__dataclass_fields__})
    if cfg.patch_px % 4 or cfg.patch_px < 8:
        ap.error(f"--patch-px must be a multiple of 4 and >= 8, got {cfg.patch_px}")
    command = " ".join(
        ["python -m stent_instantiation.train.shape_classifier", *(argv or sys.argv[1:])]
    )
    result = train_shape_classifier(cfg, args.out, args.network, command=command)
    print(
        f"validation: accuracy {result['val_accuracy']:.4f}, NLL {result['val_nll']:.4f} -> "
        f"{result['val_nll_calibrated']:.4f} at temperature {result['temperature']:.3f}; "
        f"pair recall {result['pair_recall']:.3f} precision {result['pair_precision']:.3f}; "
        f"{result['wall_min']:.1f} min"
    )
    if args.ship:
        shutil.copyfile(args.out / SHAPE_CLASSIFIER_PATH.name, SHAPE_CLASSIFIER_PATH)
        from stent_instantiation.evaluation.detection import main as evaluate_detection

        ev = args.out / "eval_coded"
        evaluate_detection(
            ["--coded", "--detectors", "shapes", "--out", str(ev), "--seed", "0", "--quiet"]
        )
        heldout = (ev / "detection_shapes.md").read_text("utf-8")
        card = SHAPE_CLASSIFIER_PATH.with_suffix(".md")
        card.write_text(model_card(result, SHAPE_CLASSIFIER_PATH, heldout), "utf-8")
        print(f"shipped: {SHAPE_CLASSIFIER_PATH} and its card {card.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
