"""The ``stent-instantiation`` command (one command, subcommands; ``--help`` on each)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from stent_instantiation import __version__
from stent_instantiation.detect.detector import POLARITIES
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.io.resources import (
    DEFAULT_CARM,
    resolve_carm,
    resolve_design,
    shipped_designs,
)

EXIT_BAD_INPUT = 2


def _design_arg(value: str) -> Path:
    return resolve_design(value)


def _cmd_design_list(args: argparse.Namespace) -> int:
    for path in shipped_designs():
        design = load_design(path)
        print(
            f"{design.name:16s} {design.height_mm:6.1f} mm  {len(design.segments)} segments  {path}"
        )
    return 0


def _cmd_design_show(args: argparse.Namespace) -> int:
    design = load_design(args.design)
    if args.json:
        json.dump(design.to_summary(), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(_design_text(design))
    return 0


def _design_text(design: Design) -> str:
    lines = [
        f"design {design.name}: {design.description}" if design.description else design.name,
        f"  height {design.height_mm:g} mm, {len(design.segments)} stent segments, "
        f"{len(design.markers)} markers per segment",
        "  segment  bottom..top (mm)   h' (mm)  r_n..r_x (mm)  N_s  N_v",
    ]
    for s in design.segments:
        lines.append(
            f"  {s.index:7d}  {s.bottom_mm:6.1f}..{s.top_mm:6.1f}   {s.height_mm:6.1f}  "
            f"{s.radius_distal_mm:5.2f}..{s.radius_proximal_mm:5.2f}  {s.sine_cycles:3d}  "
            f"{s.vertices:4d}"
        )
    for h in design.holes:
        size = (
            f"{2 * h.semi_width_mm:g} x {2 * h.semi_height_mm:g} mm"
            if h.kind == "fenestration"
            else f"{2 * h.semi_width_mm:g} mm wide, {h.semi_height_mm:g} mm deep"
        )
        lines.append(
            f"  {h.kind} {h.name}: angle {math.degrees(h.center_angle_rad):g} deg, "
            f"height {h.center_height_mm:g} mm, {size}"
        )
    lines.append("  markers (type: angle deg, height from segment centre mm):")
    for m in design.markers:
        lines.append(f"    {m.type}: {math.degrees(m.angle_rad):g}, {m.height_mm:g}")
    return "\n".join(lines)


def _cmd_design_mesh(args: argparse.Namespace) -> int:
    from stent_instantiation.geometry.mesh import build_mesh, export_mesh

    design = load_design(args.design)
    mesh = build_mesh(design, args.height_step_mm, args.angle_step_deg)
    path = export_mesh(mesh, args.out)
    counts = mesh.counts()
    print(
        f"wrote {path}: graft {counts['graft_vertices']} vertices, stents "
        f"{counts['stent_vertices']}, markers {counts['marker_vertices']}",
        file=sys.stderr,
    )
    return 0


def _views_arg(value: str) -> str | int:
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


def _cmd_solve(args: argparse.Namespace) -> int:
    from stent_instantiation.geometry.carm import load_carm
    from stent_instantiation.pipeline import solve_files

    out = solve_files(
        load_design(args.design), load_carm(args.carm), args.markers, args.out, args.mesh
    )
    statuses = [s["status"] for s in out["segments"]]
    print(
        f"wrote {args.out} and {out['mesh_path']}: "
        + ", ".join(f"{statuses.count(k)} {k}" for k in dict.fromkeys(statuses)),
        file=sys.stderr,
    )
    return 0


def _cmd_detect(args: argparse.Namespace) -> int:
    from stent_instantiation.detect.detector import detect_file
    from stent_instantiation.geometry.carm import load_carm

    det = detect_file(
        args.image, load_carm(args.carm), args.detector, args.model, args.threads, args.polarity
    )
    if args.json:
        print(json.dumps(det.to_json()))
    else:
        print(f"{len(det)} markers ({det.detector}, {det.timings_ms.get('total', 0.0):.1f} ms)")
        for (u, v), score, area in zip(det.uv, det.score, det.area, strict=True):
            print(f"  u={u:8.2f}  v={v:8.2f}  score={score:.3f}  area={int(area)} px")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from stent_instantiation.evaluation.protocol import run_evaluation

    if args.detector is not None:
        from stent_instantiation.evaluation.detection import evaluate_detector

        # The detector's own metrics on the held-out set (IoU, recall, centre error)...
        evaluate_detector(args.detector, args.out, seed=args.seed or 0)
        print(f"wrote {args.out}/detection_{args.detector}.md and .json", file=sys.stderr)
    # ... and the instantiation protocol, with the detector's centres when one is given.
    run_evaluation(
        args.preset,
        args.out,
        args.carm,
        seed=args.seed,
        setups=args.setups,
        detector=args.detector,
        radial_scale=not args.no_radial_scale,
    )
    print(f"wrote {args.out}/evaluation.md, evaluation.json and plots", file=sys.stderr)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from stent_instantiation.cli.ros import import_ros_module

    job = import_ros_module("stent_instantiation.nodes.tools.demo_job")
    job.run_demo_job(args.out, frames=args.frames, bag=args.bag, seed=args.seed)
    return 0


def add_design_and_carm(p: argparse.ArgumentParser, design_default: str | None = None) -> None:
    """Add ``--design`` (required unless ``design_default``) and ``--carm`` to ``p``."""
    if design_default is None:
        p.add_argument("--design", required=True, type=_design_arg, help="design file or name")
    else:
        p.add_argument(
            "--design",
            type=_design_arg,
            default=resolve_design(design_default),
            help=f"design file or name (default {design_default})",
        )
    p.add_argument(
        "--carm", type=resolve_carm, default=resolve_carm(DEFAULT_CARM), help="C-arm file or name"
    )


def add_scene_arguments(p: argparse.ArgumentParser) -> None:
    """Add the simulated scene's options (``--preset``, ``--distractors``, ``--catheter``,
    ``--background``) to ``p`` (``simulate``, ``record-sim``)."""
    p.add_argument(
        "--preset", choices=["rigid", "mild", "paper"], default="paper", help="deployment"
    )
    p.add_argument("--distractors", action="store_true", help="commercial markers at holes")
    p.add_argument("--catheter", action="store_true", help="add a delivery catheter")
    p.add_argument(
        "--background",
        choices=["bank", "procedural", "none"],
        default="bank",
        help="patient background: real-anatomy bank, procedural, or none",
    )


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser of the ``stent-instantiation`` command.

    The ROS subcommands' options (which import rclpy) are only built when ``argv`` (None:
    ``sys.argv[1:]``) asks for one of them or for help.
    """
    parser = argparse.ArgumentParser(
        prog="stent-instantiation",
        description="3D shape instantiation of fenestrated stent grafts from fluoroscopy.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    design = sub.add_parser("design", help="inspect designs and build their meshes")
    dsub = design.add_subparsers(dest="design_command", required=True, metavar="ACTION")
    p = dsub.add_parser("list", help="list the shipped designs")
    p.set_defaults(func=_cmd_design_list)
    p = dsub.add_parser("show", help="print a design with its reference marker positions")
    p.add_argument("design", type=_design_arg, help="design YAML file or shipped design name")
    p.add_argument("--json", action="store_true", help="print the JSON contract of DESIGN.md")
    p.set_defaults(func=_cmd_design_show)
    p = dsub.add_parser("mesh", help="build a design's reference mesh and write it")
    p.add_argument("design", type=_design_arg, help="design YAML file or shipped design name")
    p.add_argument("--out", required=True, type=Path, help="output .ply, .stl or .obj file")
    p.add_argument("--height-step-mm", type=float, default=1.0, help="graft ring spacing")
    p.add_argument("--angle-step-deg", type=float, default=1.0, help="graft angular step")
    p.set_defaults(func=_cmd_design_mesh)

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

    p = sub.add_parser("solve", help="instantiate the graft from 2D marker centres (JSON)")
    add_design_and_carm(p)
    p.add_argument(
        "--markers",
        required=True,
        type=Path,
        help='{"markers": [{"u", "v", "segment": int|null, "type": int|null}]} (pixels)',
    )
    p.add_argument("--out", required=True, type=Path, help="result JSON (DESIGN.md contract)")
    p.add_argument("--mesh", type=Path, default=None, help="mesh file (default: OUT with .ply)")
    p.set_defaults(func=_cmd_solve)

    p = sub.add_parser("detect", help="detect the stent markers in one image")
    p.add_argument("image", type=Path, help="8/16-bit single-channel PNG/TIFF")
    p.add_argument(
        "--carm", type=resolve_carm, default=resolve_carm(DEFAULT_CARM), help="C-arm file or name"
    )
    p.add_argument(
        "--detector",
        choices=["onnx", "classical"],
        default="onnx",
        help="the shipped Focal U-Net (default) or the classical top-hat detector",
    )
    p.add_argument("--model", type=Path, default=None, help="another ONNX model file")
    p.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    p.add_argument(
        "--polarity",
        choices=list(POLARITIES),
        default="bright",
        help="bright: more attenuation is brighter (log image, as the simulator writes it; "
        "default); dark: markers dark on grey (a fluoroscopy display); transmission: linear "
        "in the transmitted intensity (raw detector counts), converted by -log",
    )
    p.add_argument("--json", action="store_true", help='print {"markers": [...]} (DESIGN.md)')
    p.set_defaults(func=_cmd_detect)

    p = sub.add_parser("evaluate", help="the paper's evaluation protocol on the simulator")
    p.add_argument("--preset", default="paper", help="paper, rigid, quick or mild (default paper)")
    p.add_argument(
        "--detector",
        choices=["onnx", "weighted", "classical"],
        default=None,
        help="evaluate this detector on the held-out set and take the protocol's centres "
        "from it on rendered frames (default: synthetic centres, no detector)",
    )
    p.add_argument("--carm", type=resolve_carm, default=None, help="C-arm file or name")
    p.add_argument("--seed", type=int, default=None, help="override the preset's seed")
    p.add_argument("--setups", type=int, default=None, help="deployments per graft")
    p.add_argument(
        "--no-radial-scale",
        action="store_true",
        help="rigid segment poses at the design radius (for comparison; docs/pose.md)",
    )
    p.add_argument("--out", type=Path, default=Path("out/evaluation"), help="output folder")
    p.set_defaults(func=_cmd_evaluate)

    from stent_instantiation.cli import ros as ros_commands

    args = list(sys.argv[1:] if argv is None else argv)
    wanted = (
        any(a in ros_commands.NAMES for a in args[:1]) or not args or args[0] in ("-h", "--help")
    )
    ros_commands.add_subcommands(sub, full=wanted)

    p = sub.add_parser(
        "demo", help="the main job (make demo): a simulated stream through the ROS 2 graph"
    )
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default out)")
    p.add_argument("--frames", type=int, default=30, help="frames to simulate (default 30)")
    p.add_argument("--bag", type=Path, default=None, help="use this bag instead of simulating")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated stream")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (2 on bad input, with the reason on stderr)."""
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (StentInstantiationError, FileNotFoundError, ValueError) as exc:
        print(f"stent-instantiation: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # the reader went away (| head): not an error of ours
        sys.stdout = open(os.devnull, "w")  # silences the flush at exit
        return 0


if __name__ == "__main__":
    sys.exit(main())
