"""``stent-instantiation solve``: 2D marker centres (JSON) in, the instantiated graft out.

The marker input is :mod:`stent_instantiation.io.markers_json`, the result document
:mod:`stent_instantiation.io.solve_json` (both DESIGN.md, "Contracts"); the mesh is
written beside it (``.ply`` unless ``--mesh`` says otherwise). A bad-input error about the
markers (reading them, or no segment with a usable pose) names the markers file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from stent_instantiation.cli.arguments import (
    MESH_SUFFIXES,
    add_design_and_carm,
    input_file,
    output_file,
)
from stent_instantiation.cli.boundary import errors_naming
from stent_instantiation.errors import UsageError
from stent_instantiation.geometry.design import Design, load_design

if TYPE_CHECKING:
    from stent_instantiation.geometry.carm import CArm


def add_solve_command(sub: Any) -> None:
    """Add ``solve`` to the sub-parsers ``sub``."""
    p = sub.add_parser("solve", help="instantiate the graft from 2D marker centres (JSON)")
    add_design_and_carm(p)
    p.add_argument(
        "--markers",
        required=True,
        type=input_file,
        help='{"markers": [{"u", "v", "segment": int|null, "type": int|null}]} (pixels)',
    )
    p.add_argument(
        "--out", required=True, type=output_file(), help="result JSON (DESIGN.md contract)"
    )
    p.add_argument(
        "--mesh",
        type=output_file(MESH_SUFFIXES),
        default=None,
        help=f"mesh file, {' '.join(MESH_SUFFIXES)} (default: OUT with .ply)",
    )
    p.set_defaults(func=_cmd_solve)


def _cmd_solve(args: argparse.Namespace) -> int:
    from stent_instantiation.geometry.carm import load_carm

    mesh = args.mesh or args.out.with_suffix(".ply")
    if mesh.absolute() == args.out.absolute():
        raise UsageError(
            f"argument --out: {args.out}: the mesh would overwrite it (give --mesh)",
            "stent-instantiation solve",
        )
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


def solve_files(
    design: Design,
    carm: CArm,
    markers_path: str | Path,
    out_path: str | Path,
    mesh_path: str | Path | None = None,
) -> dict[str, Any]:
    """Solve one markers file: read it, instantiate the graft, write the mesh and the result.

    Args:
        design: the design the markers belong to.
        carm: the view the centres were seen in.
        markers_path: the markers JSON
            (:func:`~stent_instantiation.io.markers_json.read_markers_file`).
        out_path: the result JSON to write (its folder is created).
        mesh_path: the mesh file to write (default: ``out_path`` with ``.ply``).

    Returns:
        The result document written (:func:`~stent_instantiation.io.solve_json.solve_document`).

    Raises:
        MarkerInputError: the markers file is unreadable or malformed.
        StentInstantiationError: no segment could be posed (the message, like every
            bad-input error about the markers, starts with ``markers_path``).
    """
    # Imported here: every command builds this parser, few of them solve.
    import numpy as np

    from stent_instantiation.geometry.mesh import export_mesh
    from stent_instantiation.io.markers_json import read_markers_file
    from stent_instantiation.io.solve_json import solve_document, write_solve_json
    from stent_instantiation.pipeline import Instantiator

    with errors_naming(markers_path):
        uv, known = read_markers_file(markers_path, design)
        labels = known if np.any(known >= 0) else None
        result = Instantiator(design, carm).solve(uv, known=labels)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    mesh_path = Path(mesh_path) if mesh_path else out_path.with_suffix(".ply")
    export_mesh(result.mesh, mesh_path)
    out = solve_document(result, mesh_path=str(mesh_path))
    write_solve_json(out, out_path)
    return out
