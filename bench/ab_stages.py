"""Benchmark: every stage of this tree against another revision's, interleaved in one process.

Usage: .venv/bin/python bench/ab_stages.py --baseline REV [--repeats N] [--rounds K] [--seed S]

The machine's speed drifts by up to 2x within minutes, so two runs of a benchmark at
different times do not compare. This script imports the baseline revision's package
next to this one (a ``git worktree`` of ``REV``, its package copied as
``stent_instantiation_base`` with its imports renamed) and times each stage on the same
inputs, alternating baseline and current in ``--rounds`` rounds of ``--repeats`` calls.
It prints the median per side and the ratio current / baseline per stage.

Stages: a 512 x 512 frame rendered by the simulator; ``MarkerDetector.detect`` (shipped
model, 2 threads) and the classical detector on it; ``Instantiator.solve`` with known
labels, with automatic classification from cold and warm-started (fenestrated graft,
13 views); one ``rpnp`` call (n = 5) and ``rpnp_batch`` (B = 256, n = 5); the reference
mesh of the fenestrated design. Inputs are made once with the current tree. The baseline
may use either layout: the flat one (``stent_instantiation.detect`` a module,
``instantiate.py``) or the stage packages.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BASE = "stent_instantiation_base"

#: Where each object lives: (module under the stage packages, module in the flat layout).
LOCATIONS = {
    "load_design": ("geometry.design", "design"),
    "load_carm": ("geometry.carm", "carm"),
    "paper_views": ("geometry.carm", "carm"),
    "project_points": ("geometry.carm", "carm"),
    "resolve_design": ("io.resources", "resources"),
    "resolve_carm": ("io.resources", "resources"),
    "build_mesh": ("geometry.mesh", "mesh"),
    "MarkerDetector": ("detect", "detect"),
    "ClassicalDetector": ("detect", "detect"),
    "Instantiator": ("pipeline", "instantiate"),
    "rpnp": ("pose", "pose"),
    "rpnp_batch": ("pose", "pose"),
    "deploy": ("sim.deployment", "sim.deployment"),
    "DeploymentParams": ("sim.deployment", "sim.deployment"),
    "SceneOptions": ("sim.scene", "sim.scene"),
    "RenderOptions": ("sim.simulator", "sim.simulator"),
    "Simulator": ("sim.simulator", "sim.simulator"),
}


class Side:
    """One package (the current tree or the baseline copy) and its objects by name."""

    def __init__(self, package: str) -> None:
        self.package = package

    def __getattr__(self, name: str) -> object:
        for module in LOCATIONS[name]:
            try:
                mod: ModuleType = importlib.import_module(f"{self.package}.{module}")
            except ImportError:
                continue
            if hasattr(mod, name):
                return getattr(mod, name)
        raise AttributeError(f"{self.package} has no {name}")


def baseline_package(rev: str, folder: Path) -> Path:
    """Copy revision ``rev``'s package into ``folder`` as :data:`BASE`; returns ``folder``."""
    tree = folder / "tree"
    subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree), rev], check=True
    )
    try:
        dst = folder / "site" / BASE
        shutil.copytree(tree / "stent_instantiation", dst)
        shutil.copytree(tree / "config", folder / "site" / "config")
        word = re.compile(r"\bstent_instantiation\b")
        for path in dst.rglob("*.py"):
            path.write_text(word.sub(BASE, path.read_text(encoding="utf-8")), encoding="utf-8")
    finally:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=True
        )
    return folder / "site"


