"""The ``stent-instantiation`` command: one module per command group.

Owns the command line: the parser and entry point (``main``), the options several
commands share (``arguments``), and one module per command group (``design``,
``simulate``, ``solve``, ``detect``, ``evaluate``, ``demo``, and the ROS 2 subcommands in
``ros``). A command module turns options into one call of the core and its output into
messages and an exit status; the work itself is in the core packages.

May import: every core package; the ROS subcommands import ``nodes`` lazily, only when
they run (``cli.ros``). Nothing in the core imports it, except ``record-sim``
(``nodes.tools.bag_record``), which shares the scene options.

The public names are loaded on first use, so ``python -m stent_instantiation.cli.main``
does not import its own module twice. The entry point is ``cli.main.main``
(``stent_instantiation.cli.main`` is the module).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from stent_instantiation.lazy_exports import lazy_exports

#: Public name -> the module that defines it (imported lazily, PEP 562).
_PUBLIC = {
    "build_parser": "stent_instantiation.cli.main",
    "EXIT_BAD_INPUT": "stent_instantiation.cli.arguments",
    "add_carm": "stent_instantiation.cli.arguments",
    "add_design_and_carm": "stent_instantiation.cli.arguments",
    "add_scene_arguments": "stent_instantiation.cli.arguments",
    "solve_files": "stent_instantiation.cli.solve",
}

__all__ = [
    "EXIT_BAD_INPUT",
    "add_carm",
    "add_design_and_carm",
    "add_scene_arguments",
    "build_parser",
    "solve_files",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from stent_instantiation.cli.arguments import (
        EXIT_BAD_INPUT,
        add_carm,
        add_design_and_carm,
        add_scene_arguments,
    )
    from stent_instantiation.cli.main import build_parser
    from stent_instantiation.cli.solve import solve_files

__getattr__, __dir__ = lazy_exports(__name__, _PUBLIC)
