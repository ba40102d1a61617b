"""Shipping a trained marker model: into the package, evaluated, with its model card.

:func:`ship` copies the exported ONNX models into ``stent_instantiation/models/``,
evaluates them (and the classical detector) on the held-out test set
(:func:`stent_instantiation.evaluation.detection.evaluate_detector`) and writes the model
card ``marker_unet.md`` (:func:`model_card`); :func:`ship_shapes` does the same for the
shapes network (``marker_unet_shapes.onnx``, card ``marker_unet_shapes.md``) on the
shape-coded held-out set. ``python -m
stent_instantiation.train.train_unet --ship`` runs it after training.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

from stent_instantiation.detect import DEFAULT_MM_PER_PX, DEFAULT_MODEL_PATH
from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES

#: The package folder the shipped models go to.
SHIP_DIR = DEFAULT_MODEL_PATH.parent


def ship(result: dict[str, Any], command: str, dest: Path = SHIP_DIR, eval_seed: int = 0) -> dict:
    """Copy the exported models into the package, evaluate them, write the model card.

    The evaluation is on the held-out set; the card is ``marker_unet.md``. Returns the
    evaluation results.
    """
    from stent_instantiation.evaluation.detection import evaluate_detector, heldout_frames

    dest.mkdir(parents=True, exist_ok=True)
    out = Path(result["config"]["out"])
    kinds = {
        "focal": ("onnx", "marker_unet.onnx"),
        "weighted": ("weighted", "marker_unet_weighted.onnx"),
    }
    frames = list(heldout_frames(eval_seed))
    evals = {}
    for stage, (kind, name) in kinds.items():
        if stage not in result:
            continue
        shutil.copyfile(result[stage]["onnx"], dest / name)
        evals[kind] = evaluate_detector(
            kind, out / "eval", eval_seed, model_path=dest / name, frames=frames
        )
    evals["classical"] = evaluate_detector("classical", out / "eval", eval_seed, frames=frames)
    # the held-out real-anatomy set (real radiographs behind the graft; never trained on)
    real = list(heldout_frames(eval_seed, background="radiograph"))
    evals["real"] = evaluate_detector(
        "onnx", out / "eval_real", eval_seed, model_path=dest / "marker_unet.onnx", frames=real
    )
    card = model_card(result, command, evals)
    (dest / "marker_unet.md").write_text(card, "utf-8")
    (out / "marker_unet.md").write_text(card, "utf-8")
    return evals


def model_card(result: dict[str, Any], command: str, evals: dict[str, dict]) -> str:
    """The Markdown model card of a training result and its held-out evaluation.

    Args:
        result: what :func:`stent_instantiation.train.train_unet.train` returned.
        command: the training command line.
        evals: the held-out evaluations by detector kind (``onnx``, ``weighted``,
            ``classical``), as :func:`ship` makes them.
    """
    from stent_instantiation.evaluation.detection import report_markdown

    lines = _card_model(result) + _card_training(result, command)
    lines += [
        "## Validation (simulated, separate stream, during training)",
        "",
        "| network | threshold | IoU | recall ≤1 mm | FP / frame | centre err. median px |",
        "|---|---|---|---|---|---|",
    ]
    for stage in ("focal", "weighted"):
        if stage in result:
            r = result[stage]
            b = r["validation"]["best"]
            lines.append(
                f"| {stage} | {r['threshold']:.2f} | {b['iou']:.3f} | {100 * b['recall']:.2f} % | "
                f"{b['fp_per_frame']:.2f} | {b['center_err_px_median']:.3f} |"
            )
    lines += ["", "## Held-out test set (the paper's 13-view protocol)", ""]
    ordered = [evals[k] for k in ("onnx", "weighted", "classical") if k in evals]
    body = report_markdown(
        ordered, "python -m stent_instantiation.evaluation.detection --out runs/eval --seed 0"
    )
    lines += body.splitlines()[2:]
    if "real" in evals:
        lines += [
            "",
            "## Held-out real-anatomy set (real radiographs, never trained on)",
            "",
            "The same protocol with real computed radiographs behind the graft "
            '(`sim.radiograph_bank`, docs/anatomy.md "Real radiographs").',
            "",
        ]
        body = report_markdown([evals["real"]], REAL_EVAL_COMMAND)
        lines += body.splitlines()[2:]
    lines += _card_limits(evals)
    return "\n".join(lines) + "\n"


#: The command that reproduces the card's real-anatomy evaluation.
REAL_EVAL_COMMAND = (
    "python -m stent_instantiation.evaluation.detection --real --detectors onnx unverified "
    "--out runs/eval_real --seed 0"
)


def _card_families(cond: dict[str, Any]) -> list[str]:
    """The card's line on the data families beyond the base recipe (empty: none)."""
    parts = []
    for key, text in (
        ("p_texture", "random anatomy texture (vessel trees, end-on vessels, mottle)"),
        ("p_window", "background contrast scaled by {window}"),
        ("p_clutter", "clutter (devices, plaque, branch vessels, detector / display artefacts)"),
        ("p_marker_form", "markers drawn as spheres or cylinders of {diameter} mm"),
    ):
        p = float(cond.get(key, 0.0) or 0.0)
        if p > 0:
            window = "{:g}-{:g} x".format(*cond.get("window_gain", (0, 0)))
            diameter = "{:g}-{:g}".format(*cond.get("marker_diameter_mm", (0, 0)))
            parts.append(f"{text.format(window=window, diameter=diameter)} on {100 * p:.0f} %")
    if not parts:
        return []
    return [
        "- Data families beyond the base recipe (each drawn independently per frame; "
        'docs/detection.md "Training data"): ' + "; ".join(parts) + "."
    ]


