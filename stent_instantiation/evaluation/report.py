"""The reports of an evaluation run: ``evaluation.json``, ``evaluation.md`` and plots.

- ``evaluation.json``: ``{"preset", "radial_scale", "carm", "per_design", "frames"}``,
  the preset's fields, the C-arm file's keys, :func:`~.metrics.per_design` and every
  :class:`~.metrics.FrameResult`;
- ``evaluation.md``: a title naming the preset, seed and centre source, the table of
  :func:`summary_table` (laid out like the paper's Table II) and the plots;
- ``angular_error.png``, ``mesh_distance.png``, ``marker_error.png``: the per-view plots
  of the paper's Fig. 5-6 (:func:`write_plots`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from stent_instantiation.evaluation.metrics import (
    FrameResult,
    finite_mean,
    per_design,
    reliability,
)

if TYPE_CHECKING:
    from stent_instantiation.evaluation.protocol import EvaluationPreset
    from stent_instantiation.geometry.carm import CArm


def summary_table(results: Sequence[FrameResult]) -> str:
    """A Markdown table laid out like the paper's Table II (plus our extra rows).

    One column per design and set-up, then ``all``; error rows are means over the
    instantiated frames (mm, deg, %), classification rows over the automatic mode.
    """
    columns = []
    for design in dict.fromkeys(r.design for r in results):
        for setup in sorted({r.setup for r in results if r.design == design}):
            rows = [r for r in results if r.design == design and r.setup == setup]
            frames = sorted({r.frame for r in rows})
            columns.append((f"{design} {setup + 1}", f"{frames[0] + 1}-{frames[-1] + 1}", rows))
    header = "| | " + " | ".join(c[0] for c in columns) + " | all |"
    lines = [header, "|---" * (len(columns) + 2) + "|"]
    lines.append("| frames | " + " | ".join(c[1] for c in columns) + " | |")

    def row(label: str, mode: str, key: str, fmt: str = "{:.2f}") -> str:
        cells = [fmt.format(finite_mean([r for r in c[2] if r.mode == mode], key)) for c in columns]
        cells.append(fmt.format(finite_mean([r for r in results if r.mode == mode], key)))
        return f"| {label} | " + " | ".join(cells) + " |"

    lines += [
        row("Angle (A) deg", "automatic", "angular_error_deg"),
        row("Angle (M) deg", "manual", "angular_error_deg"),
        row("Angle floor, true poses deg", "manual", "angular_error_floor_deg"),
        row("Mesh distance (A) mm", "automatic", "mesh_distance_aligned_mm"),
        row("Mesh distance (M) mm", "manual", "mesh_distance_aligned_mm"),
        row("Mesh distance raw (A) mm", "automatic", "mesh_distance_mm"),
        row("Marker distance (A) mm", "automatic", "marker_error_aligned_mm"),
        row("Marker distance (M) mm", "manual", "marker_error_aligned_mm"),
        row("Marker distance raw (A) mm", "automatic", "marker_error_mm"),
        row("Radial scale error (M) %", "manual", "radial_scale_error_pct", "{:.1f}"),
    ]
    lines += _classification_rows([c[2] for c in columns], results)
    return "\n".join(lines) + "\n"


def _classification_rows(
    columns: Sequence[Sequence[FrameResult]], results: Sequence[FrameResult]
) -> list[str]:
    """The table's automatic-mode rows, per column and then over all frames.

    Classification %, wrong and not flagged, and (when there are any) frames not
    instantiated.
    """
    groups = [[r for r in rows if r.mode == "automatic"] for rows in columns]
    groups.append([r for r in results if r.mode == "automatic"])
    cls = []
    for auto in groups:
        ok = sum(r.segments_correct for r in auto)
        tot = sum(r.segments_total for r in auto)
        cls.append(f"{100.0 * ok / max(tot, 1):.1f}")
    lines = ["| Classification (A) % | " + " | ".join(cls) + " |"]
    unflagged = [str(sum(r.wrong_unflagged for r in auto)) for auto in groups]
    lines.append("| Wrong and not flagged (A) | " + " | ".join(unflagged) + " |")
    ok_wrong, right_ok = [], []
    for auto in groups:
        n_ok = sum(r.status_counts.get("ok", 0) for r in auto)
        n_right = sum(r.segments_correct for r in auto)
        wrong = sum(r.wrong_unflagged for r in auto)
        ok_wrong.append(f"{100.0 * wrong / n_ok:.2f}" if n_ok else "-")
        right_ok.append(
            f"{100.0 * sum(r.right_ok for r in auto) / n_right:.1f}" if n_right else "-"
        )
    lines.append("| `ok` that are wrong (A) % | " + " | ".join(ok_wrong) + " |")
    lines.append("| Right and `ok` (A) % of right | " + " | ".join(right_ok) + " |")
    if any(not r.instantiated for r in results):
        failed = [str(sum(not r.instantiated for r in auto)) for auto in groups]
        lines.append("| Frames not instantiated (A) | " + " | ".join(failed) + " |")
    return lines


def write_plots(results: Sequence[FrameResult], out_dir: Path) -> list[Path]:
    """Per-view plots like the paper's Fig. 5-6 (PNG), one panel per design.

    Returns the files written: ``angular_error.png``, ``mesh_distance.png`` and
    ``marker_error.png`` in ``out_dir``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    designs = list(dict.fromkeys(r.design for r in results))
    for key, ylabel, name in (
        ("angular_error_deg", "angular error (deg)", "angular_error"),
        ("mesh_distance_aligned_mm", "mesh distance (mm)", "mesh_distance"),
        ("marker_error_aligned_mm", "3D marker distance (mm)", "marker_error"),
    ):
        fig, axes = plt.subplots(len(designs), 1, figsize=(9, 2.6 * len(designs)), squeeze=False)
        for ax, design in zip(axes[:, 0], designs, strict=True):
            for mode, marker in (("manual", "o"), ("automatic", "x")):
                rows = [r for r in results if r.design == design and r.mode == mode]
                ax.plot(
                    [r.frame + 1 for r in rows],
                    [getattr(r, key) for r in rows],
                    marker,
                    label=mode,
                    markersize=4,
                )
            ax.set_title(design, fontsize=9)
            ax.set_ylabel(ylabel, fontsize=8)
            ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        axes[-1, 0].set_xlabel("frame (13 views per set-up, then motion frames)")
        fig.tight_layout()
        path = out_dir / f"{name}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths


