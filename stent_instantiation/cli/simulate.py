"""``stent-instantiation simulate``: fluoroscopy frames with their ground truth.

Writes the data set of DESIGN.md ("Contracts"): ``OUT/index.json`` and, per frame, a
16-bit PNG beside its JSON (:func:`stent_instantiation.sim.simulator.write_dataset`).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from stent_instantiation.cli.arguments import (
    add_design_and_carm,
    add_scene_arguments,
    float_in,
    int_in,
    output_folder,
    seed_arg,
    shown,
)
from stent_instantiation.geometry.design import load_design

#: The most views and scenes one ``simulate`` run takes (each view is one rendering).
MAX_VIEWS = 10_000
MAX_SCENES = 10_000


def add_simulate_command(sub: Any) -> None:
    """Add ``simulate`` to the sub-parsers ``sub``."""
    p = sub.add_parser("simulate", help="simulate fluoroscopy frames with ground truth")
    add_design_and_carm(p)
    p.add_argument(
        "--views",
        type=_views_arg,
        default="paper",
        help="'paper' (13 views, -90..90 deg primary in 15 deg steps) or N random views "
        f"(1..{MAX_VIEWS})",
    )
    p.add_argument(
        "--scenes",
        type=int_in(1, MAX_SCENES),
        default=1,
        help=f"deployments to simulate, 1..{MAX_SCENES} (default 1)",
    )
    p.add_argument(
        "--seed", type=seed_arg, default=0, help="random seed, >= 0 (recorded in index.json)"
    )
    p.add_argument("--out", required=True, type=output_folder, help="output folder")
    add_scene_arguments(p)
    p.add_argument(
        "--motion-px",
        type=float_in(0.0, 100.0),
        default=0.0,
        help="motion blur length, 0..100 px (default 0)",
    )
    p.add_argument(
        "--quanta",
        type=float_in(1.0, 1e9),
        default=400.0,
        help="mean quanta per pixel behind the patient, the dose, 1..1e9 (default 400)",
    )
    p.add_argument("--no-noise", action="store_true", help="noise-free images")
    p.add_argument("--contrast", action="store_true", help="contrast-filled aorta")
    p.add_argument("--preview", action="store_true", help="also write overlay PNGs")
    p.set_defaults(func=_cmd_simulate)


def _views_arg(value: str) -> str | int:
    """``--views``: ``"paper"`` or a count from 1 to :data:`MAX_VIEWS`."""
    if value == "paper":
        return value
    try:
        return int_in(1, MAX_VIEWS)(value)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"must be 'paper' or a count from 1 to {MAX_VIEWS}, got {shown(value)}"
        ) from None


def _cmd_simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from stent_instantiation.geometry.carm import load_carm, paper_views
    from stent_instantiation.sim.scene import SceneOptions
    from stent_instantiation.sim.simulator import RenderOptions, Simulator, write_dataset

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
        args.out,
        sim,
        rng,
        args.scenes,
        views,
        preview=args.preview,
        log=sys.stderr,  # today's stderr, not the one bound when the module was imported
        seed=args.seed,
    )
    print(f"wrote {len(index['frames'])} frames to {args.out}/index.json", file=sys.stderr)
    return 0
