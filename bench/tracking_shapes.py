"""Experiment: the stream tracker with shape evidence, on the plain grafts' geometry.

The shape-coded designs (``*_coded``) have the plain designs' geometry with one marker
shape per type. Until their shape stage builds end to end, this runs the evaluate-streams
protocol (:mod:`stent_instantiation.evaluation.streams`: seeds 1000-1002, 30 frames,
synthetic centres with 0.5 px noise, distractors on fenestrated, statuses after 0.5 s) on
the plain design and gives the tracker the coded design (its marker shapes) and the shape
probabilities the shapes network would give
(:func:`stent_instantiation.sim.shape_evidence.synthetic_shape_probs`, its measured
confusion). The cold classification of the locking frame gets no shape evidence.

Run: ``.venv/bin/python bench/tracking_shapes.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stent_instantiation.classify.tracking import StreamTracker
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import resolve_carm, resolve_design
from stent_instantiation.pipeline import StreamInstantiator
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import segments_correct, synthetic_detections
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.shape_evidence import synthetic_shape_probs
from stent_instantiation.sim.stream import FluoroStream, move_scene


def run(name: str, streams: int = 3, frames: int = 30, seed: int = 1000) -> dict[str, int]:
    """Counts of one graft (statuses, ok, wrong-and-ok, right, right-and-ok)."""
    carm = load_carm(resolve_carm("flat_panel_512"))
    plain = load_design(resolve_design(name))
    coded = load_design(resolve_design(f"{name}_coded"))
    ids = np.asarray(coded.marker_shape_ids)
    c = dict(statuses=0, ok=0, wrong_and_ok=0, right=0, right_and_ok=0)
    for j in range(streams):
        options = SceneOptions(distractors=name == "fenestrated")
        stream = FluoroStream(plain, carm, options, seed=seed + j)
        solver = StreamInstantiator(plain, carm)
        solver.tracker = StreamTracker(coded, carm)  # the coded design's marker shapes
        rng = np.random.default_rng(np.random.SeedSequence(seed + j, spawn_key=(7,)))
        for k in range(frames):
            t = stream.time_s(k)
            m = stream.motion_at(t)
            scene = move_scene(stream.base_scene, m.R, m.t_mm)
            truth = synthetic_detections(
                scene.deployment.marker_positions,
                carm,
                rng,
                0.5,
                scene.distractor_positions if len(scene.distractor_positions) else None,
                merge_px=1.5,
            )
            index = np.where(truth.labels[:, 1] >= 0, ids[truth.labels[:, 1]], -1)
            result = solver.solve(truth.uv, shape_probs=synthetic_shape_probs(index, rng))
            if t < 0.5 - 1e-9:
                continue
            if result.instantiation is None:
                c["statuses"] += len(plain.segments)
                continue
            segs = result.instantiation.segments
            right = segments_correct(
                [s.detections for s in result.instantiation.classification.segments],
                [s.status == SegmentStatus.FAILED for s in segs],
                truth,
            )
            ok = np.array([s.status == SegmentStatus.OK for s in segs])
            c["statuses"] += len(segs)
            c["ok"] += int(ok.sum())
            c["wrong_and_ok"] += int((ok & ~right).sum())
            c["right"] += int(right.sum())
            c["right_and_ok"] += int((ok & right).sum())
    return c


def main() -> int:
    print("| graft | statuses | ok | wrong and ok | ok given right |")
    print("|---|---|---|---|---|")
    for name in ("iliac", "fenestrated", "thoracic"):
        c = run(name)
        print(
            f"| {name} | {c['statuses']} | {100 * c['ok'] / c['statuses']:.1f} % | "
            f"{c['wrong_and_ok']} of {c['ok']} | {100 * c['right_and_ok'] / c['right']:.1f} % |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
