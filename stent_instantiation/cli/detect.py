"""``stent-instantiation detect``: the stent markers in one image.

Prints the marker centres as text, or with ``--json`` the ``{"markers": [{"u", "v",
"score", "area", ...}]}`` document of DESIGN.md ("Contracts") on stdout.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from stent_instantiation.cli.arguments import add_carm
from stent_instantiation.detect import POLARITIES


def add_detect_command(sub: Any) -> None:
    """Add ``detect`` to the sub-parsers ``sub``."""
    p = sub.add_parser("detect", help="detect the stent markers in one image")
    p.add_argument("image", type=Path, help="8/16-bit single-channel PNG/TIFF")
    add_carm(p)
    p.add_argument(
        "--detector",
        choices=["onnx", "classical"],
        default="onnx",
        help="the shipped Focal U-Net (default) or the classical top-hat detector",
    )
    p.add_argument("--model", type=Path, default=None, help="another ONNX model file")
    p.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    p.add_argument(
        "--polarity",
        choices=list(POLARITIES),
        default="bright",
        help="bright: more attenuation is brighter (log image, as the simulator writes it; "
        "default); dark: markers dark on grey (a fluoroscopy display); transmission: linear "
        "in the transmitted intensity (raw detector counts), converted by -log",
    )
    p.add_argument("--json", action="store_true", help='print {"markers": [...]} (DESIGN.md)')
    p.set_defaults(func=_cmd_detect)


def _cmd_detect(args: argparse.Namespace) -> int:
    from stent_instantiation.detect import detect_file
    from stent_instantiation.geometry.carm import load_carm

    det = detect_file(
        args.image, load_carm(args.carm), args.detector, args.model, args.threads, args.polarity
    )
    if args.json:
        print(json.dumps(det.to_json()))
    else:
        print(f"{len(det)} markers ({det.detector}, {det.timings_ms.get('total', 0.0):.1f} ms)")
        for (u, v), score, area in zip(det.uv, det.score, det.area, strict=True):
            print(f"  u={u:8.2f}  v={v:8.2f}  score={score:.3f}  area={int(area)} px")
    return 0
