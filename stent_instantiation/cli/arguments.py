"""Options shared by several ``stent-instantiation`` subcommands.

``--design`` and ``--carm`` take a file or the name of a shipped one
(:mod:`stent_instantiation.io.resources`); the scene options are those of ``simulate`` and
``record-sim`` (:mod:`stent_instantiation.nodes.tools.bag_record`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design

#: Exit status of a command given bad input (the reason is printed on stderr).
EXIT_BAD_INPUT = 2


def design_arg(value: str) -> Path:
    """``argparse`` type of a design option: a YAML file or a shipped design's name."""
    return resolve_design(value)


def add_carm(p: argparse.ArgumentParser) -> None:
    """Add ``--carm`` (a C-arm file or a shipped one's name; default the shipped C-arm)."""
    p.add_argument(
        "--carm", type=resolve_carm, default=resolve_carm(DEFAULT_CARM), help="C-arm file or name"
    )


def add_design_and_carm(p: argparse.ArgumentParser, design_default: str | None = None) -> None:
    """Add ``--design`` (required unless ``design_default``) and ``--carm`` to ``p``."""
    if design_default is None:
        p.add_argument("--design", required=True, type=design_arg, help="design file or name")
    else:
        p.add_argument(
            "--design",
            type=design_arg,
            default=resolve_design(design_default),
            help=f"design file or name (default {design_default})",
        )
    add_carm(p)


def add_scene_arguments(p: argparse.ArgumentParser) -> None:
    """Add the simulated scene's options to ``p`` (``simulate``, ``record-sim``).

    They are ``--preset`` (deployment), ``--distractors``, ``--catheter`` and
    ``--background``.
    """
    p.add_argument(
        "--preset", choices=["rigid", "mild", "paper"], default="paper", help="deployment"
    )
    p.add_argument("--distractors", action="store_true", help="commercial markers at holes")
    p.add_argument("--catheter", action="store_true", help="add a delivery catheter")
    p.add_argument(
        "--background",
        choices=["bank", "procedural", "none"],
        default="bank",
        help="patient background: real-anatomy bank, procedural, or none",
    )
