"""The real-radiograph bank (held-out real anatomy) and its conversion."""

from __future__ import annotations

import numpy as np
import pytest

from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm
from stent_instantiation.sim import radiograph_bank as rb
from stent_instantiation.sim.background import _px_per_mm_at_isocenter
from stent_instantiation.sim.radiographs.build import (
    RADIOGRAPH_SOURCES,
    attenuation_index,
    exposed_field,
)


@pytest.fixture(scope="module")
def bank() -> rb.RadiographBank:
    return rb.load_radiograph_bank()


@pytest.fixture(scope="module")
def carm():
    return load_carm(resolve_carm(DEFAULT_CARM))


def test_shipped_bank_holds_the_two_documented_radiographs(bank: rb.RadiographBank) -> None:
    assert bank.names == tuple(s.name for s in RADIOGRAPH_SOURCES)
    for r, src in zip(bank.radiographs, RADIOGRAPH_SOURCES, strict=True):
        assert r.mm_per_px == pytest.approx(0.4)
        assert r.water_range_mm == src.water_range_mm
        prov = r.provenance
        assert prov["wheel"] == "pydicom_data-1.0.0-py3-none-any.whl"
        assert prov["member"].endswith(src.member)
        assert prov["dicom"]["Modality"] == "CR"
        assert len(prov["member_sha256"]) == 64
        # full range used, real texture (not constant), in [0, 1]
        a = r.attenuation
        assert a.min() >= 0.0 and a.max() <= 1.0
        assert np.percentile(a, 99) - np.percentile(a, 1) > 0.5
    # the exposed fields: the chest nearly whole (1831 x 1955 px at 0.185 mm -> 847 x 904
    # at 0.4), the leg without its two collimator bands (1003 of 1760 columns)
    assert bank.radiographs[0].attenuation.shape == (904, 847)
    assert bank.radiographs[1].attenuation.shape == (616, 351)
    field = bank.radiographs[1].provenance["exposed_field_of_file"]
    assert field["columns"][1] - field["columns"][0] == 1003
    # hardly any unexposed pixel is left
    for r in bank.radiographs:
        assert (r.attenuation >= 0.97).mean() < 0.05


def test_sample_is_a_background_of_the_carm_in_the_water_range(bank, carm) -> None:
    rng = np.random.default_rng(3)
    for index in range(len(bank.radiographs)):
        bg = bank.sample(carm, rng, index)
        assert bg.shape == (carm.height, carm.width)
        assert bg.aorta_mm is None and not bg.bone_mm.any()
        lo, hi = bank.radiographs[index].water_range_mm
        span = (hi - lo) * (1 + rb.CONTRAST_CHANGE)
        assert bg.water_mm.min() >= lo - 1e-3
        assert bg.water_mm.max() <= lo + span + 1e-3
        assert bg.water_mm.std() > 5.0  # texture, not a flat field
        assert bank.names[index] in bg.description


def test_sample_is_deterministic_and_keeps_the_anatomy_size_in_mm(bank, carm) -> None:
    a = bank.sample(carm, np.random.default_rng(7), 0)
    b = bank.sample(carm, np.random.default_rng(7), 0)
    assert np.array_equal(a.water_mm, b.water_mm)
    # A 1024 x 1024 read-out of the same panel has pixels half as wide: the same draw shows
    # the same anatomy at twice the pixels, so downsampling it gives back the 512 frame.
    fine = load_carm(resolve_carm("flat_panel_1024"))
    assert np.allclose(_px_per_mm_at_isocenter(fine), 2 * _px_per_mm_at_isocenter(carm))
    c = bank.sample(fine, np.random.default_rng(7), 0)
    down = c.water_mm.reshape(512, 2, 512, 2).mean(axis=(1, 3))
    inner = (slice(40, -40), slice(40, -40))
    corr = np.corrcoef(down[inner].ravel(), a.water_mm[inner].ravel())[0, 1]
    assert corr > 0.97


def test_sample_rejects_a_bad_index(bank, carm) -> None:
    with pytest.raises(ValueError, match="index must be in"):
        bank.sample(carm, np.random.default_rng(0), 5)


def test_save_and_load_round_trip(tmp_path, bank) -> None:
    path = tmp_path / "b.npz"
    bank.save(path)
    again = rb.load_radiograph_bank(path)
    assert again.names == bank.names
    for r, s in zip(again.radiographs, bank.radiographs, strict=True):
        assert np.max(np.abs(r.attenuation - s.attenuation)) <= 1.0 / 65535 + 1e-7
        assert r.provenance == s.provenance


def test_missing_bank_names_the_rebuild_command(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match=r"stent_instantiation\.sim\.radiographs"):
        rb.load_radiograph_bank(tmp_path / "none.npz")


def test_exposed_field_drops_unexposed_bands() -> None:
    a = np.full((40, 60), 0.5, np.float32)
    a[:, :12] = 1.0  # a collimator band on the left
    a[:, 50:] = 0.99  # and on the right
    a[5, 20:30] = 1.0  # a bright object inside the field stays
    rows, cols = exposed_field(a)
    assert (rows, cols) == (slice(0, 40), slice(12, 50))
    assert exposed_field(np.ones((5, 5))) == (slice(0, 5), slice(0, 5))


def test_attenuation_index_follows_the_photometric_interpretation() -> None:
    values = np.tile(np.linspace(0.0, 1000.0, 201), (10, 1))
    m1 = attenuation_index(values, "MONOCHROME1")  # value grows with exposure
    m2 = attenuation_index(values, "MONOCHROME2")
    assert m1[0, 0] == 1.0 and m1[0, -1] == 0.0
    assert np.allclose(m1 + m2, 1.0, atol=1e-6)
    assert np.all(np.diff(m2[0]) >= 0)
    with pytest.raises(ValueError, match="MONOCHROME"):
        attenuation_index(values, "RGB")
    with pytest.raises(ValueError, match="constant"):
        attenuation_index(np.ones((5, 5)), "MONOCHROME2")


def test_radiograph_validation() -> None:
    with pytest.raises(ValueError, match="water_range_mm"):
        rb.Radiograph("x", np.zeros((20, 20)), 0.4, (10.0, 5.0), {})
    with pytest.raises(ValueError, match="mm_per_px"):
        rb.Radiograph("x", np.zeros((20, 20)), 0.0, (0.0, 5.0), {})
    with pytest.raises(ValueError, match="at least one"):
        rb.RadiographBank(())


def test_training_data_never_loads_the_radiograph_bank(monkeypatch) -> None:
    """The held-out real anatomy stays out of training: no training stream touches it."""
    from dataclasses import replace

    from stent_instantiation.sim import simulator
    from stent_instantiation.train.data import FrameConditions, FrameSource

    def forbidden(*args, **kwargs):
        raise AssertionError("training must not load the radiograph bank")

    monkeypatch.setattr(rb, "load_radiograph_bank", forbidden)
    monkeypatch.setattr(simulator.RadiographBank, "sample", forbidden)
    c = replace(FrameConditions(), p_texture=1.0, p_window=1.0, p_clutter=1.0, p_marker_form=1.0)
    src = FrameSource(c)
    rng = np.random.default_rng(0)
    for _ in range(3):
        frame, _ = src.draw_frame(rng)
        assert frame.image.shape == (512, 512)