def _card_model(result: dict[str, Any]) -> list[str]:
    """The card's title and "What it is" section (lines)."""
    f = result["focal"]
    stride = 2 ** len(result["network"]["widths"])
    return [
        "# marker_unet.onnx — Focal U-Net stent-marker segmentation",
        "",
        "Model card (written by `stent_instantiation.train.train_unet --ship`; details in "
        "`docs/detection.md`).",
        "",
        "## What it is",
        "",
        f"- File: `marker_unet.onnx`, {f['size_bytes'] / 1e3:.0f} kB, "
        f"{result['parameters']:,} parameters, ONNX opset 17, onnxruntime CPU.",
        f"- Architecture: `FastMarkerUNet` {json.dumps(result['network'])}"
        f" (2×2 space-to-depth stem, depthwise-separable levels at 1/2..1/{stride} "
        "resolution, concatenated skips, pixel-shuffle head), output channels: marker "
        "logit and marker density.",
        f"- Input `image` (1, {result['network']['in_channels']}, H, W) float32, H and W "
        f"multiples of {stride} (`detect.network_input`; the detector pads): channel 0 the "
        "normalised frame "
        "`x = (I - p50) / (p99.5 - p0.5)` (percentiles of `I[::4, ::4]`, brighter = more "
        "attenuation), channel 1 its local contrast `x - opening11(x)` divided by 10 x its "
        + (
            "noise level (0.8 x the MAD of neighbouring-pixel differences / sqrt 2, metadata "
            "`contrast_noise` = diff). "
            if result.get("config", {}).get("contrast_noise", "mad") == "diff"
            else "noise level (MAD). "
        )
        + "Outputs `probability` (1, 1, H, W) = sigmoid(logit) and "
        "`density` (1, 1, H, W), markers per pixel.",
        f"- Pixel size {result.get('mm_per_px_at_isocenter', DEFAULT_MM_PER_PX):.3f} mm at "
        "the isocentre (metadata `mm_per_px_at_isocenter`, the training frames'); frames "
        "whose pixels differ by more than 1.2 x are resampled to it by the detector.",
        f"- Detection threshold {f['detection_threshold']:.2f}, merged markers counted by "
        f"`{f['count_by']}` (chosen on the validation frames for the highest F2).",
        f"- Mask threshold (chosen on the validation frames for the highest IoU): "
        f"{f['threshold']:.2f} (in the model metadata).",
        "- Target: stent markers vs everything else; distractor markers (commercial gold "
        "markers at the fenestrations) are background.",
        "",
    ]


