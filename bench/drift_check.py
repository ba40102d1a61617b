"""The drift check on the evaluation's frames: narrow against wide noise model.

Usage: .venv/bin/python bench/drift_check.py [--preset harsh_drift] [--designs
iliac,fenestrated,thoracic] [--setups 1] [--seed 0]

Runs the evaluation protocol (``evaluation.protocol.evaluate``, synthetic centres) and
classifies every automatic frame twice more, through ``pipeline.classify_frame``'s
inputs: with the configured noise model and the drift check off
(``drift_check_chi2=inf``), and with the wide model (``drift_mm`` = ``wide_drift_mm``)
always. Per frame it prints the narrow result's reduced chi-square
(``classify.drift_check.frame_chi2``), the wide result's under the wide model, the
segments each reads right (``sim.detections.segments_correct``) and whether the default
classifier (the check on) widened the frame; then a summary per design. This is the
table the threshold ``drift_check_chi2`` was chosen from (docs/classification.md,
"Drift check"). Deterministic for a given ``--seed``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

import stent_instantiation.evaluation.protocol as protocol
import stent_instantiation.pipeline as pipeline
from stent_instantiation.classify import ClassifierConfig
from stent_instantiation.classify.drift_check import frame_chi2
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import segments_correct


def _chi2(res, cfg: ClassifierConfig, design, carm) -> float:
    from stent_instantiation.classify.frame import effective_drift_mm
    from stent_instantiation.classify.pattern import _model

    eff = replace(cfg, drift_mm=effective_drift_mm(cfg, float(_model(design).radius_mm.mean())))
    poses = {s.index: (s.R, s.t, s.reprojection_rms_px, "") for s in res.segments}
    poses = {
        i: p
        for i, p, s in zip(poses, poses.values(), res.segments, strict=True)
        if s.status != SegmentStatus.FAILED
    }
    nm = {s.index: s.n_markers for s in res.segments}
    return frame_chi2(poses, nm, float(carm.f_px[0]), eff)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="harsh_drift")
    ap.add_argument("--designs", default="iliac,fenestrated,thoracic")
    ap.add_argument("--setups", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    orig = pipeline.classify_markers
    stash: dict[str, object] = {}
    rows: list[tuple] = []

    def frame_inputs(*a, **k):
        out = orig_inputs(*a, **k)
        stash["auto"] = out[0]["automatic"]
        return out

    def right(res) -> int:
        uv, truth = stash["auto"][0], stash["auto"][3]
        if len(uv) != res.labels.shape[0]:  # isolated detections were left out
            return -1
        ok = segments_correct(
            [s.detections for s in res.segments],
            [s.status == SegmentStatus.FAILED for s in res.segments],
            truth,
        )
        return int(ok.sum())

    def classify(design, carm, uv, scores=None, **kw):
        res = orig(design, carm, uv, scores, **kw)
        known = kw.get("known")
        if known is None or (np.asarray(known)[:, 0] < 0).any():
            cfg = kw.get("config") or ClassifierConfig()
            narrow_cfg = replace(cfg, drift_check_chi2=float("inf"))
            wide_cfg = replace(narrow_cfg, drift_mm=cfg.wide_drift_mm)
            narrow = orig(design, carm, uv, scores, **{**kw, "config": narrow_cfg})
            wide = orig(design, carm, uv, scores, **{**kw, "config": wide_cfg})
            rows.append(
                (
                    design.name,
                    _chi2(narrow, narrow_cfg, design, carm),
                    _chi2(wide, wide_cfg, design, carm),
                    right(narrow),
                    right(wide),
                    right(res),
                    res.wide_drift,
                    len(res.segments),
                )
            )
        return res

    orig_inputs = protocol._frame_inputs
    protocol._frame_inputs = frame_inputs
    pipeline.classify_markers = classify
    try:
        preset = replace(
            protocol.PRESETS[args.preset],
            designs=tuple(args.designs.split(",")),
            setups=args.setups,
            seed=args.seed,
        )
        protocol.evaluate(preset, load_carm(resolve_carm(DEFAULT_CARM)), log=None)
    finally:
        protocol._frame_inputs = orig_inputs
        pipeline.classify_markers = orig
    print("| design | chi2 narrow | chi2 wide | right narrow | right wide | check on | widened |")
    print("|---|---|---|---|---|---|---|")
    for name, c0, c1, k0, k1, k, w, n in rows:
        print(f"| {name} | {c0:.2f} | {c1:.2f} | {k0}/{n} | {k1}/{n} | {k}/{n} | {int(w)} |")
    print()
    for name in dict.fromkeys(r[0] for r in rows):
        r = [x for x in rows if x[0] == name]
        tot = sum(x[7] for x in r)
        c0 = [x[1] for x in r]
        pct = [100.0 * sum(x[j] for x in r) / tot for j in (3, 4, 5)]
        print(
            f"{name}: chi2 narrow {min(c0):.2f}-{max(c0):.2f}; right narrow {pct[0]:.1f} %, "
            f"wide {pct[1]:.1f} %, check on {pct[2]:.1f} % "
            f"({sum(x[6] for x in r)} of {len(r)} widened)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
