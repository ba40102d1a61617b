"""Example simulator images for ``docs/simulator.md``.

Usage: ``.venv/bin/python -m stent_instantiation.sim.figures --out docs/img [--seed 0]``

Writes ``simulator_grafts.png`` (the three grafts at several angles on the real-anatomy
bank), ``simulator_options.png`` (the fenestrated graft: plain, distractors + catheter,
motion, contrast, procedural background, no background) and ``simulator_overlay.png``
(ground truth drawn on a frame). Each tile is contrast-stretched for display.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import RenderOptions, Simulator, preview_image


def _display(image: np.ndarray, label: str, size: int = 320) -> np.ndarray:
    """Central crop, stretched and inverted as fluoroscopy is shown (attenuation dark)."""
    h, w = image.shape[:2]
    y0, x0 = (h - size) // 2, (w - size) // 2
    img = image[y0 : y0 + size, x0 : x0 + size].astype(np.float64)
    lo, hi = np.percentile(img, [0.5, 99.9])
    gray = 255 - np.clip((img - lo) / max(hi - lo, 1.0) * 255.0, 0, 255).astype(np.uint8)
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    cv2.putText(bgr, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 220, 255), 1, cv2.LINE_AA)
    return bgr


def make_figures(out_dir: str | Path, seed: int = 0) -> list[Path]:
    """Render the example figures; returns the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    rng = np.random.default_rng(seed)
    written = []

    rows = []
    for name in ("iliac", "fenestrated", "thoracic"):
        design = load_design(resolve_design(name))
        sim = Simulator(design, carm, SceneOptions("paper", distractors=name == "fenestrated"))
        scene = sim.scene(rng)
        tiles = []
        for angle in (-60.0, 0.0, 45.0, 90.0):
            frame = sim.render(scene, carm.with_angles(angle, 0.0), rng)
            tiles.append(_display(frame.image, f"{name} {angle:+.0f} deg"))
        rows.append(np.hstack(tiles))
    path = out / "simulator_grafts.png"
    cv2.imwrite(str(path), np.vstack(rows))
    written.append(path)

    design = load_design(resolve_design("fenestrated"))
    variants = [
        ("plain", SceneOptions("paper"), RenderOptions()),
        ("distractors+catheter", SceneOptions("paper", True, True), RenderOptions()),
        ("motion 6 px", SceneOptions("paper"), RenderOptions(motion_px=6.0)),
        ("contrast", SceneOptions("paper"), RenderOptions(contrast=True)),
        ("procedural", SceneOptions("paper"), RenderOptions(background="procedural")),
        ("no background", SceneOptions("paper"), RenderOptions(background="none")),
    ]
    scene_rng = np.random.default_rng(seed + 1)
    base = Simulator(design, carm, SceneOptions("paper", True, True)).scene(scene_rng)
    tiles = []
    for label, scene_opts, render_opts in variants:
        sim = Simulator(design, carm, scene_opts, render_opts)
        scene = base
        if not scene_opts.distractors:
            scene = type(base)(
                base.design,
                base.deployment,
                base.mesh,
                np.zeros((0, 3)),
                np.zeros((0, 3, 3)),
                (),
                np.zeros((0, 3)),
            )
        frame = sim.render(scene, carm.with_angles(20.0, 0.0), np.random.default_rng(seed))
        tiles.append(_display(frame.image, label))
    grid = np.vstack([np.hstack(tiles[:3]), np.hstack(tiles[3:])])
    path = out / "simulator_options.png"
    cv2.imwrite(str(path), grid)
    written.append(path)

    sim = Simulator(design, carm, SceneOptions("paper", True, False))
    frame = sim.render(base, carm.with_angles(20.0, 0.0), np.random.default_rng(seed))
    path = out / "simulator_overlay.png"
    cv2.imwrite(str(path), preview_image(frame)[76:436, 76:436])
    written.append(path)
    return written


def main() -> None:
    """Command line: ``python -m stent_instantiation.sim.figures [--out DIR] [--seed S]``."""
    parser = argparse.ArgumentParser(description="Render the simulator's example figures.")
    parser.add_argument("--out", type=Path, default=Path("docs/img"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for path in make_figures(args.out, args.seed):
        print(path)


if __name__ == "__main__":
    main()
