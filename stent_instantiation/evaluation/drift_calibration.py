"""The marker-drift calibration: the true-pose angle floor per graft and drift preset.

The angle floor (:func:`~stent_instantiation.evaluation.metrics.angle_floor_deg`) is the
angular error that the design's (undrifted) markers give with the *true* segment poses
and deformations: what marker drift alone costs any pose solver. The reference paper
measured manual angle errors of 2.83-4.43 deg on its iliac graft and about 3.6-3.7 deg
on the two aortic ones (its Table of per-set-up errors); a simulator whose floor alone is
above those numbers is harsher than the evidence. This module draws many deployments per
preset and reports the mean floor per graft beside the paper's bound, so the calibration
of :data:`~stent_instantiation.sim.deployment.PAPER_DRIFT_CIRC_DEG` can be rerun.

The floor is independent of the view (the centre alignment is a 3D shift and the angles
are taken in each segment's own frame), so deployments are judged in the isocenter frame
and no image is rendered.

Usage::

    python -m stent_instantiation.evaluation.drift_calibration --deployments 200
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stent_instantiation.evaluation.metrics import angle_floor_deg
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.io.resources import resolve_design
from stent_instantiation.sim.deployment import DeploymentParams, deploy

#: The paper's manual angle errors that the floor must not exceed (deg), per shipped graft.
PAPER_ANGLE_BOUND_DEG = {"iliac": 2.8, "fenestrated": 3.7, "thoracic": 3.6}
#: Seed-sequence tag of the calibration's deployments.
CALIBRATION_SEED_TAG = 9_101


@dataclass(frozen=True)
class FloorRow:
    """The floor of one graft under one drift preset.

    Attributes:
        design: design name.
        preset: deployment preset (:data:`~stent_instantiation.sim.deployment.DEPLOYMENT_PRESETS`).
        deployments: how many deployments were drawn.
        mean_deg: mean floor over them (deg).
        p90_deg: 90th percentile of the per-deployment floor (deg).
        bound_deg: the paper's manual angle error for this graft (deg), NaN if unknown.
    """

    design: str
    preset: str
    deployments: int
    mean_deg: float
    p90_deg: float
    bound_deg: float


def floors_deg(design: Design, preset: str, deployments: int, seed: int = 0) -> np.ndarray:
    """``(deployments,)`` true-pose angle floors (deg) of random ``preset`` deployments.

    Raises:
        ValueError: unknown preset or ``deployments < 1``.
    """
    if deployments < 1:
        raise ValueError(f"deployments must be >= 1, got {deployments!r}")
    rng = np.random.default_rng([CALIBRATION_SEED_TAG, seed])
    out = np.empty(deployments)
    for k in range(deployments):
        dep = deploy(design, DeploymentParams.random(rng, preset), rng)
        out[k] = angle_floor_deg(design, dep, dep.segment_R, dep.segment_t, dep.marker_positions)
    return out


def calibration_rows(
    designs: Sequence[str], presets: Sequence[str], deployments: int, seed: int = 0
) -> list[FloorRow]:
    """One :class:`FloorRow` per design and preset."""
    rows = []
    for name in designs:
        design = load_design(resolve_design(name))
        for preset in presets:
            f = floors_deg(design, preset, deployments, seed)
            rows.append(
                FloorRow(
                    design.name,
                    preset,
                    deployments,
                    float(f.mean()),
                    float(np.percentile(f, 90)),
                    PAPER_ANGLE_BOUND_DEG.get(design.name, float("nan")),
                )
            )
    return rows


def markdown(rows: Sequence[FloorRow]) -> str:
    """The rows as the Markdown table of docs/evaluation.md, "Marker drift"."""
    lines = [
        "| graft | drift preset | deployments | floor mean (deg) | floor p90 (deg) "
        "| paper's manual error (deg) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.design} | {r.preset} | {r.deployments} | {r.mean_deg:.2f} "
            f"| {r.p90_deg:.2f} | {r.bound_deg:.1f} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the calibration table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--designs", default="iliac,fenestrated,thoracic")
    ap.add_argument("--presets", default="paper,harsh_drift")
    ap.add_argument("--deployments", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rows = calibration_rows(
        args.designs.split(","), args.presets.split(","), args.deployments, args.seed
    )
    sys.stdout.write(markdown(rows) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
