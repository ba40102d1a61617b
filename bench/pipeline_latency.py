"""Benchmark: image-to-target-paths latency of the one-process ROS 2 graph.

Usage: .venv/bin/python bench/pipeline_latency.py [--frames 300] [--fps 15] [--seed 0]

Renders a simulated fluoroscopy stream (fenestrated graft, 512 x 512 mono16, breathing
and cardiac motion, real-anatomy background) in memory, brings up the four nodes in this
process (each on its own single-threaded executor thread, as ``bringup`` runs them; DDS
on loopback in its own domain), and publishes the frames at ``--fps`` with reliable QoS.
Latency = arrival of a frame's ``/stent/target_paths`` at a subscriber in the same
process minus the publication of its image. Prints p50 / p95 / p99, frames lost, and the
share of each node's callback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np

from msg_adapters import image_to_msg
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.nodes.tools.bag_record import frame_stamp_ns
from stent_instantiation.nodes.tools.graph_run import GraphHarness, stamp_key
from stent_instantiation.progress import progress
from stent_instantiation.sim.stream import FluoroStream


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--design", default="fenestrated")
    parser.add_argument("--domain-id", type=int, default=151)
    parser.add_argument("--json", default=None, help="also write the numbers here")
    parser.add_argument(
        "--gil-switch-interval-ms",
        type=float,
        default=None,
        help="set Python's GIL switch interval (default: CPython's 5 ms; 1 ms measured worse)",
    )
    parser.add_argument(
        "--ros-param", action="append", default=[], help="NAME:=VALUE for the nodes (repeatable)"
    )
    args = parser.parse_args()

    design = load_design(resolve_design(args.design))
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    stream = FluoroStream(design, carm, fps=args.fps, seed=args.seed)
    t0 = time.perf_counter()
    images = []
    frames = progress(stream.frames(args.frames), desc="rendering", total=args.frames, unit="frame")
    for k, sf in enumerate(frames):
        ns = frame_stamp_ns(k, args.fps)
        images.append(image_to_msg(sf.frame.image, "mono16", (ns // 10**9, ns % 10**9)))
    frames.close()
    print(f"rendered {args.frames} frames ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)

    ros = ("-p", "image_qos:=reliable", *sum((("-p", a) for a in args.ros_param), ()))
    if args.gil_switch_interval_ms is not None:
        sys.setswitchinterval(args.gil_switch_interval_ms / 1e3)
    with GraphHarness(args.domain_id, ros_arguments=ros, record=("target_paths",)) as g:
        if not g.wait_for_graph():
            raise SystemExit("the graph did not come up")
        g.publish_carm(json.dumps(carm.to_dict()))
        g.prime(images[0])
        t_start = time.perf_counter()
        g.feed(images, rate_hz=args.fps)
        g.settle(1.0)
        wall = time.perf_counter() - t_start
        lat = np.array([g.frames[stamp_key(m.header)].latency_ms for m in images])
        stages = {
            n.get_name(): {k: round(v, 2) for k, v in n.stats.percentiles().items()}
            for n in g.nodes
        }
        dropped = g.nodes[0].stats.dropped
        rejected = sum(n.stats.rejected for n in g.nodes)
    got = np.isfinite(lat)
    p50, p95, p99 = np.percentile(lat[got], [50, 95, 99])
    print(
        f"\n{os.cpu_count()} cores; {args.design}, {args.frames} frames 512 x 512 at "
        f"{args.fps:g} fps (reliable), GIL switch interval {sys.getswitchinterval() * 1e3:g} ms, "
        f"{wall:.1f} s\n"
    )
    print("| latency image -> target paths | p50 (ms) | p95 (ms) | p99 (ms) | frames out | lost |")
    print("|---|---|---|---|---|---|")
    print(
        f"| one process, 4 nodes | {p50:.1f} | {p95:.1f} | {p99:.1f} | {got.sum()}/{len(lat)} | "
        f"{len(lat) - got.sum()} (dropped by ingest {dropped}, rejected {rejected}) |"
    )
    cb = {name: s.get("callback_p50_ms", 0.0) for name, s in stages.items()}
    total = sum(cb.values())
    print("\n| node | callback p50 (ms) | share of the summed callbacks |")
    print("|---|---|---|")
    for name, ms in cb.items():
        print(f"| {name} | {ms:.1f} | {100 * ms / total:.0f} % |")
    print("\nper-stage p50 / p95 (ms):")
    for name, s in stages.items():
        print(f"  {name}: {s}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(
                {
                    "frames": args.frames,
                    "fps": args.fps,
                    "latency_ms": {"p50": p50, "p95": p95, "p99": p99},
                    "lost": int(len(lat) - got.sum()),
                    "dropped": dropped,
                    "rejected": rejected,
                    "stages": stages,
                },
                f,
                indent=1,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
