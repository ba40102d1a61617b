"""Shipping a trained marker model: into the package, evaluated, with its model card.

:func:`ship` copies the exported ONNX models into ``stent_instantiation/models/``,
evaluates them (and the classical detector) on the held-out test set
(:func:`stent_instantiation.evaluation.detection.evaluate_detector`) and writes the model
card ``marker_unet.md`` (:func:`model_card`). ``python -m
stent_instantiation.train.train_unet --ship`` runs it after training.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

from stent_instantiation.detect import DEFAULT_MM_PER_PX, DEFAULT_MODEL_PATH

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
    lines += _card_limits(evals)
    return "\n".join(lines) + "\n"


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
        "noise level (MAD). Outputs `probability` (1, 1, H, W) = sigmoid(logit) and "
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
        "- Trained and tested on simulated frames only (docs/simulator.md); real "
        "fluoroscopy will differ in noise texture, anatomy, devices and marker shapes.",
        "- Markers closer than about 1 mm in projection merge; they are counted and split, "
        "but their split centres are less accurate.",
        "- Distractor markers: with distractor pixels weighted as plain background this "
        "model segments most of them as stent markers (the FP on the fenestrated graft); "
        "the hard-negative variant trades that for recall (docs/detection.md).",
        f"- Motion blur (5 px): recall {100 * motion_recall:.1f} % on those frames.",
    ]
