"""The documentation figures of the background bank (``docs/img/background_*.png``)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.sim.background import load_bank
from stent_instantiation.sim.ct_bank.build import _resolve_carm_path
from stent_instantiation.sim.procedural import procedural_background


def _transmission_tile(
    water_mm: np.ndarray, bone_mm: np.ndarray, size: int, title: str
) -> np.ndarray:
    """A display tile of ``T = exp(-(0.02 water + 0.05 bone))`` on a log scale.

    ``-ln T`` windowed to its 0.5-99.5 percentiles, bright where more is transmitted.
    """
    t = np.exp(-(0.02 * water_mm.astype(np.float64) + 0.05 * bone_mm.astype(np.float64)))
    att = -np.log(np.maximum(t, 1e-300))
    lo, hi = np.percentile(att, [0.5, 99.5])
    img = (255.0 * np.clip((hi - att) / max(hi - lo, 1e-12), 0.0, 1.0)).astype(np.uint8)
    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    cv2.putText(img, title, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, 0, 3, cv2.LINE_AA)
    cv2.putText(img, title, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, 255, 1, cv2.LINE_AA)
    return img


def save_figures(
    out_dir: str | Path,
    bank_path: str | Path | None = None,
    carm_path: str | Path = "config/carm/flat_panel_512.yaml",
    tile_px: int = 256,
) -> list[Path]:
    """Write the documentation figures (``docs/img/background_*.png``); returns the paths.

    ``background_bank.png``: four bank views sampled at the C-arm's resolution without
    jitter. ``background_compare.png``: the bank's AP view beside procedural ``abdomen``
    and ``phantom`` backgrounds of the same view (seed 0). Each tile shows the simulated
    transmission ``T = exp(-(0.02 · water_mm + 0.05 · bone_mm))`` (illustration only, not
    the simulator's physics) on a logarithmic display (``-ln T`` windowed to its own
    0.5-99.5 percentiles, bright = more transmitted), as seen from the source.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bank = load_bank(bank_path)
    carm = load_carm(_resolve_carm_path(carm_path))
    rng = np.random.default_rng(0)
    tiles = []
    for p, s, name in ((0, 0, "AP"), (45, 0, "LAO 45"), (90, 0, "LAO 90"), (0, 20, "AP CRAN 20")):
        bg = bank.sample(carm.with_angles(p, s), rng, jitter=False)
        tiles.append(_transmission_tile(bg.water_mm, bg.bone_mm, tile_px, f"CT bank {name}"))
    first = out / "background_bank.png"
    cv2.imwrite(str(first), np.hstack(tiles))
    ap = carm.with_angles(0, 0)
    bg = bank.sample(ap, rng, jitter=False)
    tiles = [_transmission_tile(bg.water_mm, bg.bone_mm, tile_px, "CT bank AP")]
    for kind, extra in (("abdomen", {"ribs": True, "pelvis": True}), ("phantom", {})):
        pb = procedural_background(ap, np.random.default_rng(0), kind=kind, **extra)
        tiles.append(_transmission_tile(pb.water_mm, pb.bone_mm, tile_px, f"procedural {kind}"))
    second = out / "background_compare.png"
    cv2.imwrite(str(second), np.hstack(tiles))
    return [first, second]
