"""``stent-instantiation evaluate``: the paper's evaluation protocol on the simulator.

Runs :func:`stent_instantiation.evaluation.protocol.run_evaluation` (and, with
``--detector``, first :func:`stent_instantiation.evaluation.detection.evaluate_detector`)
and writes their JSON, Markdown and plots under ``--out`` (docs/evaluation.md).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from stent_instantiation.cli.arguments import carm_arg, int_in, output_folder, seed_arg, shown

#: The most deployments per graft ``--setups`` takes.
MAX_SETUPS = 1_000
#: The most streams per design ``--streams`` takes.
MAX_STREAMS = 1_000
#: The most false detections per frame ``--false-positives`` takes.
MAX_FALSE_POSITIVES = 500


def _designs_arg(value: str) -> tuple[str, ...]:
    """``--designs``: a comma list of design names or files (at least one)."""
    names = tuple(v.strip() for v in value.split(",") if v.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"must name at least one design, got {shown(value)}")
    return names


def _preset_arg(value: str) -> str:
    """``--preset``: the name of an evaluation preset (``evaluation.protocol.PRESETS``)."""
    from stent_instantiation.evaluation.protocol import PRESETS

    if value not in PRESETS:
        raise argparse.ArgumentTypeError(f"must be one of {', '.join(PRESETS)}, got {shown(value)}")
    return value


def add_evaluate_command(sub: Any) -> None:
    """Add ``evaluate`` to the sub-parsers ``sub``."""
    p = sub.add_parser("evaluate", help="the paper's evaluation protocol on the simulator")
    p.add_argument(
        "--preset",
        type=_preset_arg,
        default="paper",
        help="paper, rigid, quick, harsh_drift or mild (default paper)",
    )
    p.add_argument(
        "--designs",
        type=_designs_arg,
        default=None,
        help="comma list of designs instead of the preset's, e.g. "
        "iliac_coded,fenestrated_coded,thoracic_coded (shape-coded markers)",
    )
    p.add_argument(
        "--false-positives",
        type=int_in(0, MAX_FALSE_POSITIVES),
        default=0,
        help="false detections added to every automatic frame (rim, ring-crossing and "
        f"noise blobs; 0..{MAX_FALSE_POSITIVES}, default 0)",
    )
    p.add_argument(
        "--detector",
        choices=["onnx", "weighted", "classical", "shapes"],
        default=None,
        help="evaluate this detector on the held-out set and take the protocol's centres "
        "from it on rendered frames (default: synthetic centres, no detector)",
    )
    p.add_argument("--carm", type=carm_arg, default=None, help="C-arm file or name")
    p.add_argument("--seed", type=seed_arg, default=None, help="override the preset's seed (>= 0)")
    p.add_argument(
        "--setups",
        type=int_in(1, MAX_SETUPS),
        default=None,
        help=f"deployments per graft, 1..{MAX_SETUPS} (default: the preset's)",
    )
    p.add_argument(
        "--no-radial-scale",
        action="store_true",
        help="rigid segment poses at the design radius (for comparison; docs/pose.md)",
    )
    p.add_argument(
        "--streams",
        type=int_in(0, MAX_STREAMS),
        default=0,
        help="instead of the paper's protocol, N simulated streams per design solved "
        "through the stream tracker (evaluation/streams.py, docs/tracking.md; "
        f"1..{MAX_STREAMS}; default 0: the protocol)",
    )
    p.add_argument("--out", type=output_folder, default="out/evaluation", help="output folder")
    p.add_argument(
        "--quiet", action="store_true", help="no progress bars and no summary table on stderr"
    )
    p.set_defaults(func=_cmd_evaluate)


def _cmd_streams(args: argparse.Namespace) -> int:
    """``evaluate --streams N``: the stream protocol (:mod:`.evaluation.streams`)."""
    from stent_instantiation.evaluation import streams

    argv = ["--out", str(args.out), "--streams", str(args.streams)]
    if args.designs:
        argv += ["--designs", *args.designs]
    if args.seed is not None:
        argv += ["--seed", str(args.seed)]
    if args.detector is not None:
        argv += ["--centres", "detector", "--detector", args.detector]
    return streams.main(argv)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from stent_instantiation.evaluation.protocol import run_evaluation

    if args.streams:
        return _cmd_streams(args)
    log = None if args.quiet else sys.stderr
    if args.detector is not None:
        from stent_instantiation.evaluation.detection import evaluate_detector

        # The detector's own metrics on the held-out set (IoU, recall, centre error)...
        evaluate_detector(args.detector, args.out, seed=args.seed or 0, log=log)
        print(f"wrote {args.out}/detection_{args.detector}.md and .json", file=sys.stderr)
    # ... and the instantiation protocol, with the detector's centres when one is given.
    run_evaluation(
        args.preset,
        args.out,
        args.carm,
        seed=args.seed,
        setups=args.setups,
        log=log,
        detector=args.detector,
        radial_scale=not args.no_radial_scale,
        false_positives=args.false_positives,
        designs=args.designs,
    )
    print(f"wrote {args.out}/evaluation.md, evaluation.json and plots", file=sys.stderr)
    return 0
