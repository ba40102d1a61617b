"""``stent-instantiation demo``: the main job (``make demo``), through the ROS 2 graph.

The job itself is :mod:`stent_instantiation.nodes.tools.demo_job`; it needs ROS 2 and is
imported only when the command runs (:func:`stent_instantiation.cli.ros.import_ros_module`).
"""

from __future__ import annotations

import argparse
from typing import Any

from stent_instantiation.cli.arguments import input_path, int_in, output_folder, seed_arg

#: The most frames ``demo --frames`` simulates.
MAX_FRAMES = 100_000


def add_demo_command(sub: Any) -> None:
    """Add ``demo`` to the sub-parsers ``sub``."""
    p = sub.add_parser(
        "demo", help="the main job (make demo): a simulated stream through the ROS 2 graph"
    )
    p.add_argument("--out", type=output_folder, default="out", help="output folder (default out)")
    p.add_argument(
        "--frames",
        type=int_in(1, MAX_FRAMES),
        default=30,
        help=f"frames to simulate, 1..{MAX_FRAMES} (default 30)",
    )
    p.add_argument(
        "--bag", type=input_path, default=None, help="use this bag instead of simulating"
    )
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the simulated stream (>= 0)")
    p.add_argument(
        "--design",
        default=None,
        help="design of the simulated stream (name or file; default fenestrated; "
        "fenestrated_coded: shape-coded markers with the shape classifier)",
    )
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    from stent_instantiation.cli.ros import import_ros_module

    job = import_ros_module("stent_instantiation.nodes.tools.demo_job")
    job.run_demo_job(args.out, frames=args.frames, bag=args.bag, seed=args.seed, design=args.design)
    return 0
