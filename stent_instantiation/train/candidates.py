r"""Train the second-stage candidate check (:mod:`stent_instantiation.detect.candidates`).

Simulated frames are drawn under :func:`candidate_conditions` (the shipped network's
training conditions plus the anatomy texture, window variation and clutter families that
make hard negatives), the network's candidates are collected with their features
(``Detections.candidate_features``, no check), and every candidate is labelled: a stent
marker when the evaluation's one-to-one matching pairs it within 1 mm (at the isocentre)
with a stent marker's true centre, else a negative (distractor markers, texture, devices,
split-off pieces). The model (16 ``tanh`` units, logistic output) is fitted by L-BFGS on
the weighted log-loss with an L2 penalty (scipy: a few thousand parameters need no
deep-learning framework). Its threshold is chosen on separate validation frames: the
highest that rejects at most ``max_recall_loss`` of the true candidates.

**The real-radiograph bank is never used here** (it is the held-out real-anatomy set).

Command (the shipped ``models/marker_candidates.json``; docs/detection.md)::

    .venv/bin/python -m stent_instantiation.train.candidates --seed 0 \\
        --out stent_instantiation/models/marker_candidates.json
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import minimize

from stent_instantiation.detect import MarkerDetector
from stent_instantiation.detect.candidates import (
    CANDIDATE_FEATURES,
    CandidateModel,
)
from stent_instantiation.evaluation.detection_metrics import match_markers
from stent_instantiation.io.file_hash import sha256_of
from stent_instantiation.io.resources import DEFAULT_MODEL_PATH
from stent_instantiation.progress import progress
from stent_instantiation.train.data import FrameConditions, FrameSource, network_conditions

__all__ = [
    "CandidateSet",
    "candidate_conditions",
    "collect_candidates",
    "fit_candidate_model",
    "train_candidate_model",
]

#: Seed-sequence tags of the candidate training and validation streams (disjoint from the
#: network's training, validation and test streams).
CANDIDATE_SEED_TAG = 7_101
CANDIDATE_VAL_SEED_TAG = 7_102
#: A candidate within this distance of a true centre is that marker, mm at the isocentre.
MATCH_MM = 1.0


@dataclass
class CandidateSet:
    """Candidates of many frames.

    Attributes:
        features: ``(N, F)`` float64.
        positive: ``(N,)`` bool, the candidate is a stent marker.
        frame: ``(N,)`` int64 frame index.
        n_frames: frames drawn.
        n_markers: stent markers in those frames (the recall's denominator).
    """

    features: np.ndarray
    positive: np.ndarray
    frame: np.ndarray
    n_frames: int
    n_markers: int


def candidate_conditions(network_path: Path = DEFAULT_MODEL_PATH) -> FrameConditions:
    """The network's training conditions plus the hard-negative families."""
    base = network_conditions(network_path)
    return replace(
        base,
        p_texture=max(base.p_texture, 0.5),
        p_window=max(base.p_window, 0.4),
        p_clutter=max(base.p_clutter, 0.5),
    )


def _match(uv: np.ndarray, truth: np.ndarray, radius_px: float) -> np.ndarray:
    """``(N,)`` bool: the detections matched one to one to a true centre within the gate.

    The evaluation's matching
    (:func:`~stent_instantiation.evaluation.detection_metrics.match_markers`), so that a
    candidate's label is what the held-out metrics would count.
    """
    positive = np.zeros(len(uv), dtype=bool)
    pi, _, _ = match_markers(uv, truth, radius_px)
    positive[pi] = True
    return positive


def collect_candidates(
    detector: MarkerDetector,
    source: FrameSource,
    rng: np.random.Generator,
    n_frames: int,
    log: Any = sys.stderr,
    label: str = "candidates",
) -> CandidateSet:
    """Draw ``n_frames`` frames and collect the detector's candidates, labelled."""
    feats, pos, idx = [], [], []
    n_markers = 0
    for k in progress(range(n_frames), desc=label, file=log, unit="frame"):
        frame, _ = source.draw_frame(rng)
        d = detector.detect(frame.image, frame.carm)
        if d.candidate_features is None:
            raise ValueError("the detector gives no candidate features (a 1-channel network?)")
        radius = MATCH_MM / detector.mm_per_px
        feats.append(d.candidate_features)
        pos.append(_match(d.uv, frame.marker_uv, radius))
        idx.append(np.full(len(d.uv), k, dtype=np.int64))
        n_markers += len(frame.marker_uv)
    F = len(CANDIDATE_FEATURES)
    return CandidateSet(
        np.concatenate(feats) if feats else np.zeros((0, F)),
        np.concatenate(pos) if pos else np.zeros(0, bool),
        np.concatenate(idx) if idx else np.zeros(0, np.int64),
        n_frames,
        n_markers,
    )


def _unpack(theta: np.ndarray, F: int, K: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    W1 = theta[: F * K].reshape(F, K)
    b1 = theta[F * K : F * K + K]
    w2 = theta[F * K + K : F * K + 2 * K]
    return W1, b1, w2, float(theta[-1])


def fit_candidate_model(
    data: CandidateSet,
    hidden: int = 16,
    l2: float = 1e-3,
    seed: int = 0,
    negative_weight: float = 1.0,
    max_iter: int = 2000,
) -> CandidateModel:
    """The model fitted to ``data`` (threshold 0.5 until :func:`choose_threshold`)."""
    X = np.asarray(data.features, dtype=np.float64)
    y = data.positive.astype(np.float64)
    if len(X) == 0 or y.min() == y.max():
        raise ValueError("fit_candidate_model needs positive and negative candidates")
    mean = X.mean(axis=0)
    scale = X.std(axis=0)
    scale[scale < 1e-9] = 1.0
    Z = (X - mean) / scale
    F = Z.shape[1]
    K = hidden
    w = np.where(y > 0, 1.0, negative_weight)
    w = w / w.sum()
    rng = np.random.default_rng(seed)
    theta0 = np.concatenate(
        [rng.normal(0, 1 / np.sqrt(F), F * K), np.zeros(K), rng.normal(0, 1 / np.sqrt(K), K), [0.0]]
    )

    def loss(theta: np.ndarray) -> tuple[float, np.ndarray]:
        W1, b1, w2, b2 = _unpack(theta, F, K)
        H = np.tanh(Z @ W1 + b1)
        logit = H @ w2 + b2
        # log-loss, stable: log(1 + e^-|l|) + max(l, 0) - y l
        ll = np.logaddexp(0.0, logit) - y * logit
        value = float(w @ ll)
        g_logit = w * (1.0 / (1.0 + np.exp(-logit)) - y)
        g_w2 = H.T @ g_logit
        g_b2 = g_logit.sum()
        g_H = np.outer(g_logit, w2) * (1.0 - H * H)
        g_W1 = Z.T @ g_H
        g_b1 = g_H.sum(axis=0)
        reg = l2 * (np.sum(W1 * W1) + np.sum(w2 * w2))
        grad = np.concatenate(
            [g_W1.ravel() + 2 * l2 * W1.ravel(), g_b1, g_w2 + 2 * l2 * w2, [g_b2]]
        )
        return value + reg, grad

    res = minimize(loss, theta0, jac=True, method="L-BFGS-B", options={"maxiter": max_iter})
    W1, b1, w2, b2 = _unpack(res.x, F, K)
    return CandidateModel(
        CANDIDATE_FEATURES,
        mean,
        scale,
        W1,
        b1,
        w2,
        b2,
        0.5,
        {
            "fit": {
                "iterations": int(res.nit),
                "loss": float(res.fun),
                "converged": bool(res.success),
            }
        },
    )


def choose_threshold(model: CandidateModel, val: CandidateSet, max_recall_loss: float) -> float:
    """The highest threshold rejecting at most ``max_recall_loss`` of ``val``'s positives."""
    p = model.probability(val.features)[val.positive]
    if len(p) == 0:
        raise ValueError("no positive validation candidates")
    k = int(np.floor(max_recall_loss * len(p)))
    return float(np.sort(p)[k]) if k > 0 else float(p.min())


def _summary(model: CandidateModel, data: CandidateSet, threshold: float) -> dict[str, float]:
    p = model.probability(data.features)
    keep = p >= threshold
    tp = int((keep & data.positive).sum())
    return {
        "frames": data.n_frames,
        "markers": data.n_markers,
        "candidates": len(p),
        "true_candidates": int(data.positive.sum()),
        "fp_per_frame_before": float((~data.positive).sum() / max(data.n_frames, 1)),
        "fp_per_frame_after": float((keep & ~data.positive).sum() / max(data.n_frames, 1)),
        "recall_before": float(data.positive.sum() / max(data.n_markers, 1)),
        "recall_after": float(tp / max(data.n_markers, 1)),
    }


def train_candidate_model(
    network: Path,
    out: Path,
    seed: int = 0,
    frames: int = 400,
    val_frames: int = 120,
    hidden: int = 16,
    l2: float = 1e-3,
    max_recall_loss: float = 0.002,
    command: str = "",
    log: Any = sys.stderr,
) -> CandidateModel:
    """Fit the candidate check for the network ``network`` and write it to ``out``.

    Returns the model (its metadata: ``network_sha256``, the seed, the command, the
    conditions and the before / after summaries of the training and validation
    candidates).
    """
    start = time.perf_counter()
    detector = MarkerDetector.load(network, fallback=False, candidates=None)
    detector.keep_candidate_features = True
    conditions = candidate_conditions(network)
    source = FrameSource(conditions, detector.channels)
    train = collect_candidates(
        detector, source, np.random.default_rng([CANDIDATE_SEED_TAG, seed]), frames, log
    )
    val = collect_candidates(
        detector,
        source,
        np.random.default_rng([CANDIDATE_VAL_SEED_TAG, seed]),
        val_frames,
        log,
        label="validation",
    )
    model = fit_candidate_model(train, hidden, l2, seed)
    threshold = choose_threshold(model, val, max_recall_loss)
    metadata = {
        **model.metadata,
        "network": network.name,
        "network_sha256": sha256_of(network),
        "seed": seed,
        "command": command,
        "conditions": asdict(conditions),
        "frames": frames,
        "val_frames": val_frames,
        "max_recall_loss": max_recall_loss,
        "train": _summary(model, train, threshold),
        "validation": _summary(model, val, threshold),
        "wall_s": round(time.perf_counter() - start, 1),
    }
    final = replace(model, threshold=threshold, metadata=metadata)
    final.save(out)
    return final


def main(argv: Sequence[str] | None = None) -> int:
    """Command line (module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True, help="the model JSON to write")
    p.add_argument("--network", type=Path, default=DEFAULT_MODEL_PATH, help="the ONNX network")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=400, help="training frames")
    p.add_argument("--val-frames", type=int, default=120, help="validation frames")
    p.add_argument("--hidden", type=int, default=16)
    p.add_argument("--l2", type=float, default=1e-3)
    p.add_argument("--max-recall-loss", type=float, default=0.002)
    a = p.parse_args(argv)
    if not a.network.is_file():
        p.error(f"--network {a.network}: no such file")
    argv_list = list(sys.argv[1:] if argv is None else argv)
    model = train_candidate_model(
        a.network,
        a.out,
        a.seed,
        a.frames,
        a.val_frames,
        a.hidden,
        a.l2,
        a.max_recall_loss,
        ".venv/bin/python -m stent_instantiation.train.candidates " + " ".join(argv_list),
    )
    v = model.metadata["validation"]
    print(
        f"threshold {model.threshold:.4f}; validation FP/frame {v['fp_per_frame_before']:.2f} "
        f"-> {v['fp_per_frame_after']:.2f}, recall {v['recall_before']:.4f} -> "
        f"{v['recall_after']:.4f}; wrote {a.out}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
