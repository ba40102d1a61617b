r"""Train the marker network with the paper's two-step schedule, and the weighted baseline.

Usage (the shipped model; see ``stent_instantiation/models/marker_unet.md``)::

    nice -n 19 .venv/bin/python -m stent_instantiation.train.train_unet \
        --out runs/marker_unet --seed 0 --ship

Steps (paper §II-D):

1. **weighted**: the network is trained with the weighted cross-entropy
   (``w`` = 30 markers, 1 background) from random initialisation;
2. **focal**: a copy continues from step 1 with the focal loss (``γ`` = 2, same
   weights) -> the shipped ``marker_unet.onnx``;
   **weighted (baseline)**: another copy continues from step 1 with the weighted loss on
   exactly the same batches -> ``marker_unet_weighted.onnx``, the "Weighted U-Net" of the
   paper's comparison with the same amount of training.

Both networks also learn a marker-density head (mean squared error, weight
``--density-weight``) used to count markers in merged components. Data: simulated frames
rendered per epoch (:mod:`stent_instantiation.train.data`), crops with the paper's
rotation / flip augmentation. After each epoch the networks are validated on
``--val-frames`` full frames drawn from a separate stream (IoU over a threshold grid,
recall / precision within 1 mm, centre error); the log is ``OUT/log.csv``, checkpoints
``OUT/checkpoints/{stage}_epochNN.pt`` (and ``{stage}_last.pt``). At the end the mask
threshold that maximises the validation IoU is chosen per network and stored in the
exported ONNX models ``OUT/marker_unet.onnx`` and ``OUT/marker_unet_weighted.onnx``;
with ``--ship`` they are copied into ``stent_instantiation/models/`` with the model
card, after an evaluation on the held-out test set
(:func:`stent_instantiation.evaluation.detection.evaluate_detector`).

**Shapes network** (``--shapes``): the same backbone with ``K`` more output channels, the
logits of the marker shapes (:data:`~stent_instantiation.geometry.marker_shapes.
MARKER_SHAPES`), trained on frames of the shape-coded grafts
(:data:`~stent_instantiation.train.data.CODED_GRAFTS`) with the per-pixel shape
cross-entropy on the stent-marker pixels (:func:`~stent_instantiation.train.losses.
shape_loss`, weight ``--shape-weight``) added to both steps; no weighted baseline. The
shipped one starts from the shipped plain model (``--init-from``,
:mod:`~stent_instantiation.train.warm_start`: its backbone, marker and density weights,
batch norms frozen) and is trained with the focal step only. It is
exported as ``OUT/marker_unet_shapes.onnx`` (output ``shape_probs``, metadata
``shape_names``) and shipped with ``--ship`` as ``models/marker_unet_shapes.onnx`` with
its card ``marker_unet_shapes.md`` (:func:`stent_instantiation.train.ship.ship_shapes`).
The shipped one::

    nice -n 10 .venv/bin/python -m stent_instantiation.train.train_unet --shapes \
        --init-from stent_instantiation/models/marker_unet.onnx --out runs/shapes_warm \
        --seed 0 --widths 16,24,32,48,64 --p-motion 0.3 --quanta 50,800 \
        --epochs-weighted 0 --epochs-focal 12 --shape-weight 0.2 --steps-per-epoch 200 \
        --frames-per-epoch 120

(then shipped from its ``result.json``, :func:`~stent_instantiation.train.ship.ship_shapes`;
``--ship`` does both in one run).
"""

from __future__ import annotations

import copy
import csv
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch
from torch import nn

from stent_instantiation.detect import mm_per_px_at_isocenter
from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES
from stent_instantiation.progress import progress
from stent_instantiation.train.data import (
    TRAIN_SEED_TAG,
    VAL_SEED_TAG,
    AugmentOptions,
    FrameCache,
    FrameConditions,
    FrameSource,
    SampleFrame,
    conditions_metadata,
    render_frames,
)
from stent_instantiation.train.export import export_onnx
from stent_instantiation.train.losses import (
    DENSITY_SCALE,
    density_loss,
    focal_loss,
    pixel_weights,
    shape_loss,
    weighted_ce,
)
from stent_instantiation.train.models import (
    FastMarkerUNet,
    FastUNetConfig,
    ModelSpec,
    count_parameters,
)
from stent_instantiation.train.thresholds import (
    DEFAULT_VAL_FRAMES,
    THRESHOLDS,
    select_thresholds,
)
from stent_instantiation.train.warm_start import keep_frozen_batch_norm, warm_start