def stage_calls(side: Side, inputs: dict) -> dict[str, Callable[[], object]]:
    """The timed calls of one side, on the shared inputs."""
    carm = side.load_carm(side.resolve_carm("flat_panel_512"))
    design = side.load_design(side.resolve_design("fenestrated"))
    sim = side.Simulator(
        design, carm, side.SceneOptions("paper", distractors=True), side.RenderOptions()
    )
    scene = sim.scene(np.random.default_rng(inputs["seed"]))
    view = carm.with_angles(30.0, 0.0)
    detector = side.MarkerDetector.load(intra_op_threads=2, fallback=False)
    classical = side.ClassicalDetector()
    solver = side.Instantiator(design, carm)
    views = side.paper_views(carm)
    image, uv, labels = inputs["image"], inputs["uv"], inputs["labels"]
    state: dict = {"k": 0}

    def solve(mode: str) -> object:
        k = state["k"] = (state["k"] + 1) % len(uv)
        solver.carm = views[k]
        if mode == "known":
            return solver.solve(uv[k], known=labels)
        if mode == "cold":
            return solver.solve(uv[k])
        prev = state.get("prev") or solver.solve(uv[k])
        state["prev"] = solver.solve(uv[k], previous=prev)
        return state["prev"]

    P5, m5 = inputs["P5"], inputs["m5"]
    return {
        "simulate frame (render)": lambda: sim.render(scene, view),
        "detect (shipped U-Net)": lambda: detector.detect(image, carm),
        "detect (classical)": lambda: classical.detect(image, carm),
        "solve, known labels": lambda: solve("known"),
        "solve, automatic cold": lambda: solve("cold"),
        "solve, automatic warm": lambda: solve("warm"),
        "rpnp, one call (n = 5)": lambda: side.rpnp(P5[0], m5[0]),
        "rpnp_batch (B = 256, n = 5)": lambda: side.rpnp_batch(P5, m5),
        "reference mesh (fenestrated)": lambda: side.build_mesh(design),
    }


def make_inputs(seed: int) -> dict:
    """A frame, 13 views' marker centres with 0.5 px noise, and 256 PnP problems."""
    cur = Side("stent_instantiation")
    carm = cur.load_carm(cur.resolve_carm("flat_panel_512"))
    design = cur.load_design(cur.resolve_design("fenestrated"))
    rng = np.random.default_rng(seed)
    sim = cur.Simulator(
        design, carm, cur.SceneOptions("paper", distractors=True), cur.RenderOptions()
    )
    image = sim.render(sim.scene(rng), carm.with_angles(30.0, 0.0), rng).image
    dep = cur.deploy(design, cur.DeploymentParams.random(rng, "paper"), rng)
    uv = []
    for view in cur.paper_views(carm):
        R, t = view.camera_from_isocenter()
        pts = cur.project_points(dep.marker_positions.reshape(-1, 3) @ R.T + t, view)
        uv.append(pts + rng.normal(0.0, 0.5, pts.shape))
    n_seg, n_types = len(design.segments), len(design.markers)
    labels = np.column_stack(
        [np.repeat(np.arange(n_seg), n_types), np.tile(np.arange(n_types), n_seg)]
    )
    P5 = rng.uniform(-10.0, 10.0, (256, 5, 3))
    angles = rng.normal(0.0, 0.3, (256, 3))
    X = np.einsum("bij,bnj->bni", _rotations(angles), P5) + np.array([0.0, 0.0, 600.0])
    m5 = X[..., :2] / X[..., 2:] + rng.normal(0.0, 1e-4, (256, 5, 2))
    return {"seed": seed, "image": image, "uv": uv, "labels": labels, "P5": P5, "m5": m5}


def _rotations(w: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(w).as_matrix()


def _times(fn: Callable[[], object], repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="git revision to compare against")
    parser.add_argument("--repeats", type=int, default=10, help="calls per stage and round")
    parser.add_argument("--rounds", type=int, default=6, help="alternations (even: fair)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        sys.path.insert(0, str(baseline_package(args.baseline, Path(tmp))))
        inputs = make_inputs(args.seed)
        sides = {
            "baseline": stage_calls(Side(BASE), inputs),
            "current": stage_calls(Side("stent_instantiation"), inputs),
        }
        times: dict[str, dict[str, list[float]]] = {s: {} for s in sides}
        for stage in sides["current"]:
            for side in sides.values():
                _times(side[stage], 2)  # warm-up (sessions, caches)
            for r in range(args.rounds):
                order = ("baseline", "current") if r % 2 == 0 else ("current", "baseline")
                for name in order:
                    times[name].setdefault(stage, []).extend(
                        _times(sides[name][stage], args.repeats)
                    )
    print(
        f"{os.cpu_count()} cores; baseline {args.baseline}; {args.rounds} rounds x "
        f"{args.repeats} calls per side, interleaved\n"
    )
    print("| stage | baseline p50 (ms) | current p50 (ms) | current / baseline |")
    print("|---|---|---|---|")
    for stage in sides["current"]:
        b = float(np.median(times["baseline"][stage]))
        c = float(np.median(times["current"][stage]))
        print(f"| {stage} | {b:.3f} | {c:.3f} | {c / b:.2f} |")


if __name__ == "__main__":
    main()
