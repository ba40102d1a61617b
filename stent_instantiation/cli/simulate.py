"""``stent-instantiation simulate``: fluoroscopy frames with their ground truth.

Writes the data set of DESIGN.md ("Contracts"): ``OUT/index.json`` and, per frame, a
16-bit PNG beside its JSON (:func:`stent_instantiation.sim.simulator.write_dataset`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from stent_instantiation.cli.arguments import add_design_and_carm, add_scene_arguments
from stent_instantiation.geometry.design import load_design


def add_simulate_command(sub: Any) -> None:
    """Add ``simulate`` to the sub-parsers ``sub``."""
    p = sub.add_parser("simulate", help="simulate fluoroscopy frames with ground truth")
    add_design_and_carm(p)
    p.add_argument(
        "--views",
        type=_views_arg,
        default="paper",
        help="'paper' (13 views, -90..90 deg primary in 15 deg steps) or N random views",
    )
    p.add_argument("--scenes", type=int, default=1, help="deployments to simulate")
    p.add_argument("--seed", type=int, default=0, help="random seed (recorded in index.json)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    add_scene_arguments(p)
    p.add_argument("--motion-px", type=float, default=0.0, help="motion blur length (px)")
    p.add_argument(
        "--quanta",
        type=float,
        default=400.0,
        help="mean quanta per pixel behind the patient, the dose (default 400)",
    )
    p.add_argument("--no-noise", action="store_true", help="noise-free images")
    p.add_argument("--contrast", action="store_true", help="contrast-filled aorta")
    p.add_argument("--preview", action="store_true", help="also write overlay PNGs")
    p.set_defaults(func=_cmd_simulate)


def _views_arg(value: str) -> str | int:
    """``--views``: ``"paper"`` or a count >= 1."""
    if value == "paper":
        return value
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--views must be 'paper' or a count, got {value!r}"
        ) from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"--views must be >= 1, got {n}")
    return n


def _cmd_simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from stent_instantiation.geometry.carm import load_carm, paper_views
    from stent_instantiation.sim.scene import SceneOptions
    from stent_instantiation.sim.simulator import RenderOptions, Simulator, write_dataset

    if args.scenes < 1:
        raise ValueError(f"--scenes must be >= 1, got {args.scenes}")
    design = load_design(args.design)
    carm = load_carm(args.carm)
    rng = np.random.default_rng(args.seed)
    if args.views == "paper":
        views = paper_views(carm)
    else:
        views = [
            carm.with_angles(float(rng.uniform(-90, 90)), float(rng.uniform(-25, 25)))
            for _ in range(args.views)
        ]
    sim = Simulator(
        design,
        carm,
        SceneOptions(
            deployment_preset=args.preset, distractors=args.distractors, catheter=args.catheter
        ),
        RenderOptions(
            background=args.background,
            motion_px=args.motion_px,
            noise=not args.no_noise,
            contrast=args.contrast,
            quanta_behind_patient=args.quanta,
        ),
    )
    index = write_dataset(
        args.out, sim, rng, args.scenes, views, preview=args.preview, seed=args.seed
    )
    print(f"wrote {len(index['frames'])} frames to {args.out}/index.json", file=sys.stderr)
    return 0
