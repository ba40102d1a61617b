"""Evaluation of the marker detectors on a held-out simulated test set (the paper's protocol).

The test set follows the paper's §III-A: every deployment is seen from 13 views, primary
angle -90° .. +90° in 15° steps (:func:`stent_instantiation.geometry.carm.paper_views`). Here:
the three shipped experimental grafts (iliac, fenestrated, thoracic) x ``n_scenes``
deployments x 13 views (the paper's deformations with the isotropic 0.5-1.5 mm marker
drift, ``"harsh_drift"``: the set keeps the frames of its published figures, drawn before
the drift was calibrated; the shape-coded set, made after, uses the calibrated ``"paper"``
preset; :func:`heldout_deployment`), commercial distractor markers on the fenestrated graft
(as on the paper's S2), the real-anatomy background, a low-dose frame (400 quanta per
pixel behind the patient); plus ``n_motion`` frames with table motion blur (as the
paper's three motion images). Its random streams are seeded with
``[EVAL_SEED_TAG, seed]``, disjoint from the training streams
(:mod:`stent_instantiation.train.data` uses other tags).

Measures, per frame then aggregated (:mod:`stent_instantiation.evaluation.detection_metrics`):
IoU (the paper's measure), recall / precision within 1 mm, centre error, false positives
per frame and latency.

Command: ``.venv/bin/python -m stent_instantiation.evaluation.detection --out runs/eval --seed 0``
(all three detectors, one JSON + Markdown each and a combined ``summary.md``). With
``--carm`` the same protocol is rendered through another C-arm (e.g. the shipped
``flat_panel_1024``, the same detector read out at 1024 x 1024), at the same dose and
motion blur per mm (at the isocentre) unless ``--quanta`` says otherwise;
``--no-resample`` runs the detectors at the frame's own pixel size instead of resampling
it to theirs (:class:`~stent_instantiation.detect.MarkerDetector`).

**Shape-coded designs** (``--coded``: the ``*_coded`` variants of the three grafts, or
``--designs NAME ...``): the same protocol on those designs; the detector ``shapes`` (the
shipped shape-coded detector: the plain network and the shape classifier,
:mod:`~stent_instantiation.detect.shape_classifier`; ``--shape-classifier`` another one)
and ``shapes_unet`` (the earlier shapes network with its own shape head,
:data:`~stent_instantiation.detect.SHAPES_MODEL_PATH`) add the shape measures of
:mod:`~stent_instantiation.evaluation.detection_metrics` (the ``K x K`` shape confusion,
shape accuracy, recall / centre error / local IoU per shape). The
numbers in ``docs/detection.md`` come from::

    .venv/bin/python -m stent_instantiation.evaluation.detection --coded \
        --detectors shapes shapes_unet onnx --out runs/eval_coded --seed 0
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stent_instantiation.detect import (
    DEFAULT_MODEL_PATH,
    SHAPES_MODEL_PATH,
    ClassicalDetector,
    MarkerDetector,
    mm_per_px_at_isocenter,
)
from stent_instantiation.evaluation.detection_metrics import frame_metrics, summarize
from stent_instantiation.geometry.carm import CArm, load_carm, paper_views
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.progress import progress
from stent_instantiation.sim.background import BackgroundBank, load_bank
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import MARKER_FORMS, Frame, RenderOptions, Simulator
from stent_instantiation.stopwatch import elapsed_ms

#: First entry of the test set's seed sequence (training uses other tags).
EVAL_SEED_TAG = 60_613
#: The weighted-loss (Weighted U-Net) baseline shipped beside the focal model.
WEIGHTED_MODEL_PATH = DEFAULT_MODEL_PATH.with_name("marker_unet_weighted.onnx")
#: Detector kinds :func:`evaluate_detector` knows (``shapes``: the plain network and the
#: shape classifier; ``shapes_unet``: the earlier shapes network).
DETECTOR_KINDS = ("onnx", "unverified", "weighted", "classical", "shapes", "shapes_unet")
#: The detectors evaluated by default (plain designs).
DEFAULT_DETECTORS = ("onnx", "weighted", "classical")
#: The grafts of the test set and whether they carry distractors.
TEST_GRAFTS = (("iliac", False), ("fenestrated", True), ("thoracic", False))
#: The shape-coded test set: the same grafts with shape-coded markers (``--coded``).
CODED_TEST_GRAFTS = (("iliac_coded", False), ("fenestrated_coded", True), ("thoracic_coded", False))


@dataclass(frozen=True)
class HeldOutFrame:
    """One frame of the held-out set with what it is.

    Attributes:
        frame: the simulated frame and its ground truth.
        design: graft name.
        distractors: whether the scene has distractor markers.
        motion_px: motion blur length (px), 0 for none.
        quanta: quanta per pixel behind the patient it was rendered with.
        shape_ids: the design's shape class of each marker type when it is shape-coded
            (``Design.marker_shape_ids``), else ``()``.
        deployment: the deployment preset.
        background: the background kind (``"bank"``; ``"radiograph"`` for the
            held-out real-anatomy set).
        marker_form: how the markers were drawn (``RenderOptions.marker_form``).
    """

    frame: Frame
    design: str
    distractors: bool
    motion_px: float
    quanta: float = 400.0
    shape_ids: tuple[int, ...] = ()
    deployment: str = "harsh_drift"
    background: str = "bank"
    marker_form: str = "design"


def heldout_deployment(grafts: Sequence[tuple[str, bool]]) -> str:
    """The deployment preset of a held-out set (module docstring).

    ``"harsh_drift"`` for the plain test set :data:`TEST_GRAFTS` (the frames of the
    published figures), ``"paper"`` (calibrated drift) for any other set.
    """
    return "harsh_drift" if tuple(grafts) == TEST_GRAFTS else "paper"


def heldout_frames(
    seed: int = 0,
    n_scenes: int = 2,
    n_motion: int = 3,
    carm: CArm | None = None,
    bank: BackgroundBank | None = None,
    quanta: float = 400.0,
    motion_px: float = 5.0,
    grafts: Sequence[tuple[str, bool]] = TEST_GRAFTS,
    deployment: str | None = None,
    background: str = "bank",
    marker_form: str = "design",
    marker_diameter_mm: float = 1.0,
) -> Iterator[HeldOutFrame]:
    """The held-out test set (module docstring): ``3 * n_scenes * 13 + n_motion`` frames.

    ``grafts``: ``(design name, distractors)`` pairs (default :data:`TEST_GRAFTS`;
    :data:`CODED_TEST_GRAFTS` for the shape-coded set); ``deployment``: the deployment
    preset (None: :func:`heldout_deployment`). ``background``: ``"bank"`` (the CT bank)
    or ``"radiograph"`` (the real radiographs of
    :mod:`~stent_instantiation.sim.radiograph_bank`, never trained on: the held-out
    real-anatomy set); ``marker_form``, ``marker_diameter_mm``: how the stent markers are
    drawn (``"design"``, ``"sphere"``, ``"cylinder"``: :class:`RenderOptions`).
    """
    deployment = deployment or heldout_deployment(grafts)
    carm = carm or load_carm(resolve_carm(DEFAULT_CARM))
    bank = bank or load_bank()
    views = paper_views(carm)
    rng = np.random.default_rng([EVAL_SEED_TAG, int(seed)])
    sims = {}
    shape_ids = {}
    form = {"marker_form": marker_form, "marker_diameter_mm": marker_diameter_mm}
    kinds = (background, marker_form)
    for name, distractors in grafts:
        design = load_design(resolve_design(name))
        shape_ids[name] = design.marker_shape_ids if design.shape_coded else ()
        sims[name] = Simulator(
            design,
            carm,
            SceneOptions(deployment, distractors=distractors),
            RenderOptions(quanta_behind_patient=quanta, background=background, **form),
            bank=bank,
        )
        for _, frame in sims[name].frames(rng, n_scenes, views):
            yield HeldOutFrame(
                frame, name, distractors, 0.0, quanta, shape_ids[name], deployment, *kinds
            )
    for k in range(n_motion):
        name, distractors = grafts[k % len(grafts)]
        base = sims[name]
        sim = Simulator(
            base.design,
            carm,
            base.scene_options,
            RenderOptions(
                quanta_behind_patient=quanta, background=background, motion_px=motion_px, **form
            ),
            bank=bank,
        )
        scene = sim.scene(rng)
        view = views[int(rng.integers(len(views)))]
        yield HeldOutFrame(
            sim.render(scene, view, rng, scene_index=k),
            name,
            distractors,
            motion_px,
            quanta,
            shape_ids[name],
            deployment,
            *kinds,
        )


def make_detector(
    kind: str,
    model_path: str | Path | None = None,
    intra_op_threads: int = 2,
    resample: bool = True,
    shape_classifier: str | Path | None = None,
) -> MarkerDetector | ClassicalDetector:
    """The detector of ``kind``.

    Args:
        kind: ``"onnx"`` (the focal model with its second-stage candidate check),
            ``"unverified"`` (the same network without the check), ``"weighted"`` (the
            weighted baseline model), ``"shapes"`` (the shipped shape-coded detector:
            the plain network and the shape classifier, ``MarkerDetector.load(shapes=True)``;
            with ``model_path``, that network and the shipped classifier),
            ``"shapes_unet"`` (the shapes network with its own shape head) or
            ``"classical"``.
        model_path: another model file (the networks only).
        intra_op_threads: onnxruntime threads.
        resample: :class:`~stent_instantiation.detect.MarkerDetector`'s.
        shape_classifier: another shape classifier file for ``"shapes"``.

    Raises:
        ValueError: unknown ``kind``.
    """
    if kind == "classical":
        return ClassicalDetector(resample=resample)
    if kind not in DETECTOR_KINDS:
        raise ValueError(f"detector must be one of {DETECTOR_KINDS}, got {kind!r}")
    if kind == "shapes":
        return MarkerDetector.load(
            model_path,
            intra_op_threads=intra_op_threads,
            fallback=False,
            resample=resample,
            shapes=True,
            shape_classifier=shape_classifier or ("default" if model_path is not None else None),
        )
    default = {
        "onnx": DEFAULT_MODEL_PATH,
        "unverified": DEFAULT_MODEL_PATH,
        "weighted": WEIGHTED_MODEL_PATH,
    }
    path = model_path or default.get(kind, SHAPES_MODEL_PATH)
    return MarkerDetector.load(
        path,
        intra_op_threads=intra_op_threads,
        fallback=False,
        resample=resample,
        candidates=None if kind == "unverified" else "default",
    )


def evaluate_detector(
    kind: str,
    out_dir: str | Path | None,
    seed: int = 0,
    model_path: str | Path | None = None,
    n_scenes: int = 2,
    n_motion: int = 3,
    intra_op_threads: int = 2,
    frames: Sequence[HeldOutFrame] | None = None,
    log: Any = sys.stderr,
    resample: bool = True,
    shape_classifier: str | Path | None = None,
) -> dict:
    """Evaluate one detector on the held-out set; write ``DIR/detection_KIND.{json,md}``.

    Args:
        kind: ``"onnx"`` (the shipped focal model), ``"weighted"`` (the shipped weighted
            baseline) or ``"classical"``.
        out_dir: where to write (None: write nothing).
        seed: test-set seed (streams ``[EVAL_SEED_TAG, seed]``).
        model_path: another ONNX model for ``"onnx"`` / ``"weighted"``.
        n_scenes: deployments per graft (13 views each).
        n_motion: extra motion-blurred frames.
        intra_op_threads: onnxruntime threads.
        frames: a pre-generated test set (to evaluate several detectors on the same one).
        log: the progress bar's stream (None: quiet; no bar off a terminal).
        resample: run the networks at their own pixel size (:func:`make_detector`).
        shape_classifier: another shape classifier file for ``"shapes"``.

    Returns:
        ``{"detector", "model", "seed", "protocol", "mm_per_px", "overall", "by_graft",
        "motion", "frames": [...]}``.
    """
    detector = make_detector(kind, model_path, intra_op_threads, resample, shape_classifier)
    if frames is None:
        frames = list(heldout_frames(seed, n_scenes, n_motion))
    carm = frames[0].frame.carm
    mm_px = mm_per_px_at_isocenter(carm)
    # Warm-up (first onnxruntime run allocates), not timed in the results.
    detector.detect(frames[0].frame.image, frames[0].frame.carm)
    rows = []
    for tf in progress(frames, desc=f"evaluate {kind}", file=log, unit="frame"):
        det = detector.detect(tf.frame.image, tf.frame.carm)
        row = frame_metrics(det, tf.frame, mm_px, marker_shape_ids=tf.shape_ids or None)
        row.update(
            design=tf.design,
            distractors=tf.distractors,
            motion_px=tf.motion_px,
            primary_angle_deg=tf.frame.carm.primary_angle_deg,
            scene=tf.frame.scene_index,
        )
        rows.append(row)
    result = _detection_document(kind, detector, seed, n_scenes, frames, rows, mm_px)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / f"detection_{kind}.json").write_text(json.dumps(result, indent=1) + "\n", "utf-8")
        (out / f"detection_{kind}.md").write_text(report_markdown([result]), "utf-8")
    return result


def _detection_document(
    kind: str,
    detector: MarkerDetector | ClassicalDetector,
    seed: int,
    n_scenes: int,
    frames: Sequence[HeldOutFrame],
    rows: list[dict],
    mm_px: float,
) -> dict:
    """:func:`evaluate_detector`'s result from its per-frame ``rows``."""
    carm = frames[0].frame.carm
    still = [r for r in rows if r["motion_px"] == 0]
    grafts = list(dict.fromkeys((f.design, f.distractors) for f in frames if f.motion_px == 0))
    return {
        "detector": kind,
        "model": str(getattr(detector, "model_path", None) or ""),
        "candidate_check": bool(getattr(detector, "candidates", None) is not None),
        "threshold": getattr(detector, "threshold", None),
        "seed": seed,
        "protocol": {
            "grafts": [g for g, _ in grafts],
            "distractors_on": [g for g, d in grafts if d],
            "scenes_per_graft": n_scenes,
            "views_deg": [float(v) for v in sorted({r["primary_angle_deg"] for r in still})],
            "motion_frames": sum(1 for r in rows if r["motion_px"] > 0),
            "motion_px": max((float(r["motion_px"]) for r in rows), default=0.0),
            "quanta_behind_patient": float(frames[0].quanta),
            "carm": carm.name,
            "image_size_px": [int(v) for v in carm.image_size_px],
            "resample": bool(getattr(detector, "resample", False)),
            "background": frames[0].background,
            "marker_form": frames[0].marker_form,
            "deployment": frames[0].deployment,
        },
        "mm_per_px": mm_px,
        "overall": summarize(rows, mm_px),
        "still": summarize(still, mm_px),
        "by_graft": {
            g: summarize([r for r in still if r["design"] == g], mm_px) for g, _ in grafts
        },
        "motion": summarize([r for r in rows if r["motion_px"] > 0], mm_px),
        "frames": rows,
    }


