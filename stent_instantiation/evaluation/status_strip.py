"""A picture of the segment statuses over a stream: frames x segments, one colour each.

Time runs left to right (one column per frame), segments bottom (segment 0, distal) to
top, as on the graft. Each cell is the segment's status in that frame
(:class:`~stent_instantiation.pose.status.SegmentStatus`: ``ok``, ``ambiguous``,
``failed``, ``interpolated``) or ``no output`` when nothing was reported for it; a legend
names the colours and counts the cells.

:func:`status_codes` turns statuses into the index array that is drawn,
:func:`status_image` into its RGB image (what the picture shows cell by cell);
:func:`strip_layout` says where each cell lies in the PNG. Headless matplotlib (a bare
``Figure``, no pyplot state).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.pose.status import SegmentStatus

#: The categories in code order (a cell's code indexes this tuple).
CATEGORIES: tuple[str, ...] = (
    SegmentStatus.OK.value,
    SegmentStatus.AMBIGUOUS.value,
    SegmentStatus.FAILED.value,
    SegmentStatus.INTERPOLATED.value,
    "no output",
)
#: Code of a cell with no status.
NO_OUTPUT = CATEGORIES.index("no output")
#: RGB (0-255) of each category, by code: green, amber, red, blue, light grey.
COLORS_RGB: tuple[tuple[int, int, int], ...] = (
    (44, 160, 44),
    (255, 176, 0),
    (214, 39, 40),
    (31, 119, 180),
    (215, 215, 215),
)


class StatusStripError(StentInstantiationError):
    """Statuses handed to the status strip are not a frames x segments table of statuses."""


@dataclass(frozen=True)
class StripLayout:
    """Where things lie in the strip's PNG (pixels, origin at the top-left corner).

    Attributes:
        size_px: ``(width, height)`` of the PNG.
        cells_px: ``(left, top, width, height)`` of the cell grid.
        cell_px: ``(width, height)`` of one cell.
    """

    size_px: tuple[int, int]
    cells_px: tuple[int, int, int, int]
    cell_px: tuple[int, int]

    def cell_center_px(self, frame: int, segment: int, n_segments: int) -> tuple[float, float]:
        """``(x, y)`` pixel of the centre of ``frame``'s cell of ``segment`` (0 at the bottom)."""
        left, top, _, _ = self.cells_px
        cw, ch = self.cell_px
        return left + (frame + 0.5) * cw, top + (n_segments - 1 - segment + 0.5) * ch


def strip_layout(n_frames: int, n_segments: int) -> StripLayout:
    """The layout of a strip of ``n_frames`` x ``n_segments`` cells (both >= 1)."""
    if n_frames < 1 or n_segments < 1:
        raise StatusStripError(
            f"strip_layout: n_frames, n_segments: ({n_frames}, {n_segments}) must be >= 1"
        )
    cw = int(np.clip(900 // n_frames, 4, 28))
    ch = 24
    left, top, right, bottom = 90, 36, 190, 44
    width, height = n_frames * cw, n_segments * ch
    size = (left + width + right, max(top + height + bottom, 160))  # room for the legend
    return StripLayout(size, (left, top, width, height), (cw, ch))


def status_codes(statuses: Sequence[Sequence[SegmentStatus | str | None]]) -> np.ndarray:
    """``(frames, segments)`` int8 codes into :data:`CATEGORIES` (None: ``no output``).

    Raises:
        StatusStripError: ragged rows, no frame or segment, an unknown status word.
    """
    rows = [list(r) for r in statuses]
    if not rows or not rows[0]:
        raise StatusStripError("status strip: statuses: needs at least one frame and segment")
    n = len(rows[0])
    codes = np.full((len(rows), n), NO_OUTPUT, dtype=np.int8)
    for k, row in enumerate(rows):
        if len(row) != n:
            raise StatusStripError(
                f"status strip: statuses[{k}]: {len(row)} segments, frame 0 has {n}"
            )
        for i, s in enumerate(row):
            if s is None:
                continue
            word = s.value if isinstance(s, SegmentStatus) else str(s)
            if word not in CATEGORIES:
                raise StatusStripError(
                    f"status strip: statuses[{k}][{i}]: {word!r} is not one of {CATEGORIES}"
                )
            codes[k, i] = CATEGORIES.index(word)
    return codes


def status_image(codes: np.ndarray) -> np.ndarray:
    """``(segments, frames, 3)`` uint8 RGB of ``codes (frames, segments)``, segment 0 last row.

    The image as drawn: row 0 is the top (the last segment), column k is frame k.
    """
    c = np.asarray(codes)
    if c.ndim != 2 or c.min() < 0 or c.max() >= len(CATEGORIES):
        raise StatusStripError(f"status strip: codes: shape {c.shape} or values out of range")
    return np.asarray(COLORS_RGB, dtype=np.uint8)[c.T[::-1]]


def render_status_strip(
    path: str | Path,
    statuses: Sequence[Sequence[SegmentStatus | str | None]],
    *,
    title: str = "",
    dpi: int = 100,
) -> Path:
    """Write the strip of ``statuses`` (``[frame][segment]``) as a PNG; returns its path.

    The size and cell positions are :func:`strip_layout`'s; the cells carry exactly the
    colours of :func:`status_image` (nearest-neighbour, no smoothing).

    Raises:
        StatusStripError: as :func:`status_codes`.
    """
    codes = status_codes(statuses)
    n_frames, n_segments = codes.shape
    layout = strip_layout(n_frames, n_segments)
    w, h = layout.size_px
    left, top, cw_all, ch_all = layout.cells_px

    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi)
    ax = fig.add_axes((left / w, 1 - (top + ch_all) / h, cw_all / w, ch_all / h))
    ax.imshow(
        status_image(codes),
        interpolation="nearest",
        aspect="auto",
        extent=(-0.5, n_frames - 0.5, -0.5, n_segments - 0.5),
        resample=False,
    )
    ax.set_yticks(range(n_segments), [f"segment {i}" for i in range(n_segments)], fontsize=8)
    step = max(1, int(np.ceil(n_frames / 15)))
    ax.set_xticks(range(0, n_frames, step))
    ax.tick_params(axis="x", labelsize=8)
    ax.set_xlabel("frame", fontsize=9)
    counts = np.bincount(codes.ravel(), minlength=len(CATEGORIES))
    handles = [
        Patch(color=np.asarray(COLORS_RGB[k]) / 255, label=f"{name} ({counts[k]})")
        for k, name in enumerate(CATEGORIES)
        if k != NO_OUTPUT or counts[k]
    ]
    fig.legend(
        handles=handles,
        loc="center left",
        bbox_to_anchor=((left + cw_all + 12) / w, 1 - (top + ch_all / 2) / h),
        fontsize=8,
        frameon=False,
    )
    if title:
        fig.suptitle(title, fontsize=10, y=1 - 6 / h, va="top")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    return out
