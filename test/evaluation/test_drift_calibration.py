"""The calibrated marker drift keeps the true-pose angle floor under the paper's errors."""

from __future__ import annotations

import numpy as np
import pytest

from stent_instantiation.evaluation.drift_calibration import (
    PAPER_ANGLE_BOUND_DEG,
    calibration_rows,
    floors_deg,
    main,
    markdown,
)
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import resolve_design


def test_paper_drift_floor_is_below_the_papers_measured_errors() -> None:
    rows = calibration_rows(list(PAPER_ANGLE_BOUND_DEG), ["paper", "harsh_drift"], 40)
    by = {(r.design, r.preset): r for r in rows}
    for name, bound in PAPER_ANGLE_BOUND_DEG.items():
        assert by[(name, "paper")].mean_deg <= bound
        # The stress preset stays harsher than the calibrated one on every graft.
        assert by[(name, "harsh_drift")].mean_deg > by[(name, "paper")].mean_deg
    # The harsh preset's iliac floor is far above the paper's evidence (the reason for it).
    assert by[("iliac", "harsh_drift")].mean_deg > 3 * PAPER_ANGLE_BOUND_DEG["iliac"]


def test_floor_is_zero_without_drift_and_grows_with_it() -> None:
    design = load_design(resolve_design("fenestrated"))
    assert np.allclose(floors_deg(design, "mild", 5), 0.0, atol=1e-6)
    assert floors_deg(design, "paper", 5).min() > 0.0


def test_bad_count_and_preset_are_refused() -> None:
    design = load_design(resolve_design("iliac"))
    with pytest.raises(ValueError, match="deployments"):
        floors_deg(design, "paper", 0)
    with pytest.raises(ValueError, match="preset"):
        floors_deg(design, "brutal", 2)


def test_cli_prints_the_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--designs", "iliac", "--presets", "paper", "--deployments", "3"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("| graft | drift preset")
    assert "| iliac | paper | 3 |" in out
    assert markdown([]).count("\n") == 1
