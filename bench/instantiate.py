"""Benchmark: the per-frame instantiation stage (classification, poses, mesh, paths).

Usage: .venv/bin/python bench/instantiate.py [--frames N] [--seed S]

For each experimental graft: "paper" deployments seen from the 13 views, centres with
0.5 px noise; times Instantiator.solve with known labels (poses + shape only), with
automatic classification from cold, and warm-started from the previous frame (the same
view again with fresh noise, as in a stream). Prints median and p90 per stage
(classification + RPnP poses, their refinement: neighbour check and radial scale, the
shape: mesh and paths).
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from stent_instantiation.geometry.carm import load_carm, paper_views, project_points
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.pipeline import Instantiator
from stent_instantiation.sim.deployment import DeploymentParams, deploy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=39, help="frames per graft and mode")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    views = paper_views(carm)
    print(f"{os.cpu_count()} cores, {args.frames} frames per graft and mode, seed {args.seed}\n")
    print(
        "| graft | mode | total p50 (ms) | p90 (ms) | classify+pose p50 | refine p50 | shape p50 |"
    )
    print("|---|---|---|---|---|---|---|")
    for name in ("iliac", "fenestrated", "thoracic"):
        design = load_design(resolve_design(name))
        solver = Instantiator(design, carm)
        rng = np.random.default_rng(args.seed)
        n_seg, n_types = len(design.segments), len(design.markers)
        labels = np.column_stack(
            [np.repeat(np.arange(n_seg), n_types), np.tile(np.arange(n_types), n_seg)]
        )
        cases = []
        for k in range(args.frames):
            if k % len(views) == 0:
                dep = deploy(design, DeploymentParams.random(rng, "paper"), rng)
            view = views[k % len(views)]
            R, t = view.camera_from_isocenter()
            uv = project_points(dep.marker_positions.reshape(-1, 3) @ R.T + t, view)
            cases.append((uv, view))
        solver.solve(cases[0][0], known=labels)  # warm-up
        for mode in ("known labels", "automatic cold", "automatic warm"):
            totals, cls, rad, shp = [], [], [], []
            for uv, view in cases:
                solver.carm = view
                noisy = uv + rng.normal(0.0, 0.5, uv.shape)
                if mode == "known labels":
                    res = solver.solve(noisy, known=labels)
                elif mode == "automatic cold":
                    res = solver.solve(noisy)
                else:
                    prev = solver.solve(noisy)
                    res = solver.solve(noisy + rng.normal(0.0, 0.2, uv.shape), previous=prev)
                totals.append(res.timings_ms["total"])
                cls.append(res.timings_ms["classify_and_pose"])
                rad.append(res.timings_ms["refine_poses"])
                shp.append(res.timings_ms["shape"])
            print(
                f"| {name} | {mode} | {np.median(totals):.1f} | {np.percentile(totals, 90):.1f} "
                f"| {np.median(cls):.1f} | {np.median(rad):.1f} | {np.median(shp):.1f} |"
            )


if __name__ == "__main__":
    main()
