"""Classification with false detections added: accuracy and status, clean against noisy.

Usage: .venv/bin/python bench/false_positives.py [--count 10] [--seed 0] [--scenes 1]
[--designs iliac,fenestrated,thoracic] [--preset paper]

For each design, ``--scenes`` deployments (``sim.scene.make_scene``, deployment preset
``--preset``) are seen from the paper's 13 primary angles on the default C-arm; each
view's true marker centres get the evaluation's automatic-mode detections (0.5 px noise,
merges within 1.5 px, the fenestrated graft's distractor markers), and then ``--count``
false detections (``sim.false_detections``: rim/silhouette, ring-crossing and noise blobs,
with scores that overlap the true markers', added by the protocol's
``add_false_positives``); shape-coded designs also get synthetic shape probabilities.
Every frame is classified by ``pipeline.classify_frame`` twice, without and with the false
detections (the same true detections), and the table gives per design: frames posed,
segments right (``sim.detections.segments_correct``), ``ok`` segments that are wrong, and
right segments reported ``ok``. Deterministic for a given ``--seed``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stent_instantiation import load_carm, load_design
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.evaluation.protocol import add_false_positives, synthetic_probs
from stent_instantiation.geometry.carm import PAPER_PRIMARY_ANGLES_DEG
from stent_instantiation.io.resources import resolve_carm, resolve_design
from stent_instantiation.pipeline import classify_frame
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import segments_correct, synthetic_detections
from stent_instantiation.sim.scene import SceneOptions, make_scene

GRAFTS = ("iliac", "fenestrated", "thoracic")


@dataclass
class Tally:
    frames: int = 0
    posed: int = 0
    segments: int = 0
    right: int = 0
    ok: int = 0
    wrong_ok: int = 0
    right_ok: int = 0
    ms: float = 0.0


def _classify(design, view, uv, scores, probs, det, tally: Tally) -> None:
    tally.frames += 1
    tally.segments += len(design.segments)
    t0 = time.perf_counter()
    try:
        res = classify_frame(design, view, uv, scores, shape_probs=probs)
    except StentInstantiationError:
        return
    finally:
        tally.ms += (time.perf_counter() - t0) * 1e3
    tally.posed += 1
    right = segments_correct(
        [s.detections for s in res.segments],
        [s.status == SegmentStatus.FAILED for s in res.segments],
        det,
    )
    ok = np.array([s.status == SegmentStatus.OK for s in res.segments])
    tally.right += int(right.sum())
    tally.ok += int(ok.sum())
    tally.wrong_ok += int((ok & ~right).sum())
    tally.right_ok += int((ok & right).sum())


def run(
    count: int, seed: int, scenes: int, designs: Sequence[str], preset: str
) -> dict[str, tuple[Tally, Tally]]:
    carm = load_carm(resolve_carm("flat_panel_512"))
    out = {}
    for gi, name in enumerate(designs):
        design = load_design(resolve_design(name))
        rng = np.random.default_rng([seed, gi])
        clean, noisy = Tally(), Tally()
        for _ in range(scenes):
            scene = make_scene(design, rng, SceneOptions(deployment_preset=preset))
            fen = design.name.removesuffix("_coded") == "fenestrated"
            extra = scene.distractor_positions if fen else None
            for angle in PAPER_PRIMARY_ANGLES_DEG:
                view = carm.with_angles(angle, 0.0)
                det = synthetic_detections(
                    scene.deployment.marker_positions,
                    view,
                    rng,
                    0.5,
                    extra,
                    merge_px=1.5,
                    marker_shapes=design.marker_shape_ids,
                )
                frng = np.random.default_rng(rng.integers(2**32))
                probs = synthetic_probs(design, det, frng)
                _classify(design, view, det.uv, None, probs, det, clean)
                uv, scores, truth = add_false_positives(det.uv, None, det, scene, view, count, frng)
                probs = synthetic_probs(design, truth, frng)
                _classify(design, view, uv, scores, probs, truth, noisy)
        out[name] = (clean, noisy)
    return out


def _cells(t: Tally) -> str:
    pct = 100.0 * t.right / max(t.segments, 1)
    ok_wrong = f"{100.0 * t.wrong_ok / t.ok:.2f}" if t.ok else "-"
    right_ok = f"{100.0 * t.right_ok / t.right:.1f}" if t.right else "-"
    return f"{t.posed}/{t.frames} | {pct:.1f} | {t.wrong_ok}/{t.ok} ({ok_wrong} %) | {right_ok}"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=10, help="false detections per frame")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenes", type=int, default=1, help="deployments per design")
    p.add_argument("--designs", default=",".join(GRAFTS), help="comma list of designs")
    p.add_argument("--preset", default="paper", help="deployment preset (paper, harsh_drift)")
    a = p.parse_args(argv)
    designs = [d.strip() for d in a.designs.split(",") if d.strip()]
    print(f"false detections per frame: {a.count}, seed {a.seed}, {a.scenes} x 13 views")
    print(
        "| design | clean: posed | right % | wrong ok / ok | right ok % "
        "| with FP: posed | right % | wrong ok / ok | right ok % | ms ratio FP/clean |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, (c, n) in run(a.count, a.seed, a.scenes, designs, a.preset).items():
        ratio = n.ms / max(c.ms, 1e-9)
        print(f"| {name} | {_cells(c)} | {_cells(n)} | {ratio:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