def _card_training(result: dict[str, Any], command: str) -> list[str]:
    """The card's "Training" section (lines)."""
    cfg = result["config"]
    cond = cfg["conditions"]
    gw = cond.get("graft_weights")
    grafts = "uniformly" if not gw else "probabilities " + ", ".join(f"{w:g}" for w in gw)
    return [
        "## Training",
        "",
        f"- Command: `{command}`",
        f"- Seed {cfg['seed']}; wall time {result['wall_s'] / 60:.1f} min on this project's "
        "2-core CPU machine (no GPU, other jobs running).",
        f"- Step 1: weighted cross-entropy (w = 30 markers, 1 background), "
        f"{cfg['epochs_weighted']} epochs x {cfg['steps_per_epoch']} steps, AdamW, peak lr "
        f"{cfg['lr_weighted']:g}, warm-up then cosine.",
        f"- Step 2: focal loss (γ = 2, same weights) from step 1, {cfg['epochs_focal']} epochs "
        f"x {cfg['steps_per_epoch']} steps, peak lr {cfg['lr_focal']:g}, cosine. The weighted "
        "baseline (`marker_unet_weighted.onnx`) continues step 1 with the weighted loss on "
        "the same batches.",
        f"- Density head: MSE on the density scaled to a unit peak, weight "
        f"{cfg['density_weight']:g}.",
        f"- Batches of {cfg['batch']} crops of {cfg['augment']['crop_px']} px; "
        f"{cfg['frames_per_epoch']} new simulated frames per epoch "
        f"({(cfg['epochs_weighted'] + cfg['epochs_focal']) * cfg['frames_per_epoch']} in all): "
        f"iliac / fenestrated / thoracic grafts ({grafts}), primary -90..90°, secondary "
        f"±25°, 'paper' or 'mild' deployments, {cond['quanta'][0]:g}-{cond['quanta'][1]:g} "
        "quanta/px (log-uniform), distractors on "
        f"{100 * cond['p_distractors']:.0f} % of the scenes (the fenestrated graft's), "
        f"motion 1-6 px on {100 * cond['p_motion']:.0f} %, procedural background on "
        f"{100 * cond['p_procedural']:.0f} % (else real anatomy), contrast on "
        f"{100 * cond['p_contrast']:.0f} %, catheter on {100 * cond['p_catheter']:.0f} %; "
        "rotations in 15° steps (oblique ones on 25 % of the crops) and flips.",
        *_card_families(cond),
        f"- Loss weights: markers 30, background 1, distractor pixels "
        f"{cfg['distractor_weight']:g} (distractors are background for the target).",
        "",
    ]


def _card_limits(evals: dict[str, dict]) -> list[str]:
    """The card's "Limits" section (lines)."""
    motion_recall = evals["onnx"]["motion"]["recall_1mm"] if "onnx" in evals else math.nan
    return [
        "",
        "## Limits",
        "",
        "- Trained on simulated frames only (docs/simulator.md); tested on simulated "
        "frames and on simulated stent grafts in front of two real radiographs (a chest and "
        "a leg); real fluoroscopy will differ further in noise texture, devices and "
        "display processing.",
        "- Markers closer than about 1 mm in projection merge; they are counted and split, "
        "but their split centres are less accurate.",
        "- Distractor markers: with distractor pixels weighted as plain background this "
        "model segments most of them as stent markers (the FP on the fenestrated graft); "
        "the hard-negative variant trades that for recall (docs/detection.md).",
        f"- Motion blur (5 px): recall {100 * motion_recall:.1f} % on those frames.",
    ]


#: The shipped shapes network and its model card.
SHAPES_MODEL_NAME = "marker_unet_shapes.onnx"
SHAPES_CARD_NAME = "marker_unet_shapes.md"
#: The command that reproduces the card's held-out evaluation.
SHAPES_EVAL_COMMAND = (
    ".venv/bin/python -m stent_instantiation.evaluation.detection --coded "
    "--detectors shapes onnx --out runs/eval_coded --seed 0"
)


