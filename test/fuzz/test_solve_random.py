"""Fuzz the per-frame API: random marker sets through ``Instantiator.solve`` (issue #19).

10,000 seeded marker sets (:mod:`solve_cases`: 0-300 uniform centres, clusters,
lines, duplicates, grids, points far outside the image, NaN / inf, projected grafts with
noise and false positives; with or without ``known`` labels and scores) go through the
shipped designs. Only documented errors (:class:`StentInstantiationError` subclasses)
may escape, and every ``ok`` / ``ambiguous`` segment must be physically possible,
judged from its published pose and the C-arm alone (:func:`solve_cases.implausible_segments`,
not :mod:`stent_instantiation.pose.plausibility`).

To stay within about a minute, the fast test uses a lighter classifier search (one seed
per end, no exhaustive pass) and a coarse reference mesh: what is checked is the
boundary of ``solve`` and the plausibility of its output, which do not depend on how
hard the classifier searches. ``test_solve_random_default_config`` (slow) runs the
shipped configuration on larger clusters and lines.
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import pytest
from solve_cases import KINDS, implausible_segments, random_case

from stent_instantiation.classify import ClassifierConfig
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.geometry.mesh import build_mesh
from stent_instantiation.io.markers_json import read_markers_file
from stent_instantiation.io.resources import config_dir, resolve_design
from stent_instantiation.pipeline import Instantiator, InstantiatorConfig
from stent_instantiation.shape.builder import ShapeError

DESIGNS = ("iliac", "fenestrated", "thoracic", "paper_fig3c")
CARMS = ("flat_panel_512.yaml", "flat_panel_1024.yaml")
REPRO = Path(__file__).resolve().parents[1] / "data" / "fuzz" / "solve"
#: The fast test's classifier: the shipped one with the smallest search.
LIGHT = ClassifierConfig(
    seeds_per_end=1, beam_width=1, seed_fits=8, seed_window=6, enum_passes=0, refine_passes=0
)


def _solvers(config: InstantiatorConfig | None, coarse: bool) -> dict:
    solvers = {}
    for c, carm_file in enumerate(CARMS):
        carm = load_carm(config_dir() / "carm" / carm_file)
        for name in DESIGNS:
            design = load_design(resolve_design(name))
            mesh = build_mesh(design, 10.0, 30.0, 3) if coarse else None
            solvers[(c, name)] = Instantiator(design, carm, config, reference_mesh=mesh)
    return solvers


def _fuzz(n_cases: int, seed: int, config: InstantiatorConfig | None, most: int) -> dict:
    """Run ``n_cases`` random sets; returns outcome counts; fails on any broken promise."""
    solvers = _solvers(config, coarse=config is not None)
    rng = np.random.default_rng(seed)
    keys = list(solvers)
    outcomes: collections.Counter = collections.Counter()
    problems = []
    for k in range(n_cases):
        kind = KINDS[k % len(KINDS)]
        solver = solvers[keys[int(rng.integers(len(keys)))]]
        view = solver.carm.with_angles(float(rng.uniform(-90, 90)), float(rng.uniform(-30, 30)))
        solver.carm = view
        case = random_case(rng, kind, solver.design, view, most)
        try:
            result = solver.solve(case.uv, known=case.known, scores=case.scores)
        except StentInstantiationError as exc:
            outcomes[type(exc).__name__] += 1
            continue
        except Exception as exc:  # the promise broken: report the case
            problems.append(f"case {k} ({kind}, {solver.design.name}): {type(exc).__name__}: {exc}")
            continue
        outcomes["solved"] += 1
        for s in result.segments:
            outcomes[f"segments {s.status.value}"] += 1
        problems += [
            f"case {k} ({kind}): {p}" for p in implausible_segments(result, solver.design, view)
        ]
    assert not problems, "\n".join(problems[:20])
    return outcomes


def test_solve_random_marker_sets() -> None:
    config = InstantiatorConfig(classifier=LIGHT)
    outcomes = _fuzz(10_000, 0, config, most=16)
    assert (
        sum(outcomes.values()) - sum(v for k, v in outcomes.items() if k.startswith("segments"))
        == 10_000
    )
    # Every kind of outcome happens: the test exercises solved frames, not only errors.
    assert outcomes["solved"] > 100 and outcomes["segments ok"] > 0
    assert outcomes["NoiseFrameError"] > 500 and outcomes["ClassificationError"] > 500
    assert outcomes["ShapeError"] > 1000


@pytest.mark.slow
def test_solve_random_default_config() -> None:
    outcomes = _fuzz(3_000, 1, None, most=40)
    assert outcomes["solved"] > 30


@pytest.mark.parametrize(
    ("name", "markers", "carm_file"),
    [
        ("iliac", "iliac_cluster_ok_at_7m.json", None),
        ("fenestrated", "solve_singular_markers.json", "carm_1150_780.yaml"),
        ("fenestrated", "fenestrated_singular_uniform.json", None),
    ],
)
def test_repro_inputs_end_cleanly(carm, name, markers, carm_file) -> None:
    """The three marker sets of issue #19 (segments ``ok`` at 7.5 m; LinAlgError twice).

    Each now ends in the documented error of a frame without a plausible graft: no
    segment with a plausible pose, or no two adjacent ones.
    """
    design = load_design(resolve_design(name))
    view = load_carm(REPRO / carm_file) if carm_file else carm
    uv, known = read_markers_file(REPRO / markers, design)
    with pytest.raises(
        ShapeError, match=r"no stent segment has a usable pose|no two adjacent stent segments"
    ) as err:
        Instantiator(design, view).solve(uv, known=known if (known >= 0).any() else None)
    message = str(err.value)
    assert "\n" not in message
    assert (
        "implausible pose" in message
        or "no two adjacent" in message
        or "almost surely wrong (wide drift model)" in message
    )
