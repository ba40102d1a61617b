"""Benchmark: the stream tracker's warm path (classification + pose of a tracked frame).

For each graft (iliac, fenestrated, thoracic) one simulated stream (seed ``--seed``,
``--frames`` frames at 15 fps, synthetic centres with 0.5 px noise, the fenestrated
graft's distractors) is locked on (first frame, cold), then every further frame is
tracked by :class:`stent_instantiation.classify.tracking.StreamTracker`. Timed per frame:

- ``track``: the tracker's step (prediction, association, pose refits, local search,
  alias and chain checks) -- the warm path's classification and pose;
- ``cold``: the cold classification of the same frame (:func:`classify_frame`);
- ``pnp``: the reference, ``cv2.solvePnP`` (SQPnP) of every segment from its true
  markers, on the same frames, in the same run.

Printed: medians (ms) and the ratios ``track / pnp`` and ``track / cold``. Timings are
for comparison within one run only.

Run: ``.venv/bin/python bench/tracking.py --seed 7 --frames 40``.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stent_instantiation.classify.tracking import StreamTracker
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import resolve_carm, resolve_design
from stent_instantiation.pipeline import Instantiator
from stent_instantiation.sim.detections import synthetic_detections
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.stream import FluoroStream, move_scene

GRAFTS = ("iliac", "fenestrated", "thoracic")


def bench_graft(name: str, seed: int, frames: int) -> dict[str, float]:
    """Median times (ms) of one graft's stream."""
    design = load_design(resolve_design(name))
    carm = load_carm(resolve_carm("flat_panel_512"))
    stream = FluoroStream(design, carm, SceneOptions(distractors=name == "fenestrated"), seed=seed)
    inst = Instantiator(design, carm)
    tracker = StreamTracker(design, carm)
    rng = np.random.default_rng(seed)
    K = np.array(
        [
            [carm.f_px[0], 0, carm.principal_point_px[0]],
            [0, carm.f_px[1], carm.principal_point_px[1]],
            [0, 0, 1],
        ]
    )
    local = [design.segment_markers_local(i) for i in range(len(design.segments))]
    t_track, t_cold, t_pnp = [], [], []
    for k in range(frames):
        m = stream.motion_at(stream.time_s(k))
        scene = move_scene(stream.base_scene, m.R, m.t_mm)
        truth = synthetic_detections(
            scene.deployment.marker_positions,
            carm,
            rng,
            0.5,
            scene.distractor_positions if len(scene.distractor_positions) else None,
            merge_px=1.5,
        )
        uv = truth.uv
        res = tracker.step(uv, lambda uv=uv: inst.classify(uv))
        if k == 0 or not res.tracked:
            continue
        t_track.append(res.timings_ms["track"])
        t0 = time.perf_counter()
        inst.classify(uv)
        t_cold.append(1e3 * (time.perf_counter() - t0))
        t0 = time.perf_counter()
        for i, P in enumerate(local):
            g = truth.gt[i]
            if (g >= 0).sum() >= 4:
                cv2.solvePnP(P[g >= 0], uv[g[g >= 0]], K, None, flags=cv2.SOLVEPNP_SQPNP)
        t_pnp.append(1e3 * (time.perf_counter() - t0))
    med = {
        k: float(np.median(v)) for k, v in (("track", t_track), ("cold", t_cold), ("pnp", t_pnp))
    }
    med["tracked_frames"] = len(t_track)
    return med


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--frames", type=int, default=40)
    args = ap.parse_args()
    print(f"{platform.processor() or platform.machine()}, Python {platform.python_version()}")
    print(
        "| graft | tracked frames | track (ms) | cold (ms) | solvePnP, all segments (ms) | "
        "track / pnp | track / cold |"
    )
    print("|---|---|---|---|---|---|---|")
    for name in GRAFTS:
        r = bench_graft(name, args.seed, args.frames)
        print(
            f"| {name} | {r['tracked_frames']} | {r['track']:.2f} | {r['cold']:.1f} | "
            f"{r['pnp']:.3f} | {r['track'] / r['pnp']:.1f} | {r['track'] / r['cold']:.3f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
