"""Classification with false detections added: how many frames and segments survive.

Usage: .venv/bin/python bench/false_positives.py [--count 10] [--seed 0]

For each shipped experimental graft (iliac, fenestrated, thoracic), one paper-preset
deployment (``sim.scene.make_scene``, distractors on) is seen from the paper's 13 primary
angles on the default C-arm; each view's true marker centres get the simulator's
detection noise (``sim.detections.synthetic_detections``, 0.5 px; the fenestrated graft's
distractor markers included, as a detector would report them), and then ``--count``
false detections uniform over the image. Every frame is solved twice by
``Instantiator.solve`` (automatic classification), without and with the false
detections, and the table gives per graft: frames solved, segments right (the
classification's segments whose detections are the true ones, ``sim.detections.
segments_correct``; failed and interpolated segments count as not right), and how many
frames were refused as noise. Deterministic for a given ``--seed``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stent_instantiation import Instantiator, load_carm, load_design
from stent_instantiation.classify.noise_frame import NoiseFrameError
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import PAPER_PRIMARY_ANGLES_DEG
from stent_instantiation.io.resources import resolve_carm, resolve_design
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import segments_correct, synthetic_detections
from stent_instantiation.sim.scene import SceneOptions, make_scene

GRAFTS = ("iliac", "fenestrated", "thoracic")
NOT_POSED = (SegmentStatus.FAILED, SegmentStatus.INTERPOLATED)


@dataclass
class Tally:
    frames: int = 0
    segments: int = 0
    solved: int = 0
    right: int = 0
    noise: int = 0


def _solve(solver: Instantiator, uv: np.ndarray, det, tally: Tally) -> None:
    try:
        result = solver.solve(uv)
    except NoiseFrameError:
        tally.noise += 1
        return
    except StentInstantiationError:
        return
    tally.solved += 1
    ok = segments_correct(
        [s.detections for s in result.classification.segments],
        [s.status in NOT_POSED for s in result.segments],
        det,
    )
    tally.right += int(np.sum(ok))


def run(count: int, seed: int) -> dict[str, tuple[Tally, Tally]]:
    carm = load_carm(resolve_carm("flat_panel_512"))
    out = {}
    for gi, name in enumerate(GRAFTS):
        design = load_design(resolve_design(name))
        solver = Instantiator(design, carm)
        rng = np.random.default_rng([seed, gi])
        scene = make_scene(design, rng, SceneOptions(deployment_preset="paper", distractors=True))
        extra = scene.distractor_positions if name == "fenestrated" else None
        clean, noisy = Tally(), Tally()
        for angle in PAPER_PRIMARY_ANGLES_DEG:
            view = carm.with_angles(angle, 0.0)
            solver.carm = view
            det = synthetic_detections(
                scene.deployment.marker_positions, view, rng, 0.5, extra, merge_px=2.0
            )
            w, h = view.image_size_px
            fp = rng.uniform([-0.5, -0.5], [w - 0.5, h - 0.5], (count, 2))
            for tally, uv in ((clean, det.uv), (noisy, np.vstack([det.uv, fp]))):
                tally.frames += 1
                tally.segments += len(design.segments)
                _solve(solver, uv, det, tally)
        out[name] = (clean, noisy)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=10, help="false detections per frame")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    print(f"false detections per frame: {a.count}, seed {a.seed}")
    print("| graft | frames solved (clean / with FP) | segments right (clean / with FP) ", end="")
    print("| refused as noise |")
    print("|---|---|---|---|")
    for name, (c, n) in run(a.count, a.seed).items():
        print(
            f"| {name} | {c.solved}/{c.frames} / {n.solved}/{n.frames} | "
            f"{c.right}/{c.segments} / {n.right}/{n.segments} | {c.noise} / {n.noise} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
