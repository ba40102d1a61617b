"""Random anatomy texture and window variation for training backgrounds."""

from __future__ import annotations

import numpy as np
import pytest

from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm
from stent_instantiation.sim.anatomy_texture import TextureOptions, add_anatomy_texture, vary_window
from stent_instantiation.sim.background import Background


@pytest.fixture(scope="module")
def carm():
    return load_carm(resolve_carm(DEFAULT_CARM))


def _flat(carm, water=150.0, bone=3.0) -> Background:
    shape = (carm.height, carm.width)
    return Background(
        np.full(shape, water, np.float32),
        np.full(shape, bone, np.float32),
        np.ones(shape, np.float32),
        "flat",
    )


def test_texture_adds_water_only_and_is_deterministic(carm) -> None:
    bg = _flat(carm)
    a = add_anatomy_texture(bg, carm, np.random.default_rng(1))
    b = add_anatomy_texture(bg, carm, np.random.default_rng(1))
    assert np.array_equal(a.water_mm, b.water_mm)
    assert np.array_equal(a.bone_mm, bg.bone_mm) and np.array_equal(a.aorta_mm, bg.aorta_mm)
    assert a.water_mm.min() >= 0.0
    changed = np.abs(a.water_mm - bg.water_mm) > 0.5
    assert 0.01 < changed.mean() < 0.9  # structures, not a uniform offset
    assert "texture" in a.description
    assert np.array_equal(bg.water_mm, np.full_like(bg.water_mm, 150.0))  # input untouched


def test_vessels_are_as_thick_as_wide(carm) -> None:
    """A lone vessel tree of 4 mm width: about 4 mm x its contrast factor of water on its axis."""
    opts = TextureOptions(
        vessel_trees=(1, 1),
        vessel_width_mm=(4.0, 4.0),
        vessel_contrast_mm=(1.0, 1.0),
        dots=(0, 0),
        mottle_mm=(0.0, 0.0),
    )
    out = add_anatomy_texture(_flat(carm, water=100.0), carm, np.random.default_rng(2), opts)
    extra = out.water_mm - 100.0
    assert extra.min() >= -1e-4
    # the blurred stroke peaks a little below its flat value (4 mm), overlaps at joints add
    assert 2.0 < float(np.percentile(extra[extra > 0.1], 99)) < 8.5


def test_vary_window_scales_about_the_median(carm) -> None:
    rng = np.random.default_rng(0)
    water = rng.uniform(50, 250, (carm.height, carm.width)).astype(np.float32)
    bone = rng.uniform(0, 10, water.shape).astype(np.float32)
    bg = Background(water, bone)
    out = vary_window(bg, np.random.default_rng(4), (2.0, 2.0))
    med = np.median(water)
    expected = np.maximum(med + 2.0 * (water - med), 0.0)
    assert np.allclose(out.water_mm, expected, atol=1e-3)
    assert out.water_mm.min() >= 0.0 and out.bone_mm.min() >= 0.0
    with pytest.raises(ValueError, match="gain"):
        vary_window(bg, rng, (0.0, 1.0))


def test_texture_options_are_validated() -> None:
    with pytest.raises(ValueError, match="dots"):
        TextureOptions(dots=(5, 2))
