"""``stent-instantiation design list|show|mesh``: the shipped designs and their meshes."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from stent_instantiation.cli.arguments import (
    MESH_SUFFIXES,
    design_arg,
    float_in,
    output_file,
    shown,
)
from stent_instantiation.errors import LimitError
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.io.resources import shipped_designs

#: The finest ``design mesh`` steps (mm and degrees).
MIN_MESH_STEP = 0.1
#: The most graft vertices ``design mesh`` builds (the tallest shipped design at 0.4 mm
#: and 0.4 deg has 404,100; a mesh of this size takes ~0.3 GB and ~2 s).
MAX_GRAFT_VERTICES = 500_000


def add_design_commands(sub: Any) -> None:
    """Add ``design`` and its actions (``list``, ``show``, ``mesh``) to the sub-parsers ``sub``."""
    design = sub.add_parser("design", help="inspect designs and build their meshes")
    dsub = design.add_subparsers(dest="design_command", required=True, metavar="ACTION")
    p = dsub.add_parser("list", help="list the shipped designs")
    p.set_defaults(func=_cmd_design_list)
    p = dsub.add_parser("show", help="print a design with its reference marker positions")
    p.add_argument("design", type=design_arg, help="design YAML file or shipped design name")
    p.add_argument("--json", action="store_true", help="print the JSON contract of DESIGN.md")
    p.set_defaults(func=_cmd_design_show)
    p = dsub.add_parser("mesh", help="build a design's reference mesh and write it")
    p.add_argument("design", type=design_arg, help="design YAML file or shipped design name")
    p.add_argument(
        "--out",
        required=True,
        type=output_file(MESH_SUFFIXES),
        help="output .ply, .stl or .obj file",
    )
    p.add_argument(
        "--height-step-mm",
        type=float_in(MIN_MESH_STEP, 50.0),
        default=1.0,
        help=f"graft ring spacing, {MIN_MESH_STEP:g}..50 mm (default 1)",
    )
    p.add_argument(
        "--angle-step-deg",
        type=_angle_step,
        default=1.0,
        help=f"graft angular step, {MIN_MESH_STEP:g}..45 deg dividing 360 (default 1)",
    )
    p.set_defaults(func=_cmd_design_mesh)


def _angle_step(value: str) -> float:
    """``--angle-step-deg``: a number in range that divides 360 degrees."""
    step = float_in(MIN_MESH_STEP, 45.0)(value)
    if abs(round(360.0 / step) * step - 360.0) > 1e-9:
        raise argparse.ArgumentTypeError(f"must divide 360 (1, 0.5, 2.5, ...), got {shown(value)}")
    return step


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
        print(design_text(design))
    return 0


def design_text(design: Design) -> str:
    """The human-readable ``design show``: segments, holes and markers (mm, degrees)."""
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
    from stent_instantiation.geometry.mesh import build_mesh, export_mesh, graft_grid

    design = load_design(args.design)
    rows, cols = graft_grid(design, args.height_step_mm, args.angle_step_deg)
    if len(rows) * len(cols) > MAX_GRAFT_VERTICES:
        raise LimitError(
            f"{args.design}: --height-step-mm {args.height_step_mm:g} and --angle-step-deg "
            f"{args.angle_step_deg:g} give {len(rows)} x {len(cols)} graft vertices, more "
            f"than {MAX_GRAFT_VERTICES}: use larger steps"
        )
    mesh = build_mesh(design, args.height_step_mm, args.angle_step_deg)
    path = export_mesh(mesh, args.out)
    counts = mesh.counts()
    print(
        f"wrote {path}: graft {counts['graft_vertices']} vertices, stents "
        f"{counts['stent_vertices']}, markers {counts['marker_vertices']}",
        file=sys.stderr,
    )
    return 0
