"""The command line of the bank build: ``python -m stent_instantiation.sim.ct_bank``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from stent_instantiation.sim.background import DEFAULT_BANK_PATH
from stent_instantiation.sim.ct_bank.build import build_bank
from stent_instantiation.sim.ct_bank.figures import save_figures


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m stent_instantiation.sim.ct_bank --out PATH [...]``."""
    parser = argparse.ArgumentParser(
        prog="python -m stent_instantiation.sim.ct_bank",
        description="Build the patient-background bank (DRRs of the diffdrr example CT).",
    )
    parser.add_argument("--out", default=str(DEFAULT_BANK_PATH), help="output .npz")
    parser.add_argument(
        "--carm", default="config/carm/flat_panel_512.yaml", help="C-arm file to render"
    )
    parser.add_argument("--size", type=int, default=256, help="bank image width, px")
    parser.add_argument("--cache", default=None, help="download cache (default ~/.cache/...)")
    parser.add_argument("--step-mm", type=float, default=1.0, help="ray-marching step, mm")
    parser.add_argument("--threads", type=int, default=None, help="worker threads")
    parser.add_argument("--no-extra-views", action="store_true", help="only the paper's 13")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    parser.add_argument(
        "--figures",
        metavar="DIR",
        default=None,
        help="only write the documentation figures of the bank at --out into DIR",
    )
    args = parser.parse_args(argv)
    if args.size < 8:
        parser.error("--size must be >= 8")
    if args.figures is not None:
        for path in save_figures(args.figures, args.out, args.carm):
            print(path)
        return 0
    command = ".venv/bin/python -m stent_instantiation.sim.ct_bank " + " ".join(
        sys.argv[1:] if argv is None else list(argv)
    )
    build_bank(
        args.out,
        args.carm,
        args.size,
        cache_dir=args.cache,
        step_mm=args.step_mm,
        extra_views=not args.no_extra_views,
        threads=args.threads,
        progress=not args.quiet,
        command=command,
    )
    return 0
