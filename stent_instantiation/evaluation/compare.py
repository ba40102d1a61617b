"""Compare two runs of ``stent-instantiation evaluate`` frame by frame, still and motion apart.

The runs must cover the same frames (same preset and seed; e.g. synthetic centres and
the detector's: the scene stream does not depend on where the centres come from). For
each design and mode, the mean aligned mesh distance over the still frames, the motion
frames and all frames, for both runs, and the relative change.

Usage::

    python -m stent_instantiation.evaluation.compare out/eval out/eval_det
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: The compared measure (a ``FrameResult`` field).
MEASURE = "mesh_distance_aligned_mm"


def load_frames(run: str | Path) -> list[dict[str, Any]]:
    """The ``frames`` of ``RUN/evaluation.json`` (or of the JSON file ``run`` itself).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not an evaluation document.
    """
    path = Path(run)
    if path.is_dir():
        path = path / "evaluation.json"
    doc = json.loads(path.read_text(encoding="utf-8"))
    if not isinstance(doc, dict) or "frames" not in doc:
        raise ValueError(f"{path} is not an evaluation.json (no 'frames')")
    return doc["frames"]


def _key(f: dict[str, Any]) -> tuple[str, int, int, str]:
    return (f["design"], int(f["setup"]), int(f["frame"]), f["mode"])


def _mean(values: list[float]) -> float:
    ok = [v for v in values if v is not None and math.isfinite(v)]
    return sum(ok) / len(ok) if ok else math.nan


def compare(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (design, mode), the mean of :data:`MEASURE` in both runs, still and motion apart.

    Args:
        a: the first run's frames (:func:`load_frames`).
        b: the second run's frames, the same ones.

    Returns:
        One row per (design, mode): ``{"design", "mode", "still", "motion", "all"}``, each
        group ``{"a", "b", "change", "frames"}`` (means, relative change b/a - 1).

    Raises:
        ValueError: the runs do not cover the same frames.
    """
    A = {_key(f): f for f in a}
    B = {_key(f): f for f in b}
    if set(A) != set(B):
        only = sorted(set(A) ^ set(B))[:3]
        raise ValueError(f"the runs cover different frames (e.g. {only})")
    rows = []
    for design, mode in dict.fromkeys((k[0], k[3]) for k in A):
        keys = [k for k in A if k[0] == design and k[3] == mode]
        row: dict[str, Any] = {"design": design, "mode": mode}
        groups = {
            "still": [k for k in keys if not A[k]["motion"]],
            "motion": [k for k in keys if A[k]["motion"]],
            "all": keys,
        }
        for name, ks in groups.items():
            ma = _mean([A[k][MEASURE] for k in ks])
            mb = _mean([B[k][MEASURE] for k in ks])
            change = mb / ma - 1.0 if ma > 0 else math.nan
            row[name] = {"a": ma, "b": mb, "change": change, "frames": len(ks)}
        rows.append(row)
    return rows


def format_table(rows: list[dict[str, Any]], a_name: str, b_name: str) -> str:
    """A Markdown table of :func:`compare`'s rows."""
    lines = [
        f"Mean mesh distance (aligned, mm): {a_name} -> {b_name}",
        "",
        "| design | mode | still frames | motion frames | all frames |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [
            f"{r[g]['a']:.2f} -> {r[g]['b']:.2f} ({100 * r[g]['change']:+.0f} %)"
            for g in ("still", "motion", "all")
        ]
        lines.append(f"| {r['design']} | {r['mode']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: see the module docstring."""
    p = argparse.ArgumentParser(
        prog="python -m stent_instantiation.evaluation.compare",
        description="Compare two evaluate runs (still and motion frames apart).",
    )
    p.add_argument("a", type=Path, help="first run (folder or evaluation.json)")
    p.add_argument("b", type=Path, help="second run, the same frames")
    args = p.parse_args(argv)
    try:
        rows = compare(load_frames(args.a), load_frames(args.b))
    except (OSError, ValueError) as exc:
        print(f"evaluation_compare: error: {exc}", file=sys.stderr)
        return 2
    print(format_table(rows, str(args.a), str(args.b)), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
