"""Benchmark: automatic marker classification (stent_instantiation.classify).

The paper-conditions protocol of the classification issue: for each of the grafts
iliac, fenestrated and thoracic, ``--scenes`` deployments (``--preset``, default "paper":
bending up to 60 degrees, twist, gap compression, ovalisation, marker drift axial sigma
0.25-0.75 mm and circumferential 1.5-3.5 deg; "harsh_drift": isotropic 0.5-1.5 mm) seen
in the paper's 13 views (primary angle -90 .. 90 degrees in 15 degree steps), with
Gaussian centre noise, the fenestrated graft's commercial gold markers as distractors,
detections closer than 2 px merged into their mean, and (``--drop``) a share of
segments missing one marker. Two conditions: ``paper`` (0.5 px) and ``motion`` (1 px,
the motion-blurred frames of the paper's §IV-C).

Per graft and condition it prints: the share of segments classified exactly right, the
number of wrong segments and the share of them flagged ``ambiguous`` or ``failed``, the
status counts, the share of right segments that are flagged anyway, and the time per
frame (median and 90th percentile, ms) cold and warm-started (the warm start gets the
cold result of the same frame and detections with 0.2 px of new noise, as the next frame
of a stream). Times are machine-dependent, so the table also gives the warm median as a
ratio to a reference measured in the same loop: ``classify_markers`` on the frame's
stent-marker detections with every label known (input checks, the batched RPnP of every
segment and the status assembly; the fixed cost of any frame).

Run: ``.venv/bin/python bench/classify.py --seed 0 --scenes 3``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stent_instantiation.classify import Classification, classify_markers
from stent_instantiation.geometry.carm import PAPER_PRIMARY_ANGLES_DEG, CArm, load_carm
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.io.resources import config_dir
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import segments_correct, synthetic_detections
from stent_instantiation.sim.scene import SceneOptions, make_scene

GRAFTS = ("iliac", "fenestrated", "thoracic")
CONDITIONS = {"paper": 0.5, "motion": 1.0}
MERGE_PX = 2.0


def make_case(markers_iso, view, rng, noise_px, distractors_iso, drop):
    """Detections of one view: noise, one marker dropped in a share of segments,
    distractors, merges (``stent_instantiation.sim.detections``)."""
    det = synthetic_detections(
        markers_iso, view, rng, noise_px, distractors_iso, merge_px=MERGE_PX, drop_share=drop
    )
    return det.uv, det


def correct(res: Classification, det) -> np.ndarray:
    """Per segment: exactly the ground-truth detections (a type of a merged detection
    may be left missing)."""
    return segments_correct(
        [s.detections for s in res.segments],
        [s.status == SegmentStatus.FAILED for s in res.segments],
        det,
    )


def oracle_right(design: Design, dep, view: CArm, det) -> np.ndarray:
    """``(n,)`` bool: the oracle's assignment of each segment is right.

    The oracle knows every segment's true pose, ovalisation and radial compression but
    not the marker drift: it projects the design's (undrifted) markers so deformed and
    assigns each segment's markers to the frame's detections (all of them, distractors
    included) by a Hungarian assignment on squared image distances. What is left wrong
    is the ambiguity the drift alone makes: the ceiling of any classifier that uses
    the geometry only.
    """
    from scipy.optimize import linear_sum_assignment

    from stent_instantiation.geometry.carm import project_points

    local = np.stack([design.segment_markers_local(i) for i in range(len(design.segments))])
    inplane = np.array([d.in_plane for d in dep.deformations])
    local[..., :2] = np.einsum("nij,nmj->nmi", inplane, local[..., :2])
    iso = np.einsum("nij,nmj->nmi", dep.segment_R, local) + dep.segment_t[:, None, :]
    R_ci, t_ci = view.camera_from_isocenter()
    n, m = local.shape[:2]
    uvp = project_points(iso.reshape(-1, 3) @ R_ci.T + t_ci, view).reshape(n, m, 2)
    chosen = []
    for i in range(n):
        d2 = ((uvp[i][:, None, :] - det.uv[None, :, :]) ** 2).sum(-1)
        rows, cols = linear_sum_assignment(d2)
        pick = np.full(m, -1, dtype=np.int64)
        pick[rows] = cols
        chosen.append(pick)
    return segments_correct(chosen, [False] * n, det)


def run_graft(
    name: str, design: Design, carm: CArm, noise_px: float, args: argparse.Namespace
) -> dict:
    rng = np.random.default_rng([args.seed, GRAFTS.index(name), int(noise_px * 100)])
    distract = name == "fenestrated"
    stats: Counter = Counter()
    cold_ms, warm_ms, ref_ms = [], [], []
    for _ in range(args.scenes):
        scene = make_scene(
            design, rng, SceneOptions(deployment_preset=args.preset, distractors=True)
        )
        extra = scene.distractor_positions if distract else None
        for a in PAPER_PRIMARY_ANGLES_DEG:
            view = carm.with_angles(a, 0.0)
            uv, det = make_case(
                scene.deployment.marker_positions, view, rng, noise_px, extra, args.drop
            )
            stats["oracle_right"] += int(oracle_right(design, scene.deployment, view, det).sum())
            t0 = time.perf_counter()
            res = classify_markers(design, view, uv)
            cold_ms.append((time.perf_counter() - t0) * 1e3)
            ok = correct(res, det)
            for s, k in zip(res.segments, ok, strict=True):
                stats["segments"] += 1
                stats[f"status_{s.status.value}"] += 1
                if k:
                    stats["right"] += 1
                    stats["right_flagged"] += s.status != SegmentStatus.OK
                else:
                    stats["wrong"] += 1
                    stats["wrong_flagged"] += s.status != SegmentStatus.OK
            uv2 = uv + np.random.default_rng(len(cold_ms)).normal(0.0, 0.2, uv.shape)
            t0 = time.perf_counter()
            res2 = classify_markers(design, view, uv2, previous=res)
            warm_ms.append((time.perf_counter() - t0) * 1e3)
            known = np.full((len(uv), 2), -1, dtype=np.int64)
            for i, k in zip(*np.nonzero(det.gt >= 0), strict=True):
                known[det.gt[i, k]] = (i, k)
            lab = known[:, 0] >= 0  # the reference: the stent markers, labelled
            t0 = time.perf_counter()
            classify_markers(design, view, uv[lab], known=known[lab])
            ref_ms.append((time.perf_counter() - t0) * 1e3)
            ok2 = correct(res2, det)
            stats["warm_used"] += res2.warm_started
            stats["warm_right"] += int(ok2.sum())
            stats["warm_wrong_ok"] += sum(
                (not k) and s.status == SegmentStatus.OK
                for s, k in zip(res2.segments, ok2, strict=True)
            )
    stats["frames"] = len(cold_ms)
    return {
        "stats": stats,
        "cold_ms": np.array(cold_ms),
        "warm_ms": np.array(warm_ms),
        "ref_ms": np.array(ref_ms),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    ap.add_argument("--scenes", type=int, default=3, help="deployments per graft (default 3)")
    ap.add_argument("--drop", type=float, default=0.0, help="share of segments missing one marker")
    ap.add_argument(
        "--preset", default="paper", help="deployment preset: paper (default) or harsh_drift"
    )
    ap.add_argument(
        "--conditions",
        default="paper,motion",
        help="comma list of: " + ", ".join(f"{k} ({v} px)" for k, v in CONDITIONS.items()),
    )
    ap.add_argument(
        "--grafts", default=",".join(GRAFTS), help=f"comma list of: {', '.join(GRAFTS)}"
    )
    args = ap.parse_args(argv)
    grafts = [g.strip() for g in args.grafts.split(",") if g.strip()]
    for g in grafts:
        if g not in GRAFTS:
            ap.error(f"unknown graft {g!r} (choose from {', '.join(GRAFTS)})")
    if args.scenes < 1:
        ap.error(f"--scenes must be >= 1, got {args.scenes}")
    conds = [c.strip() for c in args.conditions.split(",") if c.strip()]
    for c in conds:
        if c not in CONDITIONS:
            ap.error(f"unknown condition {c!r} (choose from {', '.join(CONDITIONS)})")
    carm = load_carm(config_dir() / "carm" / "flat_panel_512.yaml")
    designs = {g: load_design(config_dir() / "designs" / f"{g}.yaml") for g in grafts}
    print(
        f"# classification bench: seed {args.seed}, {args.scenes} deployments x 13 views per "
        f"graft, drop {args.drop:g}; {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
    )
    for c in conds:
        noise = CONDITIONS[c]
        print(f"\n## {c}: {noise} px centre noise\n")
        print(
            "| graft | frames | segments | right | wrong | wrong flagged | ok / ambiguous / "
            "failed | right but flagged | cold ms (median / p90) | warm ms (median / p90) "
            "| warm / known-labels ratio | warm right | warm wrong ok | oracle right |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        tot: Counter = Counter()
        for g in grafts:
            r = run_graft(g, designs[g], carm, noise, args)
            s = r["stats"]
            tot.update(s)
            wrong_flag = s["wrong_flagged"] / s["wrong"] if s["wrong"] else 1.0
            print(
                f"| {g} | {s['frames']} | {s['segments']} | {s['right'] / s['segments']:.1%} | "
                f"{s['wrong']} | {wrong_flag:.0%} | {s['status_ok']} / "
                f"{s['status_ambiguous']} / {s['status_failed']} | "
                f"{s['right_flagged'] / max(s['right'], 1):.0%} | "
                f"{np.median(r['cold_ms']):.1f} / {np.percentile(r['cold_ms'], 90):.1f} | "
                f"{np.median(r['warm_ms']):.1f} / {np.percentile(r['warm_ms'], 90):.1f} | "
                f"{np.median(r['warm_ms']) / np.median(r['ref_ms']):.2f} | "
                f"{s['warm_right'] / s['segments']:.1%} | {s['warm_wrong_ok']} | "
                f"{s['oracle_right'] / s['segments']:.1%} |"
            )
        wrong_flag = tot["wrong_flagged"] / tot["wrong"] if tot["wrong"] else 1.0
        print(
            f"| all | {tot['frames']} | {tot['segments']} | "
            f"{tot['right'] / tot['segments']:.1%} | {tot['wrong']} | {wrong_flag:.0%} | "
            f"{tot['status_ok']} / {tot['status_ambiguous']} / {tot['status_failed']} | "
            f"{tot['right_flagged'] / max(tot['right'], 1):.0%} | | | | "
            f"{tot['warm_right'] / tot['segments']:.1%} | {tot['warm_wrong_ok']} | "
            f"{tot['oracle_right'] / tot['segments']:.1%} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
