"""Diagnostic: how texture moves the network's contrast channel (issue #16).

Usage: .venv/bin/python bench/contrast_noise.py [--scenes N] [--seed S] [--model M.onnx]

Channel 1 of the network input (``detect.network_input``) is the local contrast divided
by ``1.4826 x MAD(x - background)``, meant as the frame's noise level. On a textured
frame that MAD measures texture too. For the held-out protocol on the CT bank and on the
real radiographs (``evaluation.detection.heldout_frames``, every third still frame) this
prints, per set, the median and 10-90 % range of that MAD over a noise-only estimate
(the MAD of neighbouring-pixel differences / sqrt 2), and the median peak of the contrast
channel at the true markers. Then the network (shipped, or ``--model``) is evaluated on
both sets twice: as shipped, and with channel 1 divided by the noise-only estimate scaled
by the bank's median ratio instead (the network unchanged), to show what the inflated
noise level does to recall and false positives. Not a timing benchmark.
"""

from __future__ import annotations

import argparse
from itertools import islice

import numpy as np

import stent_instantiation.detect.onnx_backend as onnx_backend
from stent_instantiation.detect import network_input, normalize_image
from stent_instantiation.evaluation.detection import evaluate_detector, heldout_frames


def _mad(a: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(a - np.median(a))))


def noise_ratio(x: np.ndarray, background: np.ndarray) -> float:
    """``MAD(x - background)`` over the neighbouring-difference noise estimate."""
    d = (x[:, 1:] - x[:, :-1])[::4, ::4] / np.sqrt(2.0)
    return _mad((x - background)[::4, ::4]) / max(_mad(d), 1e-12)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=1, help="deployments per graft")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--model", default=None, help="another ONNX network")
    a = p.parse_args()
    sets = {}
    for bg in ("bank", "radiograph"):
        sets[bg] = list(heldout_frames(a.seed, n_scenes=a.scenes, n_motion=0, background=bg))
    ratios = {}
    print("| set | MAD / noise, median (10-90 %) | marker peak in channel 1, median |")
    print("|---|---|---|")
    for bg, frames in sets.items():
        r, peaks = [], []
        for hf in islice(frames, 0, None, 3):
            x = normalize_image(hf.frame.image)
            inp, back = network_input(x, 2)
            r.append(noise_ratio(x, back))
            uv = np.round(hf.frame.marker_uv).astype(int)
            h, w = x.shape
            ok = (uv[:, 0] >= 1) & (uv[:, 0] < w - 1) & (uv[:, 1] >= 1) & (uv[:, 1] < h - 1)
            peaks.append(np.median([inp[1][v - 1 : v + 2, u - 1 : u + 2].max() for u, v in uv[ok]]))
        ratios[bg] = float(np.median(r))
        lo, hi = np.percentile(r, [10, 90])
        print(f"| {bg} | {ratios[bg]:.2f} ({lo:.2f}-{hi:.2f}) | {np.median(peaks):.2f} |")
    k = ratios["bank"]
    original = onnx_backend.network_input

    def noise_only(normalized, channels=2, out=None, background=None):
        out, back = original(normalized, channels, out, background)
        if channels == 2:
            out[1] *= np.float32(noise_ratio(normalized, back) / k)
        return out, back

    print("\n| set | channel 1 divided by | IoU | recall | FP / frame (on distractors) |")
    print("|---|---|---|---|---|")
    for label, fn in (("MAD (as shipped)", original), (f"{k:.2f} x noise-only", noise_only)):
        onnx_backend.network_input = fn
        try:
            for bg, frames in sets.items():
                res = evaluate_detector(
                    "unverified", None, a.seed, a.model, frames=frames, log=None
                )
                s = res["overall"]
                print(
                    f"| {bg} | {label} | {s['iou_mean']:.3f} | {100 * s['recall_1mm']:.2f} % | "
                    f"{s['false_positives_per_frame']:.2f} "
                    f"({s['false_positives_per_frame_on_distractors']:.2f}) |"
                )
        finally:
            onnx_backend.network_input = original


if __name__ == "__main__":
    main()
