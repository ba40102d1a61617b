"""Fit the classifier's confidence model on simulated frames (:mod:`..classify.calibration`).

``python -m stent_instantiation.evaluation.calibration_fit --write`` draws frames like
the evaluation's automatic mode -- the shipped grafts (and their shape-coded variants
with synthetic shape probabilities when :mod:`stent_instantiation.sim.shape_evidence`
is there), the ``"paper"`` deployment preset and a share of ``"harsh_drift"`` ones,
0.5 px centre noise (1 px on a quarter of the frames), markers within 1.5 px merged,
the fenestrated graft's distractors, and 0, 10 or 20 false detections
(:mod:`stent_instantiation.sim.false_detections`) -- in random views, classifies them
with :func:`stent_instantiation.pipeline.classify_frame` (a third of them again, warm
started from the first result with 0.2 px of new noise), and records every posed
segment's features and whether it is right. The random streams are
``default_rng([seed, 7, ...])`` with ``--seed`` (default :data:`DEFAULT_SEED`); the
evaluation protocol draws ``[seed, 0..2]`` with its preset seed (0), so the two sets of
frames are disjoint.

The logistic weights are fitted on the frames of the even-numbered deployments, the
``ok`` threshold is chosen on the odd-numbered ones (at most 0.1 % wrong ``ok``), and
``--write`` stores both in ``stent_instantiation/classify/calibration_table.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stent_instantiation.classify.calibration import (
    FEATURES,
    choose_threshold,
    fit_logistic,
)
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import CArm, load_carm
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.pipeline import InstantiatorConfig, classify_frame
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.sim.detections import segments_correct, synthetic_detections
from stent_instantiation.sim.scene import SceneOptions, make_scene

#: The fitting set's seed (the evaluation's presets use 0).
DEFAULT_SEED = 7001
#: Share of wrong ``ok`` segments the threshold allows on the threshold half.
MAX_WRONG_OK = 0.001
GRAFTS = ("iliac", "fenestrated", "thoracic")
TABLE_PATH = Path(__file__).resolve().parents[1] / "classify" / "calibration_table.py"


@dataclass
class Rows:
    """The fitting data: feature rows, truths, deployments, shape evidence or not."""

    x: list[np.ndarray]
    y: list[np.ndarray]
    group: list[np.ndarray]
    shape: list[np.ndarray]

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(x (S, F), y (S,), group (S,), shape (S,) bool)``."""
        return (
            np.vstack(self.x),
            np.concatenate(self.y),
            np.concatenate(self.group),
            np.concatenate(self.shape),
        )


def shape_evidence_available() -> bool:
    """Whether the synthetic shape evidence of the shape-coded designs is importable."""
    try:
        from stent_instantiation.sim.shape_evidence import synthetic_shape_probs  # noqa: F401
    except ImportError:
        return False
    return True


def collect(
    designs: list[Design],
    carm: CArm,
    seed: int,
    scenes: int,
    views: int,
    log: object = None,
) -> Rows:
    """Classify the fitting frames and record every posed segment's features.

    Args:
        designs: the designs.
        carm: the C-arm (random primary angles in [-90, 90] deg).
        seed: the fitting set's seed.
        scenes: deployments per design (every third ``"harsh_drift"``).
        views: views per deployment.
        log: a stream for one line per design, or None.
    """
    from stent_instantiation.evaluation.protocol import add_false_positives, synthetic_probs

    rows = Rows([], [], [], [])
    config = InstantiatorConfig()
    for di, design in enumerate(designs):
        t0 = time.perf_counter()
        base = design.name.removesuffix("_coded")
        for sc in range(scenes):
            rng = np.random.default_rng([seed, 7, di, sc])
            preset = "harsh_drift" if sc % 3 == 2 else "paper"
            scene = make_scene(design, rng, SceneOptions(deployment_preset=preset))
            extra = scene.distractor_positions if base == "fenestrated" else None
            for _ in range(views):
                view = carm.with_angles(float(rng.uniform(-90.0, 90.0)), 0.0)
                noise = 1.0 if rng.random() < 0.25 else 0.5
                det = synthetic_detections(
                    scene.deployment.marker_positions,
                    view,
                    rng,
                    noise,
                    extra,
                    merge_px=1.5,
                    marker_shapes=design.marker_shape_ids,
                )
                n_fp = int(rng.choice([0, 0, 10, 20]))
                uv, scores, truth = add_false_positives(det.uv, None, det, scene, view, n_fp, rng)
                probs = synthetic_probs(design, truth, rng)
                try:
                    res = classify_frame(design, view, uv, scores, config=config, shape_probs=probs)
                except StentInstantiationError:  # a refused frame has no segments
                    continue
                _add(rows, res, truth, sc, probs is not None)
                if rng.random() < 1.0 / 3.0:
                    uv2 = uv + rng.normal(0.0, 0.2, uv.shape)
                    res2 = classify_frame(
                        design, view, uv2, scores, previous=res, config=config, shape_probs=probs
                    )
                    _add(rows, res2, truth, sc, probs is not None)
        if log is not None:
            n = sum(len(y) for y in rows.y)
            print(f"{design.name}: {time.perf_counter() - t0:.0f} s, {n} rows so far", file=log)
    return rows