def report_markdown(results: Sequence[dict], command: str | None = None) -> str:
    """A Markdown report of one or more :func:`evaluate_detector` results."""
    lines = ["# Marker detection on the held-out simulated set", ""]
    if results:
        p = results[0]["protocol"]
        lines += [
            f"Seed {results[0]['seed']}, C-arm {p.get('carm', '?')} "
            f"({' x '.join(str(v) for v in p.get('image_size_px', []))} px): "
            f"grafts {', '.join(p['grafts'])} x "
            f"{p['scenes_per_graft']} '{p['deployment']}' deployments x "
            f"{len(p['views_deg'])} views ({p['views_deg'][0]:g}..{p['views_deg'][-1]:g} deg), "
            f"distractors on {', '.join(p['distractors_on'])}, {p['quanta_behind_patient']:g} "
            f"quanta/px, {p['background']} background, markers "
            f"{p.get('marker_form', 'design')}, + {p['motion_frames']} motion frames "
            f"({p.get('motion_px', 5.0):g} px); 1 mm = {1 / results[0]['mm_per_px']:.3f} px "
            f"at the isocentre; "
            f"{'resampled to' if p.get('resample', True) else 'not resampled to'} the "
            "detector's pixel size where it differs.",
            "",
        ]
    if command:
        lines += [f"Command: `{command}`", ""]
    lines += [
        "| detector | frames | IoU mean | IoU median | recall ≤1 mm | precision ≤1 mm | "
        "FP / frame (on distractors) | centre err. median px (mm) | centre err. p95 mm | "
        "latency p50 ms |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        s = r["overall"]
        lines.append(
            f"| {r['detector']} | {s['frames']} | {s['iou_mean']:.3f} | {s['iou_median']:.3f} | "
            f"{100 * s['recall_1mm']:.2f} % ({s['missed']} missed of {s['markers']}) | "
            f"{100 * s['precision_1mm']:.2f} % | {s['false_positives_per_frame']:.2f} "
            f"({s.get('false_positives_per_frame_on_distractors', math.nan):.2f}) | "
            f"{s['center_error_px_median']:.3f} ({s['center_error_mm_median']:.3f}) | "
            f"{s['center_error_mm_p95']:.3f} | {s['latency_ms_median']:.1f} |"
        )
    lines += [
        "",
        "Per graft (still frames) and the motion frames, mean IoU / recall / FP per frame:",
        "",
    ]
    groups = (list(results[0]["protocol"]["grafts"]) if results else []) + ["motion"]
    lines += ["| detector | " + " | ".join(groups) + " |", "|---" * (len(groups) + 1) + "|"]
    for r in results:
        cells = []
        for g in groups:
            s = r["motion"] if g == "motion" else r["by_graft"][g]
            cells.append(
                f"{s['iou_mean']:.3f} / {100 * s['recall_1mm']:.1f} % / "
                f"{s['false_positives_per_frame']:.2f}"
                if s
                else "-"
            )
        lines.append(f"| {r['detector']} | " + " | ".join(cells) + " |")
    lines += _shape_markdown(results)
    extra = [r for r in results if "iou_at_0.5_mean" in r["overall"]]
    if extra:
        lines += ["", "Network mask at the model's threshold vs at p > 0.5 (mean IoU):", ""]
        for r in extra:
            lines.append(
                f"- {r['detector']}: threshold {r['threshold']:.3g}: "
                f"{r['overall']['iou_mean']:.3f}; p > 0.5: {r['overall']['iou_at_0.5_mean']:.3f}"
            )
    return "\n".join(lines) + "\n"


def _shape_markdown(results: Sequence[dict]) -> list[str]:
    """The shape section of the report: per shape, and the confusion (shapes detectors)."""
    from stent_instantiation.geometry.marker_shapes import MARKER_SHAPES

    lines: list[str] = []
    for r in results:
        s = r["overall"]
        if "shape_confusion" not in s:
            continue
        lines += [
            "",
            f"Shapes ({r['detector']}): shape accuracy {100 * s['shape_accuracy']:.2f} % of the "
            f"matched markers; mean probability of the true shape {s['shape_prob_true_mean']:.3f}, "
            f"of the top shape {s['shape_prob_top_mean']:.3f} (false positives: "
            f"{s['fp_shape_prob_top_mean']:.3f}). Per true shape:",
            "",
            "| shape | markers | recall ≤1 mm | centre err. median px (mm) | local IoU | "
            "shape accuracy | read precision |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, b in s["by_shape"].items():
            lines.append(
                f"| {name} | {b['markers']} | {100 * b['recall_1mm']:.2f} % | "
                f"{b['center_error_px_median']:.3f} ({b['center_error_mm_median']:.3f}) | "
                f"{b['iou_mean']:.3f} | {100 * b['shape_accuracy']:.2f} % | "
                f"{100 * b['read_precision']:.2f} % |"
            )
        names = list(MARKER_SHAPES)
        lines += [
            "",
            "Shape confusion (matched markers; rows: true shape, columns: read shape):",
            "",
            "| true \\ read | " + " | ".join(names) + " |",
            "|---" * (len(names) + 1) + "|",
        ]
        for name, row in zip(names, s["shape_confusion"], strict=True):
            lines.append(f"| {name} | " + " | ".join(str(v) for v in row) + " |")
    return lines


def _parser() -> argparse.ArgumentParser:
    """The options of ``python -m stent_instantiation.evaluation.detection``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--detectors",
        nargs="+",
        default=None,
        choices=DETECTOR_KINDS,
        help=f"default: {' '.join(DEFAULT_DETECTORS)} (with --coded / --designs: shapes onnx)",
    )
    parser.add_argument(
        "--coded",
        action="store_true",
        help="the shape-coded grafts (" + ", ".join(g for g, _ in CODED_TEST_GRAFTS) + ")",
    )
    parser.add_argument(
        "--designs",
        nargs="+",
        default=None,
        help="the test set's designs (names or files; distractors on those with holes)",
    )
    parser.add_argument(
        "--real",
        action="store_true",
        help="the held-out real-anatomy set: real radiographs behind the graft "
        "(sim.radiograph_bank; never trained on)",
    )
    parser.add_argument(
        "--marker-form",
        default="design",
        choices=MARKER_FORMS,
        help="draw the stent markers as the design says, or as spheres / cylinders",
    )
    parser.add_argument(
        "--marker-diameter-mm",
        type=float,
        default=1.0,
        help="sphere / cylinder diameter (mm) with --marker-form",
    )
    parser.add_argument("--scenes", type=int, default=2, help="deployments per graft")
    parser.add_argument("--motion", type=int, default=3, help="motion-blurred frames")
    parser.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    parser.add_argument("--carm", default=DEFAULT_CARM, help="C-arm file or name")
    parser.add_argument(
        "--model", default=None, help="another ONNX model for the onnx detector (default: shipped)"
    )
    parser.add_argument(
        "--shapes-model",
        default=None,
        help="another ONNX shapes network (with its own shape head) for the shapes_unet "
        "detector (default: shipped)",
    )
    parser.add_argument(
        "--shape-classifier",
        default=None,
        help="another shape classifier (ONNX) for the shapes detector (default: shipped)",
    )
    parser.add_argument(
        "--quanta",
        type=float,
        default=None,
        help="quanta per pixel behind the patient (default: 400 on the shipped C-arm's "
        "pixels, the same dose per mm² on others)",
    )
    parser.add_argument(
        "--no-resample",
        action="store_true",
        help="run the detectors at the frame's pixel size, not their own",
    )
    parser.add_argument(
        "--quiet", action="store_true", help="no progress bars and no test-set line on stderr"
    )
    return parser


def _dose_and_blur(carm: CArm, quanta: float | None) -> tuple[float, float]:
    """``(quanta per pixel, motion blur px)`` of the protocol on ``carm``.

    The protocol's dose (400 quanta per pixel) and motion blur (5 px) are given on the
    shipped C-arm's pixels; another C-arm gets the same per mm² and per mm (at the
    isocentre). ``quanta`` (not None) overrides the dose.
    """
    ref = load_carm(resolve_carm(DEFAULT_CARM))
    if quanta is None:
        quanta = 400.0 * float(np.prod(carm.pixel_spacing_mm) / np.prod(ref.pixel_spacing_mm))
    motion_px = 5.0 * mm_per_px_at_isocenter(ref) / mm_per_px_at_isocenter(carm)
    return quanta, motion_px


def _test_grafts(parser: argparse.ArgumentParser, args: argparse.Namespace) -> tuple:
    """The ``(design, distractors)`` pairs of ``--coded`` / ``--designs`` (default: plain)."""
    if args.coded and args.designs:
        parser.error("give --coded or --designs, not both")
    if args.coded:
        return CODED_TEST_GRAFTS
    if not args.designs:
        return TEST_GRAFTS
    out = []
    for name in args.designs:
        try:
            design = load_design(resolve_design(name))
        except (OSError, ValueError) as exc:
            parser.error(f"--designs {name!r}: {exc}")
        out.append((name, bool(design.holes)))
    return tuple(out)


def main(argv: Sequence[str] | None = None) -> int:
    """Evaluate detectors on the held-out set and write the reports (module docstring)."""
    parser = _parser()
    args = parser.parse_args(argv)
    if not 0.3 <= args.marker_diameter_mm <= 5.0:
        parser.error(f"--marker-diameter-mm must be in [0.3, 5], got {args.marker_diameter_mm}")
    for opt, value in (
        ("--model", args.model),
        ("--shapes-model", args.shapes_model),
        ("--shape-classifier", args.shape_classifier),
    ):
        if value is not None and not Path(value).is_file():
            parser.error(f"{opt} {value!r}: no such file")
    try:
        carm = load_carm(resolve_carm(args.carm))
    except (OSError, ValueError) as exc:
        parser.error(f"--carm {args.carm!r}: {exc}")
    quanta, motion_px = _dose_and_blur(carm, args.quanta)
    if not (math.isfinite(quanta) and quanta > 0):
        parser.error(f"--quanta must be > 0, got {quanta}")
    log = None if args.quiet else sys.stderr
    grafts = _test_grafts(parser, args)
    detectors = args.detectors or (
        ["shapes", "onnx"] if grafts != TEST_GRAFTS else list(DEFAULT_DETECTORS)
    )
    t0 = time.perf_counter()
    frames = list(
        heldout_frames(
            args.seed,
            args.scenes,
            args.motion,
            carm=carm,
            quanta=quanta,
            motion_px=motion_px,
            grafts=grafts,
            background="radiograph" if args.real else "bank",
            marker_form=args.marker_form,
            marker_diameter_mm=args.marker_diameter_mm,
        )
    )
    if log is not None:
        print(f"test set: {len(frames)} frames ({elapsed_ms(t0) / 1e3:.1f} s)", file=log)
    results = [
        evaluate_detector(
            k,
            args.out,
            args.seed,
            {
                "onnx": args.model,
                "unverified": args.model,
                "shapes": args.model,
                "shapes_unet": args.shapes_model,
            }.get(k),
            args.scenes,
            args.motion,
            args.threads,
            frames,
            log=log,
            resample=not args.no_resample,
            shape_classifier=args.shape_classifier,
        )
        for k in detectors
    ]
    command = "python -m stent_instantiation.evaluation.detection " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    text = report_markdown(results, command)
    Path(args.out, "summary.md").write_text(text, "utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
