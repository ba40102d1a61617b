"""Benchmark: one simulated 512 x 512 frame end to end (Simulator.render).

Usage: .venv/bin/python bench/simulate_frame.py [--repeats N] [--seed S]

Per shipped experimental graft (iliac, fenestrated, thoracic): a "paper" deployment,
distractors on the fenestrated graft, the real-anatomy background bank (loaded once,
before timing), quantum noise; views cycle through the paper's 13 angles. Prints median
and 90th percentile wall time per frame, with and without motion blur.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from stent_instantiation.geometry.carm import load_carm, paper_views
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.sim.background import load_bank
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import RenderOptions, Simulator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=39, help="frames timed per case")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    views = paper_views(carm)
    bank = load_bank()
    print(f"{os.cpu_count()} cores, {args.repeats} frames per case, seed {args.seed}\n")
    print("| graft | motion | p50 (ms) | p90 (ms) |")
    print("|---|---|---|---|")
    for name in ("iliac", "fenestrated", "thoracic"):
        design = load_design(resolve_design(name))
        for motion in (0.0, 6.0):
            sim = Simulator(
                design,
                carm,
                SceneOptions("paper", distractors=name == "fenestrated"),
                RenderOptions(motion_px=motion),
                bank=bank,
            )
            rng = np.random.default_rng(args.seed)
            scene = sim.scene(rng)
            sim.render(scene, views[0], rng)  # warm-up
            times = []
            for k in range(args.repeats):
                t0 = time.perf_counter()
                sim.render(scene, views[k % len(views)], rng)
                times.append((time.perf_counter() - t0) * 1e3)
            print(
                f"| {name} | {motion:g} px | {np.median(times):.1f} "
                f"| {np.percentile(times, 90):.1f} |"
            )


if __name__ == "__main__":
    main()
