"""Experiment: a patch CNN as the second-stage candidate check (issue #16; nothing shipped).

Usage: .venv/bin/python bench/candidate_patch_check.py [--train-frames 2000]
       [--val-frames 300] [--epochs 12] [--seed 0]

The shipped check's ten hand-made features (``detect/candidates.py``) could not tell the
texture the network fires on from faint markers (real radiographs: 21.54 -> 21.09 false
positives per frame, docs/detection.md "The candidate check"). This asks the same question
of the pixels: the shipped network's detections in simulated training frames with the
hard-negative families on (``train.candidates.candidate_conditions``: anatomy texture,
window variation, clutter) are labelled stent marker / not (the evaluation's one-to-one
matching within 1 mm), and a binary CNN of the shape classifier's architecture
(``train.shape_classifier``: two 3 x 3 conv pairs, 16 x 16 patches of image excess,
contrast channel and marker probability, the square's 8 symmetries) is trained on them.
Its threshold is the highest that keeps >= 99.8 % of the validation markers. It is then
applied to the held-out CT-bank protocol and to the held-out real-radiograph set (never
used here: the frames are drawn from the CT bank and the procedural backgrounds only),
and both are printed with and without the check. Seeds are fixed; 13-23 minutes on
this project's 2-core machine (PyTorch needed). Not a timing benchmark.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterable

import numpy as np

from stent_instantiation.detect import MarkerDetector
from stent_instantiation.detect.shape_classifier import shape_patches, softmax
from stent_instantiation.evaluation.detection import heldout_frames
from stent_instantiation.evaluation.detection_metrics import match_markers
from stent_instantiation.progress import progress
from stent_instantiation.sim.simulator import Frame
from stent_instantiation.train.candidates import candidate_conditions
from stent_instantiation.train.data import FrameSource
from stent_instantiation.train.shape_classifier import ShapeTrainConfig, _augment, _model

#: Seed-sequence tags of the experiment's training and validation frames.
TRAIN_TAG, VAL_TAG = 7_201, 7_202
#: The threshold keeps at least this share of the validation markers.
KEEP = 0.998


class PatchRecorder:
    """In the shape classifier's place inside the detector: keeps each detection's patch."""

    shape_names = ("marker", "other")
    network_sha256 = ""

    def classify(self, image, background, contrast, probability, uv, cache=None):
        self.last = shape_patches(image, background, contrast, probability, uv, 16)
        return np.full((len(uv), 2), 0.5)


def collect(
    det: MarkerDetector, rec: PatchRecorder, frames: Iterable[Frame], n: int, gate_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(patches (N, 3, 16, 16), is_marker (N,))`` of every detection of ``frames``."""
    patches, labels = [], []
    for f in progress(frames, total=n, desc="frames", file=sys.stderr, unit="frame"):
        d = det.detect(f.image, f.carm)
        pos = np.zeros(len(d.uv), bool)
        pos[match_markers(d.uv, f.marker_uv, gate_px)[0]] = True
        patches.append(rec.last)
        labels.append(pos)
    return np.concatenate(patches), np.concatenate(labels)


def main() -> int:
    """Train the check, choose its threshold, print the two held-out sets with and without it."""
    import torch

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--train-frames", type=int, default=2000)
    ap.add_argument("--val-frames", type=int, default=300)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    t0 = time.perf_counter()
    torch.manual_seed(args.seed)
    torch.set_num_threads(2)
    rec = PatchRecorder()
    det = MarkerDetector.load(fallback=False, candidates=None, shape_classifier=rec)
    gate = 1.0 / det.mm_per_px
    src = FrameSource(candidate_conditions(), contrast_noise=det.contrast_noise)
    data = []
    for tag, n in ((TRAIN_TAG, args.train_frames), (VAL_TAG, args.val_frames)):
        rng = np.random.default_rng([tag, args.seed])
        data.append(collect(det, rec, (src.draw_frame(rng)[0] for _ in range(n)), n, gate))
    (x_tr, y_tr), (x_va, y_va) = data
    print(
        f"training detections {len(y_tr)} ({100 * y_tr.mean():.1f} % markers), "
        f"validation {len(y_va)}"
    )
    cfg = ShapeTrainConfig(seed=args.seed, epochs=args.epochs)
    model = _model(cfg, 2)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = max(1, len(y_tr) // cfg.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps, pct_start=0.15
    )
    g = torch.Generator().manual_seed(args.seed)
    x_all = torch.from_numpy(x_tr)
    y_all = torch.from_numpy((~y_tr).astype(np.int64))  # class 0: marker, 1: other
    loss_fn = torch.nn.CrossEntropyLoss()
    for epoch in range(cfg.epochs):
        model.train()
        order = torch.randperm(len(y_all), generator=g)
        total = 0.0
        for s in range(steps):
            sel = order[s * cfg.batch : (s + 1) * cfg.batch]
            loss = loss_fn(model(_augment(x_all[sel], g)), y_all[sel])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item()
        print(f"epoch {epoch}: loss {total / steps:.4f}", flush=True)
    model.eval()

    def p_marker(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            out = [model(torch.from_numpy(x[i : i + 4096])).numpy() for i in range(0, len(x), 4096)]
        return softmax(np.concatenate(out))[:, 0] if out else np.zeros(0)

    pv = p_marker(x_va)
    pos = np.sort(pv[y_va])
    threshold = float(pos[int(np.floor((1.0 - KEEP) * len(pos)))])
    print(
        f"threshold {threshold:.4f}: validation markers kept "
        f"{100 * np.mean(pv[y_va] >= threshold):.2f} %, other detections removed "
        f"{100 * np.mean(pv[~y_va] < threshold):.2f} %"
    )
    for label, kw in (("CT-bank protocol", {}), ("real radiographs", {"background": "radiograph"})):
        frames = [hf.frame for hf in heldout_frames(0, **kw)]
        n_markers = sum(len(f.marker_uv) for f in frames)
        found, false = [0, 0], [0, 0]
        for f in frames:
            d = det.detect(f.image, f.carm)
            keep = p_marker(rec.last) >= threshold
            for k, sel in enumerate((np.ones(len(d.uv), bool), keep)):
                matched = len(match_markers(d.uv[sel], f.marker_uv, gate)[0])
                found[k] += matched
                false[k] += int(sel.sum()) - matched
        for k, name in enumerate(("no check", "patch check")):
            print(
                f"{label}, {name}: recall {100 * found[k] / n_markers:.2f} %, "
                f"FP / frame {false[k] / len(frames):.2f}, "
                f"precision {100 * found[k] / max(found[k] + false[k], 1):.2f} %"
            )
    print(f"{(time.perf_counter() - t0) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