def ship_shapes(
    result: dict[str, Any], command: str, dest: Path = SHIP_DIR, eval_seed: int = 0
) -> dict:
    """Ship the shapes network: copy it, evaluate it, write its model card.

    ``marker_unet_shapes.onnx`` goes into the package; it and the plain model are
    evaluated on the held-out set of the shape-coded grafts
    (:data:`~stent_instantiation.evaluation.detection.CODED_TEST_GRAFTS`); the card is
    ``marker_unet_shapes.md`` (:func:`shapes_model_card`). Returns the evaluations
    (``shapes``, ``onnx``).
    """
    from stent_instantiation.evaluation.detection import (
        CODED_TEST_GRAFTS,
        evaluate_detector,
        heldout_frames,
    )

    dest.mkdir(parents=True, exist_ok=True)
    out = Path(result["config"]["out"])
    shutil.copyfile(result["focal"]["onnx"], dest / SHAPES_MODEL_NAME)
    frames = list(heldout_frames(eval_seed, grafts=CODED_TEST_GRAFTS))
    evals = {
        "shapes": evaluate_detector(
            "shapes_unet",
            out / "eval_coded",
            eval_seed,
            model_path=dest / SHAPES_MODEL_NAME,
            frames=frames,
        ),
        "onnx": evaluate_detector("onnx", out / "eval_coded", eval_seed, frames=frames),
    }
    card = shapes_model_card(result, command, evals)
    (dest / SHAPES_CARD_NAME).write_text(card, "utf-8")
    (out / SHAPES_CARD_NAME).write_text(card, "utf-8")
    return evals


def shapes_model_card(result: dict[str, Any], command: str, evals: dict[str, dict]) -> str:
    """The Markdown model card of the shapes network (:func:`ship_shapes`)."""
    from stent_instantiation.evaluation.detection import report_markdown

    f = result["focal"]
    cfg = result["config"]
    cond = cfg["conditions"]
    stride = 2 ** len(result["network"]["widths"])
    names = ", ".join(MARKER_SHAPES)
    lines = [
        "# marker_unet_shapes.onnx — Focal U-Net marker segmentation with a shape head",
        "",
        "Model card (written by `stent_instantiation.train.train_unet --shapes --ship`; "
        'details in `docs/detection.md`, "Shape-coded markers").',
        "",
        "## What it is",
        "",
        f"- File: `{SHAPES_MODEL_NAME}`, {f['size_bytes'] / 1e3:.0f} kB, "
        f"{result['parameters']:,} parameters, ONNX opset 17, onnxruntime CPU.",
        f"- Architecture: `FastMarkerUNet` {json.dumps(result['network'])} — the shipped "
        f"model's backbone (1/2..1/{stride} resolution) with {len(MARKER_SHAPES)} more "
        "output channels: marker logit, marker density and one logit per marker shape.",
        "- Input as `marker_unet.onnx` (`detect.network_input`). Outputs `probability` and "
        "`density` (1, 1, H, W) as the plain model, and `shape_logits_s2d` "
        "(1, 4 K, H/2, W/2): the shape logits before the pixel shuffle (channel 4k + 2i + j "
        f"at (h, w) is shape k at pixel (2h + i, 2w + j); {names}; metadata `shape_names`).",
        "- The detector (`MarkerDetector.load(shapes=True)`, or `MarkerDetector.for_design` "
        "for a shape-coded design) gives every detection `shape_probs`: the mean over the "
        "marker's pixels of the per-pixel softmax over the shapes.",
        f"- Detection threshold {f['detection_threshold']:.2f}, merged markers counted by "
        f"`{f['count_by']}`; mask threshold {f['threshold']:.2f} (both chosen on the "
        "validation frames, as for the plain model).",
        "",
        "## Training",
        "",
        f"- Command: `{command}`",
        f"- Seed {cfg['seed']}; wall time {result['wall_s'] / 60:.1f} min on this project's "
        "2-core CPU machine (no GPU, other jobs running).",
        (
            f"- Initialised from `{cfg['init_from']}` (`train.warm_start`: its folded "
            "weights loaded by position, batch norms frozen at identity, new shape logits "
            "random)."
            if cfg.get("init_from")
            else "- Random initialisation."
        ),
        f"- Step 1: weighted cross-entropy, {cfg['epochs_weighted']} epochs x "
        f"{cfg['steps_per_epoch']} steps (peak lr {cfg['lr_weighted']:g}); step 2: focal "
        f"loss, {cfg['epochs_focal']} epochs (peak lr {cfg['lr_focal']:g}); no "
        "weighted baseline. Both steps add the shape loss: the mean cross-entropy of the "
        "per-pixel shape softmax over the stent-marker pixels only, weight "
        f"{cfg.get('shape_weight', 1.0):g}; density head as the plain model.",
        f"- Batches of {cfg['batch']} crops of {cfg['augment']['crop_px']} px; "
        f"{cfg['frames_per_epoch']} new simulated frames per epoch "
        f"({(cfg['epochs_weighted'] + cfg['epochs_focal']) * cfg['frames_per_epoch']} in "
        f"all) of the shape-coded grafts {', '.join(cond['grafts'])} (uniformly), "
        f"{cond['quanta'][0]:g}-{cond['quanta'][1]:g} quanta/px, distractors on "
        f"{100 * cond['p_distractors']:.0f} % of the scenes, motion on "
        f"{100 * cond['p_motion']:.0f} %, otherwise the plain model's conditions.",
        "",
        "## Validation (simulated, separate stream, during training)",
        "",
    ]
    v = f["validation"]
    b = v["best"]
    acc = v.get("shapes", {}).get("pixel_accuracy", math.nan)
    lines += [
        f"IoU {b['iou']:.3f} at {f['threshold']:.2f}, recall ≤1 mm {100 * b['recall']:.2f} %, "
        f"FP / frame {b['fp_per_frame']:.2f}, shape accuracy per marker pixel "
        f"{100 * acc:.1f} %.",
        "",
        "## Held-out test set of the shape-coded grafts (the paper's 13-view protocol)",
        "",
    ]
    ordered = [evals[k] for k in ("shapes", "onnx") if k in evals]
    lines += report_markdown(ordered, SHAPES_EVAL_COMMAND).splitlines()[2:]
    lines += [
        "",
        "`onnx` is the plain model on the same frames (it has no shape head).",
        "",
        "## Limits",
        "",
        "- Simulated frames only; the shapes and their sizes are this project's choice "
        "(`geometry/marker_shapes.py`), not a manufacturer's.",
        "- A shape seen edge-on (a marker on the graft's side in the view) is foreshortened "
        "to a bar and cannot be told apart; the classifier must treat the probabilities "
        "as evidence, not as labels.",
        "- Distractor markers are not given a shape target (they are background).",
    ]
    return "\n".join(lines) + "\n"