def _add(rows: Rows, res: object, truth: object, group: int, shape: bool) -> None:
    """Append the posed segments of one classification to ``rows``."""
    segs = res.segments  # type: ignore[attr-defined]
    feats = res.features  # type: ignore[attr-defined]
    if feats is None:
        return
    right = segments_correct(
        [s.detections for s in segs],
        [s.status == SegmentStatus.FAILED for s in segs],
        truth,  # type: ignore[arg-type]
    )
    keep = np.isfinite(feats).all(axis=1)
    rows.x.append(feats[keep])
    rows.y.append(right[keep].astype(float))
    rows.group.append(np.full(int(keep.sum()), group))
    rows.shape.append(np.full(int(keep.sum()), shape))


def fit(x: np.ndarray, y: np.ndarray, group: np.ndarray) -> dict[str, object]:
    """Weights on the even groups, threshold on the odd ones; the numbers of both halves."""
    from stent_instantiation.classify.calibration import CalibrationModel

    a = group % 2 == 0
    mean, scale, w, b = fit_logistic(x[a], y[a], l2=1e-3)
    model = CalibrationModel(FEATURES, mean, scale, w, b, 1.0)
    p = model.probability(x)
    tau = choose_threshold(p[~a], y[~a], MAX_WRONG_OK)
    out: dict[str, object] = {"mean": mean, "scale": scale, "weights": w, "bias": b, "tau": tau}
    for name, sel in (("fit half", a), ("threshold half", ~a)):
        ok = p[sel] >= tau
        yy = y[sel] > 0.5
        out[name] = {
            "segments": int(sel.sum()),
            "right": int(yy.sum()),
            "ok": int(ok.sum()),
            "wrong_ok": int((ok & ~yy).sum()),
            "right_ok_pct": 100.0 * float((ok & yy).sum()) / max(int(yy.sum()), 1),
        }
    return out


def write_table(
    results: dict[str, dict[str, object]], source: str, path: Path = TABLE_PATH
) -> None:
    """Write the coefficients as :mod:`stent_instantiation.classify.calibration_table`.

    ``results``: per model kind (``"plain"``, ``"shape"``), :func:`fit`'s result. The
    text is laid out as ``ruff format`` would (one number per line).
    """

    def tup(v: object, indent: str) -> str:
        inner = "".join(f"{indent}    {float(a)!r},\n" for a in np.asarray(v, float))
        return "(\n" + inner + indent + ")"

    lines = [
        '"""The shipped confidence models\' coefficients (:mod:`.calibration`).',
        "",
        "Generated by ``python -m stent_instantiation.evaluation.calibration_fit --write``;",
        "do not edit by hand (rerun the command). Empty ``MODELS``: the margin rule is used.",
        '"""',
        "",
        "FEATURES: tuple[str, ...] = (",
        *[f'    "{f}",' for f in FEATURES],
        ")",
        "MODELS: dict[str, dict] = {",
    ]
    for kind, r in results.items():
        lines += [
            f'    "{kind}": {{',
            f'        "mean": {tup(r["mean"], "        ")},',
            f'        "scale": {tup(r["scale"], "        ")},',
            f'        "weights": {tup(r["weights"], "        ")},',
            f'        "bias": {float(r["bias"])!r},',  # type: ignore[arg-type]
            f'        "ok_probability": {float(r["tau"])!r},',  # type: ignore[arg-type]
            "    },",
        ]
    lines.append("}")
    chunks = [source[i : i + 80] for i in range(0, len(source), 80)] or [""]
    lines += ["SOURCE: str = (", *[f"    {json.dumps(c)}" for c in chunks], ")", ""]
    path.write_text("\n".join(lines), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    """Command line: collect, fit, print, and with ``--write`` store the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help="fitting set seed")
    ap.add_argument("--scenes", type=int, default=9, help="deployments per design")
    ap.add_argument("--views", type=int, default=10, help="views per deployment")
    ap.add_argument("--write", action="store_true", help="write calibration_table.py")
    ap.add_argument("--save-rows", default=None, help="also save the rows (x, y, group) as .npz")
    ap.add_argument("--plain-only", action="store_true", help="leave out the shape-coded designs")
    args = ap.parse_args(argv)
    names = list(GRAFTS)
    coded = not args.plain_only and shape_evidence_available()
    if coded:
        names += [f"{g}_coded" for g in GRAFTS]
    designs = [load_design(resolve_design(n)) for n in names]
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    # The features do not depend on the model, so the shipped one may be in place.
    rows = collect(designs, carm, args.seed, args.scenes, args.views, log=sys.stderr)
    x, y, group, shape = rows.arrays()
    if args.save_rows:
        np.savez(args.save_rows, x=x, y=y, group=group, shape=shape, features=np.array(FEATURES))
    results: dict[str, dict[str, object]] = {}
    notes = []
    for kind, sel in (("plain", ~shape), ("shape", shape)):
        if not sel.any() or y[sel].min() == y[sel].max():
            continue
        results[kind] = r = fit(x[sel], y[sel], group[sel])
        print(f"[{kind}] {int(sel.sum())} segments, ok threshold {r['tau']:.4f}")
        for k in ("fit half", "threshold half"):
            print(f"  {k}: {r[k]}")
        for name, w in zip(FEATURES, np.asarray(r["weights"]), strict=True):
            print(f"    {name:18s} {w:+.3f}")
        notes.append(f"{kind}: {int(sel.sum())} segments, threshold half {r['threshold half']}")
    source = (
        f"calibration_fit --seed {args.seed} --scenes {args.scenes} --views {args.views}"
        f"{' --plain-only' if args.plain_only else ''}; designs {','.join(names)}; "
        + "; ".join(notes)
    )
    if args.write:
        write_table(results, source)
        print(f"wrote {TABLE_PATH}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
