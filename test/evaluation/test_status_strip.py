"""The status strip (evaluation.status_strip): codes, the drawn image, the PNG's cells."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.evaluation.status_strip import (
    CATEGORIES,
    COLORS_RGB,
    NO_OUTPUT,
    StatusStripError,
    render_status_strip,
    status_codes,
    status_image,
    strip_layout,
)
from stent_instantiation.pose.status import SegmentStatus


def test_codes_follow_the_categories() -> None:
    rows = [
        [SegmentStatus.OK, "ambiguous", None],
        ["failed", SegmentStatus.INTERPOLATED, "ok"],
    ]
    codes = status_codes(rows)
    assert codes.shape == (2, 3)
    assert [CATEGORIES[c] for c in codes.ravel()] == [
        "ok",
        "ambiguous",
        "no output",
        "failed",
        "interpolated",
        "ok",
    ]
    assert codes[0, 2] == NO_OUTPUT


def test_the_image_puts_time_left_to_right_and_segment_0_at_the_bottom() -> None:
    codes = np.array([[0, 1, 2], [3, 4, 0]])  # 2 frames x 3 segments
    img = status_image(codes)
    assert img.shape == (3, 2, 3) and img.dtype == np.uint8
    for frame in range(2):
        for seg in range(3):
            assert tuple(img[2 - seg, frame]) == COLORS_RGB[codes[frame, seg]]


def test_every_cell_of_the_png_has_its_status_colour(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    n_frames, n_segments = 23, 5
    words = [*CATEGORIES[:NO_OUTPUT], None]
    picks = rng.integers(0, len(words), size=(n_frames, n_segments))
    rows = [[words[k] for k in row] for row in picks]
    out = render_status_strip(tmp_path / "strip.png", rows, title="test")
    layout = strip_layout(n_frames, n_segments)
    img = (imread(out)[..., :3] * 255).round().astype(int)
    assert img.shape[1::-1] == layout.size_px
    codes = status_codes(rows)
    for frame in range(n_frames):
        for seg in range(n_segments):
            x, y = layout.cell_center_px(frame, seg, n_segments)
            got = img[int(y), int(x)]
            assert tuple(got) == COLORS_RGB[codes[frame, seg]], (frame, seg, got)


def test_layout_sizes_the_strip_by_frames_and_segments() -> None:
    small, large = strip_layout(10, 5), strip_layout(300, 5)
    assert small.cell_px[0] > large.cell_px[0] >= 1
    assert small.size_px[1] == large.size_px[1] >= 160
    assert large.cells_px[2] == 300 * large.cell_px[0]


@pytest.mark.parametrize(
    ("rows", "field"),
    [
        ([["ok", "ok"], ["ok"]], "statuses[1]"),
        ([["ok", "jump"]], "statuses[0][1]"),
        ([], "statuses"),
        ([[]], "statuses"),
    ],
)
def test_bad_statuses_name_the_field(tmp_path: Path, rows: list, field: str) -> None:
    with pytest.raises(StatusStripError, match=re.escape(field)) as err:
        render_status_strip(tmp_path / "x.png", rows)
    assert isinstance(err.value, StentInstantiationError)
    assert not (tmp_path / "x.png").exists()


def test_codes_out_of_range_are_refused() -> None:
    with pytest.raises(StatusStripError, match="codes"):
        status_image(np.array([[0, len(CATEGORIES)]]))
    with pytest.raises(StatusStripError, match="n_frames"):
        strip_layout(0, 5)
