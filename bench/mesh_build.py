"""Benchmark: build each shipped design's full-resolution reference mesh.

Usage: .venv/bin/python bench/mesh_build.py [--repeats N]

Prints a Markdown table of the median and 90th-percentile wall time per build (graft at
1 mm x 1 deg, stent tubes, marker solids) and of the graft surface alone.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from stent_instantiation.geometry.design import load_design
from stent_instantiation.geometry.mesh import build_graft_surface, build_mesh
from stent_instantiation.io.resources import shipped_designs


def _times_ms(fn, repeats: int) -> np.ndarray:
    fn()  # warm-up
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t0) * 1e3
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50, help="timed builds per design")
    args = parser.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"numpy {np.__version__}, {args.repeats} builds per design\n"
    )
    print(
        "| design | graft vertices | all vertices | full mesh p50 (ms) | p90 (ms) "
        "| graft only p50 (ms) |"
    )
    print("|---|---|---|---|---|---|")
    for path in shipped_designs():
        design = load_design(path)
        full = _times_ms(lambda d=design: build_mesh(d), args.repeats)
        graft = _times_ms(lambda d=design: build_graft_surface(d), args.repeats)
        counts = build_mesh(design).counts()
        total = counts["graft_vertices"] + counts["stent_vertices"] + counts["marker_vertices"]
        print(
            f"| {design.name} | {counts['graft_vertices']} | {total} "
            f"| {np.median(full):.1f} | {np.percentile(full, 90):.1f} "
            f"| {np.median(graft):.1f} |"
        )


if __name__ == "__main__":
    main()
