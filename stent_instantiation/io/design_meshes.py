"""The design part of the main job (``make demo``): every shipped design's mesh.

Loads every shipped design, builds its full-resolution reference mesh and writes it as
.ply, .stl and .obj with a summary (Markdown and JSON) under the output folder. The rest
of the job (a simulated stream through the ROS 2 graph) is
:mod:`stent_instantiation.nodes.tools.demo_job`.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.geometry.mesh import EXPORT_FORMATS, build_mesh, export_mesh
from stent_instantiation.io.resources import shipped_designs
from stent_instantiation.stopwatch import elapsed_ms


def run_demo(
    out_dir: str | Path,
    designs: Sequence[str | Path] | None = None,
    log: TextIO = sys.stderr,
) -> dict:
    """Build and export the meshes of ``designs`` (default: all shipped) into ``out_dir``.

    Writes ``out_dir/meshes/NAME.{ply,stl,obj}`` (graft frame, mm) and the summary as
    ``summary.json`` and ``summary.md``; one line per design on ``log``.

    Returns:
        The summary document: ``{"designs": [{"name", "file", "height_mm",
        "diameter_range_mm", "segments", "markers_per_segment", "fenestrations",
        "scallops", "counts", "build_ms", "files"}]}``.
    """
    out = Path(out_dir)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    paths = [Path(p) for p in designs] if designs else shipped_designs()
    rows = []
    for i, path in enumerate(paths, 1):
        design = load_design(path)  # its name is a checked file stem (design-format.md)
        t0 = time.perf_counter()
        mesh = build_mesh(design)
        build_ms = elapsed_ms(t0)
        files = [
            str(export_mesh(mesh, out / "meshes" / f"{design.name}{ext}").relative_to(out))
            for ext in EXPORT_FORMATS
        ]
        rows.append(_row(design, path, mesh.counts(), build_ms, files))
        print(
            f"[{i}/{len(paths)}] {design.name}: mesh built in {build_ms:.1f} ms, "
            f"wrote {', '.join(files)}",
            file=log,
        )
    summary = {"designs": rows}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    (out / "summary.md").write_text(_markdown(rows), encoding="utf-8")
    print(f"summary: {out / 'summary.md'}", file=log)
    return summary


def _row(design: Design, path: Path, counts: dict, build_ms: float, files: list[str]) -> dict:
    return {
        "name": design.name,
        "file": str(path),
        "height_mm": design.height_mm,
        "diameter_range_mm": [
            2.0 * float(design.radius_knots_mm[:, 1].min()),
            2.0 * float(design.radius_knots_mm[:, 1].max()),
        ],
        "segments": len(design.segments),
        "markers_per_segment": len(design.markers),
        "fenestrations": [h.name for h in design.fenestrations],
        "scallops": [h.name for h in design.scallops],
        "counts": counts,
        "build_ms": build_ms,
        "files": files,
    }


def _markdown(rows: list[dict]) -> str:
    lines = [
        "# Shipped stent graft designs",
        "",
        "Reference (straight) meshes at 1 mm x 1 deg graft resolution, graft frame, mm.",
        "Build time is one cold call in this run; `bench/mesh_build.py` measures it properly.",
        "",
        "| design | height (mm) | diameter (mm) | segments | fenestrations | scallops "
        "| graft vertices | stent vertices | marker solids | build (ms) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        c = r["counts"]
        d0, d1 = r["diameter_range_mm"]
        lines.append(
            f"| {r['name']} | {r['height_mm']:g} | {d0:g}-{d1:g} | {r['segments']} "
            f"| {len(r['fenestrations'])} | {len(r['scallops'])} | {c['graft_vertices']} "
            f"| {c['stent_vertices']} | {r['segments'] * r['markers_per_segment']} "
            f"| {r['build_ms']:.1f} |"
        )
    lines += ["", "Files:", ""]
    lines += [f"- {r['name']}: " + ", ".join(f"`{f}`" for f in r["files"]) for r in rows]
    return "\n".join(lines) + "\n"