@dataclass
class TrainConfig:
    """Everything that defines a training run (stored in checkpoints and the model card).

    Attributes:
        out: output folder.
        seed: seed of every random stream (torch init, frames, crops).
        epochs_weighted: epochs of step 1 (weighted cross-entropy).
        epochs_focal: epochs of step 2 (focal loss; the baseline runs alongside).
        frames_per_epoch: frames rendered per epoch.
        steps_per_epoch: optimiser steps per epoch.
        batch: crops per step.
        lr_weighted: peak learning rate of step 1 (AdamW, warm-up then cosine).
        lr_focal: peak learning rate of step 2 (cosine).
        weight_decay: AdamW weight decay.
        density_weight: weight of the density head's loss.
        distractor_weight: loss weight of distractor pixels (background for the target;
            30 = the marker weight makes them hard negatives; 1 = plain background).
        density_head: train the second (density) head.
        baseline: train the weighted-loss baseline alongside step 2.
        val_frames: validation frames.
        threads: torch intra-op threads (1: on a shared 2-core machine two OpenMP threads
            slow a step down by more than 10 x whenever another job holds a core).
        network: :class:`FastUNetConfig` of the network.
        conditions: how frames are drawn.
        augment: crops and augmentation.
        shapes: train the shapes network (a shape head of ``len(MARKER_SHAPES)`` logits;
            needs the density head; no baseline).
        shape_weight: weight of the shape loss.
        contrast_noise: the contrast channel's noise level (``"mad"``, every shipped
            model; ``"diff"``: one texture hardly moves, docs/detection.md "Real anatomy");
            written to the model's metadata when not ``"mad"``.
        init_from: an exported ONNX model of the same backbone to start from
            (:func:`~stent_instantiation.train.warm_start.warm_start`; its batch norms
            then stay frozen), or None for a random initialisation.
    """

    out: str = "runs/marker_unet"
    seed: int = 0
    epochs_weighted: int = 10
    epochs_focal: int = 8
    frames_per_epoch: int = 150
    steps_per_epoch: int = 250
    batch: int = 12
    lr_weighted: float = 3e-3
    lr_focal: float = 1e-3
    weight_decay: float = 1e-4
    density_weight: float = 1.0
    distractor_weight: float = 1.0
    density_head: bool = True
    baseline: bool = True
    val_frames: int = DEFAULT_VAL_FRAMES
    threads: int = 1
    network: FastUNetConfig = field(default_factory=lambda: FastUNetConfig(in_channels=2))
    conditions: FrameConditions = field(default_factory=FrameConditions)
    augment: AugmentOptions = field(default_factory=AugmentOptions)
    shapes: bool = False
    shape_weight: float = 1.0
    init_from: str | None = None
    contrast_noise: str = "mad"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        d = asdict(self)
        d["network"] = self.network.to_dict()
        return d


# ---------------------------------------------------------------------- helpers


def lr_at(step: int, total: int, peak: float, warmup: int) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine decay to 2 % of ``peak``."""
    if step < warmup:
        return peak * (step + 1) / warmup
    t = (step - warmup) / max(1, total - warmup)
    return peak * (0.02 + 0.98 * 0.5 * (1.0 + math.cos(math.pi * min(t, 1.0))))


def _tensors(
    batch: tuple[np.ndarray, ...], distractor_weight: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Input, 0/1 target, density, per-pixel loss weights and shape targets of a batch.

    The shape targets are None for a batch without them (3 arrays).
    """
    img, lab, dens = batch[:3]
    labels = torch.from_numpy(lab)
    shapes = torch.from_numpy(batch[3].astype(np.int64)) if len(batch) > 3 else None
    return (
        torch.from_numpy(img),
        (labels == 1).float(),
        torch.from_numpy(dens),
        pixel_weights(labels, w_distractor=distractor_weight),
        shapes,
    )


LossFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor | None], torch.Tensor]


def train_step(
    net: nn.Module,
    opt: torch.optim.Optimizer,
    x: torch.Tensor,
    target: torch.Tensor,
    density: torch.Tensor,
    seg_loss: LossFn,
    density_weight: float,
    weight: torch.Tensor | None = None,
    shapes: torch.Tensor | None = None,
    shape_weight: float = 1.0,
) -> tuple[float, ...]:
    """One optimiser step; returns (segmentation loss, density loss[, shape loss]).

    ``weight``: per-pixel ``w_y`` (None: the paper's 30 / 1 from the target);
    ``shapes``: ``(B, H, W)`` shape targets of a shapes network (channels ``2 ..``),
    trained with :func:`shape_loss` times ``shape_weight``.
    """
    net.train()
    keep_frozen_batch_norm(net)
    y = net(x)
    ls = seg_loss(y[:, 0], target, weight)
    ld = density_loss(y[:, 1], density) if y.shape[1] > 1 else torch.zeros(())
    loss = ls + density_weight * ld
    lsh = None
    if shapes is not None and y.shape[1] > 2:
        lsh = shape_loss(y[:, 2:], shapes)
        loss = loss + shape_weight * lsh
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    if lsh is None:
        return float(ls.detach()), float(ld.detach())
    return float(ls.detach()), float(ld.detach()), float(lsh.detach())


