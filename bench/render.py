"""Benchmark: render one 512 x 512 fluoroscopy frame of a synthetic stent-graft scene.

Usage: .venv/bin/python bench/render.py [--repeats N] [--iodine] [--motion S]

The scene (built here, no files needed): 8 rings of 0.4 mm nitinol sine-wave wire
(radius 15 mm, 5 cycles, ±4 mm amplitude, ~127 mm of wire each, ~1020 mm in all), 40 gold
marker boxes of 3 x 1 x 0.5 mm (5 per ring), a 2 mm / 1 mm hollow BaSO4-filled catheter
with a Pt-Ir tip, all ~785 mm from the source (at the isocentre), in front of a procedural
patient background: ~200 mm of water with a smooth variation plus a 25 mm vertebral bone
band. Prints the median and 90th-percentile wall time of ``render`` with and without
quantum noise, and each stage's share of the noisy frame's time.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from types import SimpleNamespace

import numpy as np

from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.io.resources import resolve_carm
from stent_instantiation.sim.xray import (
    Boxes,
    Tubes,
    XrayParams,
    motion_shifts_from_velocity,
    render,
)

SOD_MM = 785.0


def build_scene(carm_height: int, carm_width: int) -> dict:
    """The benchmark scene: keyword arguments for :func:`render` (boxes, tubes, ...)."""
    rings = []
    centers = []
    axes = []
    for k in range(8):
        y0 = -56.0 + 16.0 * k
        th = np.linspace(0.0, 2 * np.pi, 1400, endpoint=False)
        pts = np.column_stack(
            [15.0 * np.cos(th), y0 + 4.0 * np.sin(5 * th), SOD_MM + 15.0 * np.sin(th)]
        )
        rings.append(Tubes.from_polyline(pts, 0.2, "nitinol"))
        for j in range(5):
            a = 2 * np.pi * j / 5 + 0.3 * k
            centers.append([15.6 * np.cos(a), y0 + 6.0, SOD_MM + 15.6 * np.sin(a)])
            # rows: long axis along the graft (y), then tangential, then radial
            axes.append([[0, 1, 0], [-np.sin(a), 0, np.cos(a)], [np.cos(a), 0, np.sin(a)]])
    markers = Boxes(
        np.array(centers), np.array(axes, float), np.tile([1.5, 0.5, 0.25], (40, 1)), "gold"
    )
    s = np.linspace(0.0, 1.0, 200)
    path = np.column_stack(
        [-3.0 + 8.0 * s, -150.0 + 220.0 * s, SOD_MM - 4.0 + 2.0 * np.sin(3.0 * s)]
    )
    shaft = Tubes.from_polyline(
        path, 1.0, "catheter_polymer", closed=False, max_piece_mm=4.0, inner_radius_mm=0.5
    )
    tip_dir = (path[-1] - path[-2]) / np.linalg.norm(path[-1] - path[-2])
    tip = Tubes(path[-1:], path[-1:] + 2.0 * tip_dir, 1.0, "platinum_iridium", inner_radius_mm=0.5)
    vv, uu = np.mgrid[0:carm_height, 0:carm_width].astype(np.float32)
    background = SimpleNamespace(
        water_mm=(200.0 + 20.0 * np.cos(np.pi * uu / carm_width) + 10.0 * np.sin(vv / 90.0)),
        bone_mm=25.0 * np.exp(-(((uu - 330.0) / 40.0) ** 2)) * (1.0 + 0.2 * np.cos(vv / 20.0)),
    )
    return {
        "boxes": [markers],
        "tubes": [*rings, shaft, tip],
        "background": background,
        "_wire_mm": float(sum(r.lengths_mm.sum() for r in rings)),
        "_pieces": sum(len(r) for r in rings) + len(shaft) + len(tip),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30, help="timed frames per case")
    parser.add_argument("--iodine", action="store_true", help="add a contrast-filled aorta")
    parser.add_argument(
        "--motion", type=int, default=0, metavar="S", help="motion blur with S sub-exposures"
    )
    args = parser.parse_args()
    carm = load_carm(resolve_carm("flat_panel_512"))
    scene = build_scene(carm.height, carm.width)
    wire_mm, pieces = scene.pop("_wire_mm"), scene.pop("_pieces")
    if args.iodine:
        uu = np.arange(carm.width, dtype=np.float32)[None, :]
        half = np.sqrt(np.maximum(0.0, 20.0**2 - ((uu - 256.0) * 0.51) ** 2))
        scene["iodine_mm"] = np.broadcast_to(2.0 * half, (carm.height, carm.width))
    shifts = None
    if args.motion:
        shifts = motion_shifts_from_velocity([300.0, 150.0], 0.01, n_sub=args.motion)
    params = XrayParams(aec_quanta=400.0)
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"numpy {np.__version__}; {carm.width} x {carm.height}, 40 boxes, "
        f"{wire_mm:.0f} mm of wire, {pieces} tube pieces, supersample "
        f"{params.supersample}x{params.supersample} ({params.marker_supersample}x"
        f"{params.marker_supersample} at markers), {args.repeats} frames per case"
        + (", iodine" if args.iodine else "")
        + (f", motion S={args.motion}" if args.motion else "")
        + "\n"
    )
    rng = np.random.default_rng(0)
    cases = {"noise-free": None, "with noise": rng}
    stages: dict[str, list[float]] = {}
    print("| case | p50 (ms) | p90 (ms) |")
    print("|---|---|---|")
    for name, gen in cases.items():
        render(carm, params=params, rng=gen, motion_shifts_px=shifts, **scene)  # warm-up
        times = np.empty(args.repeats)
        for i in range(args.repeats):
            t0 = time.perf_counter()
            res = render(carm, params=params, rng=gen, motion_shifts_px=shifts, **scene)
            times[i] = (time.perf_counter() - t0) * 1e3
            if gen is not None:
                for k, v in res.timings_ms.items():
                    stages.setdefault(k, []).append(v)
        print(f"| {name} | {np.median(times):.1f} | {np.percentile(times, 90):.1f} |")
    total = sum(float(np.median(v)) for v in stages.values())
    print("\n| stage (with noise) | p50 (ms) | share |")
    print("|---|---|---|")
    for k, v in stages.items():
        med = float(np.median(v))
        print(f"| {k} | {med:.2f} | {100 * med / total:.0f} % |")


if __name__ == "__main__":
    main()
