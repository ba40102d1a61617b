"""The command line of :mod:`stent_instantiation.train.train_unet`: options -> TrainConfig.

``python -m stent_instantiation.train.train_unet [options]`` parses its options here
(:func:`_parse`), trains (:func:`~stent_instantiation.train.train_unet.train`) and, with
``--ship``, ships the result (:mod:`stent_instantiation.train.ship`).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import replace

from stent_instantiation.detect.preprocessing import CONTRAST_NOISE_MODES
from stent_instantiation.train import train_unet
from stent_instantiation.train.data import CODED_GRAFTS, AugmentOptions, FrameConditions
from stent_instantiation.train.models import FastUNetConfig
from stent_instantiation.train.ship import ship
from stent_instantiation.train.train_unet import TrainConfig, train

__all__ = ["main"]


def _parse(argv: Sequence[str] | None) -> tuple[TrainConfig, argparse.Namespace]:
    """The run's configuration and the parsed arguments of the command line ``argv``."""
    d = TrainConfig()
    p = _parser(d)
    a = p.parse_args(argv)
    try:
        quanta = tuple(float(q) for q in a.quanta.split(","))
    except ValueError:
        quanta = ()
    if len(quanta) != 2 or not 0 < quanta[0] <= quanta[1] or not math.isfinite(quanta[1]):
        p.error(f"--quanta must be LO,HI with 0 < LO <= HI, got {a.quanta!r}")
    return _config(a, d.conditions, quanta), a


def _parser(d: TrainConfig) -> argparse.ArgumentParser:
    """The command line's parser, with ``d``'s values as the defaults."""
    p = argparse.ArgumentParser(description=train_unet.__doc__.splitlines()[0])
    p.add_argument("--out", default=d.out, help="output folder")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--epochs-weighted", type=int, default=d.epochs_weighted)
    p.add_argument("--epochs-focal", type=int, default=d.epochs_focal)
    p.add_argument("--frames-per-epoch", type=int, default=d.frames_per_epoch)
    p.add_argument("--steps-per-epoch", type=int, default=d.steps_per_epoch)
    p.add_argument("--batch", type=int, default=d.batch)
    p.add_argument("--crop", type=int, default=d.augment.crop_px, help="crop side, px")
    p.add_argument("--lr-weighted", type=float, default=d.lr_weighted)
    p.add_argument("--lr-focal", type=float, default=d.lr_focal)
    p.add_argument("--density-weight", type=float, default=d.density_weight)
    p.add_argument("--distractor-weight", type=float, default=d.distractor_weight)
    dc = d.conditions
    p.add_argument(
        "--graft-weights",
        default=",".join(map(str, dc.graft_weights)) if dc.graft_weights else "uniform",
        help="probabilities of the grafts (iliac,fenestrated,thoracic; with --shapes their "
        "_coded variants), or 'uniform'",
    )
    p.add_argument("--p-distractors", type=float, default=dc.p_distractors)
    p.add_argument("--p-motion", type=float, default=dc.p_motion)
    p.add_argument(
        "--p-texture",
        type=float,
        default=dc.p_texture,
        help="frames with random vessels, dots and mottle in the background",
    )
    p.add_argument(
        "--p-window",
        type=float,
        default=dc.p_window,
        help="frames whose background contrast is scaled (--window-gain)",
    )
    p.add_argument(
        "--p-clutter",
        type=float,
        default=dc.p_clutter,
        help="frames with devices, plaque, branch vessels and detector artefacts",
    )
    p.add_argument(
        "--p-marker-form",
        type=float,
        default=dc.p_marker_form,
        help="frames whose markers are spheres or cylinders of 0.8-3 mm",
    )
    p.add_argument(
        "--window-gain",
        default=",".join(f"{g:g}" for g in dc.window_gain),
        help="range LO,HI of that scale (log-uniform)",
    )
    p.add_argument(
        "--quanta",
        default=",".join(f"{q:g}" for q in dc.quanta),
        help="dose range LO,HI (quanta per pixel behind the patient, drawn log-uniformly)",
    )
    p.add_argument("--no-density", action="store_true", help="no density head")
    p.add_argument("--no-baseline", action="store_true", help="skip the weighted baseline")
    p.add_argument("--widths", default=",".join(map(str, d.network.widths)))
    p.add_argument("--blocks-per-level", type=int, default=d.network.blocks_per_level)
    p.add_argument(
        "--input-channels",
        type=int,
        default=d.network.in_channels,
        choices=(1, 2),
        help="1: normalised image; 2: plus its local contrast (detect.network_input)",
    )
    p.add_argument("--val-frames", type=int, default=d.val_frames)
    p.add_argument("--threads", type=int, default=d.threads, help="torch threads")
    p.add_argument(
        "--shapes",
        action="store_true",
        help="train the shapes network (shape head, shape-coded grafts, no baseline)",
    )
    p.add_argument("--shape-weight", type=float, default=d.shape_weight)
    p.add_argument(
        "--contrast-noise",
        default=d.contrast_noise,
        choices=CONTRAST_NOISE_MODES,
        help="the contrast channel's noise level: mad (shipped models) or diff",
    )
    p.add_argument(
        "--init-from",
        default=None,
        help="start from this exported ONNX model of the same backbone (batch norms frozen)",
    )
    p.add_argument(
        "--ship", action="store_true", help="copy the models into the package, evaluate, card"
    )
    return p