def reliability_table(results: Sequence[FrameResult]) -> str:
    """The reliability diagram as a Markdown table (automatic mode, all designs).

    Per bin of the classifier's calibrated P(right): segments, mean P, share right.
    """
    lines = [
        "| P(right) bin | segments | mean P(right) | fraction right |",
        "|---|---|---|---|",
    ]
    for b in reliability(results):
        mean = "-" if not b["segments"] else f"{b['mean_p']:.4f}"
        frac = "-" if not b["segments"] else f"{b['fraction_right']:.3f}"
        lines.append(f"| {b['lo']:.3f}-{b['hi']:.3f} | {b['segments']} | {mean} | {frac} |")
    return "\n".join(lines)


def write_reliability_plot(results: Sequence[FrameResult], out_dir: Path) -> Path | None:
    """``reliability.png``: fraction right against mean P(right) per bin (None: no P)."""
    bins = [b for b in reliability(results) if b["segments"]]
    if not bins:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4.0))
    ax.plot([0, 1], [0, 1], "--", color="grey", lw=1, label="calibrated")
    ax.plot(
        [b["mean_p"] for b in bins], [b["fraction_right"] for b in bins], "o-", label="measured"
    )
    for b in bins:
        ax.annotate(str(b["segments"]), (b["mean_p"], b["fraction_right"]), fontsize=7)
    ax.set_xlabel("calibrated P(right) (bin mean)")
    ax.set_ylabel("fraction of segments right")
    ax.set_xlim(0, 1.01)
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out_dir / "reliability.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def evaluation_document(
    preset: EvaluationPreset, radial_scale: bool, carm: CArm, results: Sequence[FrameResult]
) -> dict[str, Any]:
    """The ``evaluation.json`` document (module docstring) of one run."""
    return {
        "preset": asdict(preset),
        "radial_scale": radial_scale,
        "carm": carm.to_dict(),
        "per_design": per_design(results),
        "reliability": reliability(results),
        "frames": [asdict(r) for r in results],
    }


def evaluation_title(preset: EvaluationPreset, radial_scale: bool) -> str:
    """The Markdown title of a run: preset, seed and where the centres came from."""
    source = (
        f"centres from the `{preset.detector}` detector on rendered frames"
        if preset.centres == "detector"
        else "synthetic centres"
    )
    if not radial_scale:
        source += ", rigid segments (no radial scale)"
    return f"# Evaluation, preset `{preset.name}` (seed {preset.seed}, {source})"


def write_evaluation(
    out_dir: str | Path,
    preset: EvaluationPreset,
    radial_scale: bool,
    carm: CArm,
    results: Sequence[FrameResult],
) -> tuple[dict[str, Any], str]:
    """Write a run's ``evaluation.json``, plots and ``evaluation.md`` into ``out_dir``.

    Args:
        out_dir: the output folder (created).
        preset: the run's conditions.
        radial_scale: whether the segment poses had their radial scale.
        carm: the C-arm the run was seen through.
        results: every frame's numbers.

    Returns:
        ``(the JSON document, the Markdown summary table)``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = summary_table(results)
    doc = evaluation_document(preset, radial_scale, carm, results)
    (out / "evaluation.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    plots = write_plots(results, out)
    rel = write_reliability_plot(results, out)
    md = [evaluation_title(preset, radial_scale), "", table, ""]
    if rel is not None:
        md += ["Reliability of the calibrated status (automatic mode):", ""]
        md += [reliability_table(results), "", f"![reliability]({rel.name})", ""]
    md += [f"![{p.stem}]({p.name})" for p in plots]
    (out / "evaluation.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    return doc, table