#: The training command of the shipped shapes network (its card's "Command").
SHAPES_TRAIN_COMMAND = (
    "nice -n 10 .venv/bin/python -m stent_instantiation.train.train_unet --shapes "
    "--init-from stent_instantiation/models/marker_unet.onnx --out runs/shapes_warm --seed 0 "
    "--widths 16,24,32,48,64 --p-motion 0.3 --quanta 50,800 --epochs-weighted 0 "
    "--epochs-focal 12 --shape-weight 0.2 --steps-per-epoch 200 --frames-per-epoch 120"
)


def main(argv: list[str] | None = None) -> int:
    """``python -m stent_instantiation.train.ship [--shapes] OUT/result.json``: ship a run.

    Without ``--shapes`` the plain (focal + weighted) models of the run are shipped
    (:func:`ship`); ``--command`` is then required: the training command for the card.
    """
    import argparse

    p = argparse.ArgumentParser(description="ship a trained marker network from its result.json")
    p.add_argument("result", type=Path, help="the training run's result.json")
    p.add_argument("--shapes", action="store_true", help="the shapes network")
    p.add_argument("--command", default=None, help="its training command (for the card)")
    p.add_argument("--seed", type=int, default=0, help="held-out test-set seed")
    a = p.parse_args(argv)
    result = json.loads(a.result.read_text("utf-8"))
    if a.shapes:
        evals = ship_shapes(result, a.command or SHAPES_TRAIN_COMMAND, eval_seed=a.seed)
    else:
        if not a.command:
            p.error("--command (the training command line) is required for the plain models")
        evals = ship(result, a.command, eval_seed=a.seed)
    for k, e in evals.items():
        s = e["overall"]
        print(
            f"{k}: IoU {s['iou_mean']:.3f}, recall {s['recall_1mm']:.4f}, "
            f"FP/frame {s.get('false_positives_per_frame', math.nan):.2f}, "
            f"shape accuracy {s.get('shape_accuracy', math.nan):.4f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