def _config(a: argparse.Namespace, dc: FrameConditions, quanta: tuple[float, ...]) -> TrainConfig:
    """The :class:`TrainConfig` of parsed arguments ``a`` (``dc``: the default conditions)."""
    return TrainConfig(
        out=a.out,
        seed=a.seed,
        epochs_weighted=a.epochs_weighted,
        epochs_focal=a.epochs_focal,
        frames_per_epoch=a.frames_per_epoch,
        steps_per_epoch=a.steps_per_epoch,
        batch=a.batch,
        lr_weighted=a.lr_weighted,
        lr_focal=a.lr_focal,
        density_weight=a.density_weight,
        distractor_weight=a.distractor_weight,
        density_head=not a.no_density,
        baseline=not a.no_baseline,
        val_frames=a.val_frames,
        threads=a.threads,
        network=FastUNetConfig(
            widths=tuple(int(w) for w in a.widths.split(",")),
            blocks_per_level=a.blocks_per_level,
            in_channels=a.input_channels,
        ),
        augment=AugmentOptions(crop_px=a.crop),
        shapes=a.shapes,
        shape_weight=a.shape_weight,
        init_from=a.init_from,
        contrast_noise=a.contrast_noise,
        conditions=replace(
            dc,
            grafts=CODED_GRAFTS if a.shapes else dc.grafts,
            # The shape network was trained on the calibrated drift ("paper"); the plain
            # models on the isotropic one (the default presets, FrameConditions).
            presets=("paper", "mild") if a.shapes else dc.presets,
            graft_weights=None
            if a.graft_weights == "uniform"
            else tuple(float(w) for w in a.graft_weights.split(",")),
            p_distractors=a.p_distractors,
            p_motion=a.p_motion,
            quanta=quanta,
            p_texture=a.p_texture,
            p_window=a.p_window,
            p_clutter=a.p_clutter,
            p_marker_form=a.p_marker_form,
            window_gain=tuple(float(g) for g in a.window_gain.split(",")),
        ),
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    cfg, args = _parse(argv)
    args_list = list(sys.argv[1:] if argv is None else argv)
    command = "nice -n 19 .venv/bin/python -m stent_instantiation.train.train_unet " + " ".join(
        args_list
    )
    result = train(cfg)
    print(f"trained in {result['wall_s'] / 60:.1f} min -> {cfg.out}", file=sys.stderr)
    if args.ship and cfg.shapes:
        from stent_instantiation.train.ship import ship_shapes

        evals = ship_shapes(result, command.replace("nice -n 19", "nice -n 10"))
        s = evals["shapes"]["overall"]
        print(
            f"shapes: IoU {s['iou_mean']:.3f}, recall {s['recall_1mm']:.4f}, "
            f"shape accuracy {s.get('shape_accuracy', float('nan')):.4f}",
            file=sys.stderr,
        )
    elif args.ship:
        evals = ship(result, command)
        for k, e in evals.items():
            s = e["overall"]
            print(
                f"{k}: IoU {s['iou_mean']:.3f}, recall {s['recall_1mm']:.4f}, "
                f"centre err {s['center_error_mm_median']:.3f} mm",
                file=sys.stderr,
            )
    return 0
