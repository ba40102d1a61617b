"""The training data families added for real anatomy (texture, window, clutter, marker forms)."""

from __future__ import annotations

from dataclasses import asdict, replace

import numpy as np

from stent_instantiation.train.data import (
    FrameConditions,
    FrameSource,
    _chance,
    conditions_from_metadata,
)
from stent_instantiation.train.train_cli import _parse


def test_a_family_of_probability_zero_draws_nothing_from_the_stream() -> None:
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    assert _chance(a, 0.0) is False
    assert a.random() == b.random()  # the stream did not move: old recipes draw as before
    assert _chance(np.random.default_rng(0), 1.0) is True


def test_families_reach_the_render_options() -> None:
    c = replace(FrameConditions(), p_texture=1.0, p_window=1.0, p_clutter=1.0, p_marker_form=1.0)
    src = FrameSource(c)
    rng = np.random.default_rng(1)
    forms = set()
    for _ in range(4):
        frame, graft = src.draw_frame(rng)
        opts = src._simulator(graft).render_options
        assert opts.texture is not None and opts.window_gain == c.window_gain
        assert opts.clutter is not None
        assert opts.marker_form in c.marker_forms
        assert c.marker_diameter_mm[0] <= opts.marker_diameter_mm <= c.marker_diameter_mm[1]
        forms.add(opts.marker_form)
        assert frame.image.dtype == np.uint16
    plain = FrameSource(FrameConditions())
    plain.draw_frame(np.random.default_rng(1))
    opts = next(iter(plain._sims.values())).render_options
    assert opts.texture is None and opts.clutter is None and opts.marker_form == "design"


def test_conditions_survive_the_model_metadata() -> None:
    c = replace(FrameConditions(), p_texture=0.3, p_window=0.3, p_clutter=0.4, p_marker_form=0.2)
    meta = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(c).items()}
    assert conditions_from_metadata(meta) == c


def test_command_line_sets_the_families() -> None:
    cfg, _ = _parse(
        [
            "--out",
            "x",
            "--p-texture",
            "0.3",
            "--p-window",
            "0.25",
            "--p-clutter",
            "0.4",
            "--p-marker-form",
            "0.2",
            "--window-gain",
            "0.6,2",
        ]
    )
    c = cfg.conditions
    assert (c.p_texture, c.p_window, c.p_clutter, c.p_marker_form) == (0.3, 0.25, 0.4, 0.2)
    assert c.window_gain == (0.6, 2.0)
    default, _ = _parse(["--out", "x"])
    assert default.conditions.p_clutter == 0.0 and default.conditions.p_texture == 0.0


def test_metadata_of_a_recipe_without_the_families_is_as_before() -> None:
    from stent_instantiation.train.data import conditions_metadata

    meta = conditions_metadata(FrameConditions())
    old_keys = {
        "grafts",
        "graft_weights",
        "primary_deg",
        "secondary_deg",
        "presets",
        "quanta",
        "p_distractors",
        "p_motion",
        "motion_px",
        "p_procedural",
        "p_contrast",
        "p_catheter",
        "drift_calibrated",
    }
    assert set(meta) == old_keys
    assert conditions_from_metadata(meta) == FrameConditions()
    on = replace(FrameConditions(), p_clutter=0.4)
    assert "p_clutter" in conditions_metadata(on) and "p_texture" not in conditions_metadata(on)


def test_command_line_contrast_noise() -> None:
    cfg, _ = _parse(["--out", "x", "--contrast-noise", "diff"])
    assert cfg.contrast_noise == "diff"
    assert _parse(["--out", "x"])[0].contrast_noise == "mad"