@torch.no_grad()
def predict(net: nn.Module, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Probability and density ``(H, W)`` of a network input ``(C, H, W)``.

    ``H`` and ``W`` must be multiples of the network's stride; density None without a
    density head.
    """
    net.eval()
    y = net(torch.from_numpy(np.ascontiguousarray(inputs))[None])[0]
    prob = torch.sigmoid(y[0]).numpy()
    dens = (torch.relu(y[1]) / DENSITY_SCALE).numpy() if y.shape[0] > 1 else None
    return prob, dens


def validate(
    net: nn.Module, frames: Sequence[SampleFrame], thresholds: Sequence[float] = THRESHOLDS
) -> dict[str, Any]:
    """Validation of ``net`` over full frames.

    :func:`~stent_instantiation.train.thresholds.select_thresholds`: the mask threshold
    with the highest mean IoU, the detection threshold and counting rule with the highest
    F2 within 1 mm.
    """
    return select_thresholds(lambda x: predict(net, x), frames, thresholds)


@torch.no_grad()
def validate_shapes(net: nn.Module, frames: Sequence[SampleFrame]) -> dict[str, Any]:
    """Per-pixel shape accuracy of a shapes network over the stent-marker pixels.

    Returns ``{"pixel_accuracy", "confusion"}``: the share of marker pixels whose most
    probable shape is the true one, and the ``(K, K)`` pixel counts (rows: true shape).
    """
    net.eval()
    k = len(MARKER_SHAPES)
    conf = np.zeros((k, k), dtype=np.int64)
    for f in frames:
        if f.shapes is None:
            continue
        y = net(torch.from_numpy(np.ascontiguousarray(f.inputs.transpose(2, 0, 1)))[None])[0]
        if y.shape[0] < 2 + k:
            break
        pred = y[2 : 2 + k].argmax(dim=0).numpy()
        sel = f.shapes > 0
        np.add.at(conf, (f.shapes[sel].astype(np.int64) - 1, pred[sel]), 1)
    total = int(conf.sum())
    acc = float(np.trace(conf) / total) if total else float("nan")
    return {"pixel_accuracy": acc, "confusion": conf.tolist()}


CSV_FIELDS = [
    "stage",
    "epoch",
    "step",
    "wall_s",
    "lr",
    "seg_loss",
    "density_loss",
    "val_iou_at_0.5",
    "val_iou_best",
    "val_mask_threshold",
    "val_detection",
    "val_recall_1mm",
    "val_precision_1mm",
    "val_fp_per_frame",
    "val_center_err_px_median",
    "shape_loss",
    "val_shape_pixel_accuracy",
]


class CsvLog:
    """Appends one row per stage and epoch to ``path`` (header written once)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        with path.open("w", newline="", encoding="utf-8") as fh:
            csv.writer(fh).writerow(CSV_FIELDS)

    def row(self, **values: Any) -> None:
        """Write a row (missing fields empty; floats with 6 significant digits)."""
        cells = []
        for k in CSV_FIELDS:
            v = values.get(k, "")
            cells.append(f"{v:.6g}" if isinstance(v, float) else v)
        with self.path.open("a", newline="", encoding="utf-8") as fh:
            csv.writer(fh).writerow(cells)


def save_checkpoint(path: Path, net: nn.Module, cfg: TrainConfig, extra: dict[str, Any]) -> None:
    """``{"model_spec", "state_dict", "config", **extra}`` with ``torch.save``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    spec = ModelSpec("fast", net.config.to_dict())  # type: ignore[union-attr]
    torch.save(
        {
            "model_spec": asdict(spec),
            "state_dict": net.state_dict(),
            "config": cfg.to_dict(),
            **extra,
        },
        path,
    )


def load_checkpoint(path: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    """The network of a checkpoint (eval mode) and the checkpoint dict."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    net = ModelSpec(**ck["model_spec"]).build()
    net.load_state_dict(ck["state_dict"])
    return net.eval(), ck


# ---------------------------------------------------------------------- training


@dataclass
class StageState:
    """One network being trained in a stage."""

    name: str
    net: nn.Module
    opt: torch.optim.Optimizer
    loss: LossFn
    seg: list[float] = field(default_factory=list)
    dens: list[float] = field(default_factory=list)
    shape: list[float] = field(default_factory=list)
    history: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class _Run:
    """What every stage of one training run shares."""

    cfg: TrainConfig
    source: FrameSource
    val: Sequence[SampleFrame]
    csv_log: CsvLog
    t_start: float
    log: TextIO | None


def _run_stage(
    run: _Run,
    states: Sequence[StageState],
    first_epoch: int,
    n_epochs: int,
    peak_lr: float,
    warmup: int,
) -> None:
    """Train ``states`` (one or several networks on the same batches) for ``n_epochs``.

    Epoch ``e`` renders its frames from the stream ``[TRAIN_SEED_TAG, seed, e]`` and
    draws its batches from ``[TRAIN_SEED_TAG, seed, e, 1]``; the learning rate follows
    :func:`lr_at` over the stage's steps. After each epoch every network is validated,
    logged and checkpointed.
    """
    cfg = run.cfg
    total = n_epochs * cfg.steps_per_epoch
    step = 0
    for e in range(first_epoch, first_epoch + n_epochs):
        frames = render_frames(
            run.source,
            np.random.default_rng([TRAIN_SEED_TAG, cfg.seed, e]),
            cfg.frames_per_epoch,
            run.log,
            label=f"epoch {e + 1:2d} render",
        )
        cache = FrameCache(frames, cfg.augment)
        brng = np.random.default_rng([TRAIN_SEED_TAG, cfg.seed, e, 1])
        names = "+".join(s.name for s in states)
        bar = progress(
            total=cfg.steps_per_epoch, desc=f"epoch {e + 1:2d} {names}", file=run.log, unit="step"
        )
        for s in states:
            s.seg.clear()
            s.dens.clear()
            s.shape.clear()
        lr = peak_lr
        for _ in range(cfg.steps_per_epoch):
            lr = lr_at(step, total, peak_lr, warmup)
            batch = (cache.batch_with_shapes if cfg.shapes else cache.batch)(brng, cfg.batch)
            _step_all(states, cfg, batch, lr)
            step += 1
            running = {s.name: f"{float(np.mean(s.seg[-50:])):.4f}" for s in states}
            bar.set_postfix(running, refresh=False)
            bar.update(1)
        bar.close()
        for s in states:
            _end_of_epoch(run, s, e, step, lr)


def _step_all(
    states: Sequence[StageState],
    cfg: TrainConfig,
    batch: tuple[np.ndarray, ...],
    lr: float,
) -> None:
    """One optimiser step of every network of ``states`` on ``batch``, at ``lr``."""
    x, target, density, weight, shapes = _tensors(batch, cfg.distractor_weight)
    for s in states:
        for g in s.opt.param_groups:
            g["lr"] = lr
        losses = train_step(
            s.net,
            s.opt,
            x,
            target,
            density,
            s.loss,
            cfg.density_weight,
            weight,
            shapes,
            cfg.shape_weight,
        )
        s.seg.append(losses[0])
        s.dens.append(losses[1])
        if len(losses) > 2:
            s.shape.append(losses[2])


def _end_of_epoch(run: _Run, s: StageState, e: int, step: int, lr: float) -> None:
    """Validate ``s`` after epoch ``e``, log the row, save the checkpoints, report."""
    cfg = run.cfg
    v = validate(s.net, run.val)
    if cfg.shapes:
        v["shapes"] = validate_shapes(s.net, run.val)
    s.history.append(v)
    b = v["best"]
    run.csv_log.row(
        stage=s.name,
        epoch=e + 1,
        step=step,
        wall_s=time.perf_counter() - run.t_start,
        lr=lr,
        seg_loss=float(np.mean(s.seg)),
        density_loss=float(np.mean(s.dens)),
        **{"val_iou_at_0.5": v["iou_by_threshold"][0.5]},
        val_iou_best=b["iou"],
        val_mask_threshold=float(v["mask_threshold"]),
        val_detection=f"{v['detection_threshold']}/{v['count_by']}",
        val_recall_1mm=b["recall"],
        val_precision_1mm=b["precision"],
        val_fp_per_frame=b["fp_per_frame"],
        val_center_err_px_median=b["center_err_px_median"],
        shape_loss=float(np.mean(s.shape)) if s.shape else "",
        val_shape_pixel_accuracy=v["shapes"]["pixel_accuracy"] if "shapes" in v else "",
    )
    extra = {"stage": s.name, "epoch": e + 1, "validation": v}
    ck = Path(cfg.out) / "checkpoints"
    save_checkpoint(ck / f"{s.name}_epoch{e + 1:02d}.pt", s.net, cfg, extra)
    save_checkpoint(ck / f"{s.name}_last.pt", s.net, cfg, extra)
    if run.log is not None:
        print(
            f"  {s.name}: val IoU {b['iou']:.3f} @ {v['mask_threshold']:.1f} "
            f"(@0.5 {v['iou_by_threshold'][0.5]:.3f}), recall {b['recall']:.4f} "
            f"@ {v['detection_threshold']:.1f}/{v['count_by']}, "
            f"FP/frame {b['fp_per_frame']:.2f}, "
            f"centre err {b['center_err_px_median']:.3f} px"
            + (f", shape pixel acc. {v['shapes']['pixel_accuracy']:.3f}" if "shapes" in v else ""),
            file=run.log,
            flush=True,
        )


def train(cfg: TrainConfig, log: TextIO | None = sys.stderr) -> dict[str, Any]:
    """Run the whole schedule (``log``: progress and messages; None: quiet).

    Returns:
        ``{"focal": {...}, "weighted": {...}, ...}`` with the exported model paths,
        their thresholds and the last validation.
    """
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    t_start = time.perf_counter()
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=1) + "\n", "utf-8")
    source = FrameSource(cfg.conditions, cfg.network.in_channels, contrast_noise=cfg.contrast_noise)
    val = render_frames(
        source, np.random.default_rng([VAL_SEED_TAG, cfg.seed]), cfg.val_frames, log, "validation"
    )
    if cfg.shapes and not cfg.density_head:
        raise ValueError("TrainConfig.shapes needs the density head (density_head=True)")
    out_channels = (2 + len(MARKER_SHAPES)) if cfg.shapes else (2 if cfg.density_head else 1)
    net_cfg = FastUNetConfig.from_dict({**cfg.network.to_dict(), "out_channels": out_channels})
    net = FastMarkerUNet(net_cfg)
    if cfg.init_from:
        warm_start(net, cfg.init_from)
    if log is not None:
        print(f"network: {count_parameters(net):,} parameters, {net_cfg}", file=log)
    run = _Run(cfg, source, val, CsvLog(out / "log.csv"), t_start, log)

    def adamw(m: nn.Module) -> torch.optim.Optimizer:
        return torch.optim.AdamW(m.parameters(), lr=cfg.lr_weighted, weight_decay=cfg.weight_decay)

    step1 = StageState("weighted_step1", net, adamw(net), weighted_ce)
    warm = min(200, cfg.epochs_weighted * cfg.steps_per_epoch // 10 + 1)
    _run_stage(run, [step1], 0, cfg.epochs_weighted, cfg.lr_weighted, warm)
    focal_net = copy.deepcopy(net)
    states = [StageState("focal", focal_net, adamw(focal_net), focal_loss)]
    if cfg.baseline and not cfg.shapes:
        base_net = copy.deepcopy(net)
        states.append(StageState("weighted", base_net, adamw(base_net), weighted_ce))
    if cfg.epochs_focal > 0:
        _run_stage(run, states, cfg.epochs_weighted, cfg.epochs_focal, cfg.lr_focal, 1)
    result: dict[str, Any] = {
        "config": cfg.to_dict(),
        "network": net_cfg.to_dict(),
        "parameters": count_parameters(net),
        "mm_per_px_at_isocenter": mm_per_px_at_isocenter(source.carm),
    }
    for s in states:
        result[s.name] = _export(run, s, net_cfg)
    result["wall_s"] = time.perf_counter() - t_start
    (out / "result.json").write_text(json.dumps(result, indent=1, default=str) + "\n", "utf-8")
    return result


#: The exported model file of each stage that is shipped.
ONNX_NAMES = {"focal": "marker_unet.onnx", "weighted": "marker_unet_weighted.onnx"}
#: The exported file of the shapes network (its focal stage).
SHAPES_ONNX_NAME = "marker_unet_shapes.onnx"


def _export(run: _Run, s: StageState, net_cfg: FastUNetConfig) -> dict[str, Any]:
    """Export ``s``'s network to ONNX with its chosen thresholds; its entry of the result.

    The thresholds are those of its last validation (validated now if it has none).
    """
    cfg = run.cfg
    v = s.history[-1] if s.history else validate(s.net, run.val)
    thr = float(v["mask_threshold"])
    name = SHAPES_ONNX_NAME if cfg.shapes else ONNX_NAMES[s.name]
    path = export_onnx(
        s.net,
        Path(cfg.out) / name,
        stride=s.net.stride,  # type: ignore[arg-type]
        threshold=thr,
        metadata={
            "detection_threshold": f"{v['detection_threshold']:g}",
            "count_by": v["count_by"],
            "description": f"stent marker U-Net ({s.name} loss"
            + (", shape head" if cfg.shapes else "")
            + "), stent_instantiation",
            "loss": s.name,
            "seed": cfg.seed,
            "network": net_cfg.to_dict(),
            "conditions": conditions_metadata(cfg.conditions),
            "mm_per_px_at_isocenter": f"{mm_per_px_at_isocenter(run.source.carm):.9g}",
            **({"contrast_noise": cfg.contrast_noise} if cfg.contrast_noise != "mad" else {}),
        },
        shape_names=MARKER_SHAPES if cfg.shapes else (),
    )
    return {
        "onnx": str(path),
        "threshold": thr,
        "detection_threshold": v["detection_threshold"],
        "count_by": v["count_by"],
        "validation": v,
        "size_bytes": path.stat().st_size,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (:mod:`stent_instantiation.train.train_cli`)."""
    from stent_instantiation.train.train_cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    raise SystemExit(main())
