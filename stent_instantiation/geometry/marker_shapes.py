"""Shape-coded markers: the shapes a marker may have, as unions of boxes.

The reference paper's outlook: with markers of distinct shapes, the correspondence
between detections and marker types becomes automatic. A design may give each marker
type one of :data:`MARKER_SHAPES` (``docs/design-format.md``, field ``shape``); the index
of a name in that tuple is its **shape class id** (0-based), the output class of the
shapes network (``docs/detection.md``).

Every shape is a union of non-overlapping boxes, because the X-ray renderer draws boxes
(:mod:`stent_instantiation.sim.xray`) and sums the chords of overlapping ones; boxes are
axis-aligned in the marker's **local frame** ``(axial, circumferential, radial)`` (mm),
with their common centroid at the marker's centre (the point the design places on the
graft surface and a detector's centroid measures). A shape's size is its bounding box
``(axial, circumferential, radial)``:

- ``bar``: one box of the whole size, today's marker (default: the design's
  ``marker_size_mm``, e.g. 3 x 1 x 0.5 mm);
- ``dot``: one small box (default 1.2 x 1.2 x 0.5 mm);
- ``ring``: a square annulus of four boxes with a wall of ``RING_WALL_MM`` (default
  2.5 x 2.5 x 0.4 mm outside, a 1.3 mm hole);
- ``l``: an L of two boxes, arms ``ARM_WIDTH_MM`` wide (default 2.5 x 2.0 x 0.5 mm),
  placed so that its area centroid (not its bounding box's centre) is the marker centre;
- ``cross``: a plus of three boxes, arms ``ARM_WIDTH_MM`` wide (default 2.5 x 2.5 x 0.5).

What the sizes are based on: sewn radiopaque markers on stent grafts are gold or
platinum-iridium pieces of about 1-3 mm (bands, coils, "dots" and shaped markers such as
the "O" and "figure-8"/"e" orientation markers of some commercial grafts) and a few
tenths of a millimetre thick; the defaults are chosen inside that range, with holes and
arm widths of >= 0.6 mm so that each shape spans >= 2 detector pixels at this project's
C-arm (0.508 mm per pixel at the isocentre). They are design choices, not a
manufacturer's dimensions.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from stent_instantiation.errors import DesignError

#: Marker shape names; the index of a name is its shape class id.
MARKER_SHAPES: tuple[str, ...] = ("bar", "dot", "ring", "l", "cross")
#: Default size (axial, circumferential, radial) of each shape, mm. ``bar`` takes the
#: design's ``marker_size_mm`` instead (see :func:`default_shape_size`).
SHAPE_SIZES_MM: dict[str, tuple[float, float, float]] = {
    "bar": (3.0, 1.0, 0.5),
    "dot": (1.2, 1.2, 0.5),
    "ring": (2.5, 2.5, 0.4),
    "l": (2.5, 2.0, 0.5),
    "cross": (2.5, 2.5, 0.5),
}
#: Wall of a ring (mm, at most a third of its smaller side is used).
RING_WALL_MM = 0.6
#: Arm width of an L and a cross (mm, at most half / a third of the smaller side).
ARM_WIDTH_MM = 0.7
#: The unit cube's corners, ``(8, 3)`` in +-0.5, in the same order as the mesh's box
#: (:data:`stent_instantiation.geometry.mesh._BOX_VERTICES`), as (axial, circ, radial).
#: trimesh's unit box lists its corners as (radial, circ, axial) = (x, y, z), so this is
#: that order with the columns reversed.
_UNIT_CORNERS = np.array(
    [
        [-0.5, -0.5, -0.5],
        [-0.5, -0.5, 0.5],
        [-0.5, 0.5, -0.5],
        [-0.5, 0.5, 0.5],
        [0.5, -0.5, -0.5],
        [0.5, -0.5, 0.5],
        [0.5, 0.5, -0.5],
        [0.5, 0.5, 0.5],
    ]
)[:, ::-1]


def shape_index(shape: str, where: str = "shape") -> int:
    """The shape class id of ``shape`` (raises DesignError naming ``where`` and the value)."""
    check_shape(shape, where)
    return MARKER_SHAPES.index(shape)


def check_shape(shape: object, where: str = "shape") -> str:
    """``shape`` if it is one of :data:`MARKER_SHAPES`, else DesignError naming ``where``."""
    if not isinstance(shape, str) or shape not in MARKER_SHAPES:
        raise DesignError(
            f"{where}: unknown marker shape {shape!r} (expected one of {', '.join(MARKER_SHAPES)})"
        )
    return shape


def default_shape_size(
    shape: str, marker_size_mm: Sequence[float] | None = None
) -> tuple[float, float, float]:
    """The default size (axial, circ, radial) of ``shape``, mm.

    ``bar`` is the design's ``marker_size_mm`` when given (so a plain design's markers are
    exactly today's box); every other shape has its size in :data:`SHAPE_SIZES_MM`.
    """
    check_shape(shape)
    if shape == "bar" and marker_size_mm is not None:
        a, c, r = (float(v) for v in marker_size_mm)
        return (a, c, r)
    return SHAPE_SIZES_MM[shape]


def shape_parts(shape: str, size_mm: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """The boxes of ``shape`` of bounding size ``size_mm`` as centres and half sizes.

    Args:
        shape: one of :data:`MARKER_SHAPES`.
        size_mm: ``(axial, circumferential, radial)`` bounding size, mm, each > 0.

    Returns:
        ``centers (k, 3)`` and ``half_sizes (k, 3)``, mm, in the marker's local
        (axial, circumferential, radial) frame; the boxes do not overlap.

    Raises:
        DesignError: an unknown shape or a size that is not three positive numbers.
    """
    check_shape(shape)
    size = np.asarray(size_mm, dtype=float)
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise DesignError(
            f"shape size_mm: must be [axial, circumferential, radial] in mm, each > 0, "
            f"got {list(np.ravel(size_mm))!r}"
        )
    a, c, t = (float(v) for v in size)
    if shape in ("bar", "dot"):
        return np.zeros((1, 3)), np.array([[a / 2, c / 2, t / 2]])
    if shape == "ring":
        w = min(RING_WALL_MM, a / 3.0, c / 3.0)
        # Two full-width walls across the axial ends, two side walls between them.
        centers = [
            [-(a - w) / 2, 0, 0],
            [(a - w) / 2, 0, 0],
            [0, -(c - w) / 2, 0],
            [0, (c - w) / 2, 0],
        ]
        halves = [[w / 2, c / 2, t / 2]] * 2 + [[(a - 2 * w) / 2, w / 2, t / 2]] * 2
        return np.array(centers, dtype=float), np.array(halves, dtype=float)
    if shape == "l":
        w = min(ARM_WIDTH_MM, a / 2.0, c / 2.0)
        # The long (axial) arm on the -circumferential side, the foot at the -axial end;
        # then shifted so that the L's area centroid (what a detector's centroid measures)
        # is the marker centre.
        centers = np.array([[0, -(c - w) / 2, 0], [-(a - w) / 2, w / 2, 0]], dtype=float)
        halves = np.array([[a / 2, w / 2, t / 2], [w / 2, (c - w) / 2, t / 2]], dtype=float)
        volume = np.prod(2 * halves, axis=1)
        centers -= (volume[:, None] * centers).sum(axis=0) / volume.sum()
        return centers, halves
    # cross: the axial bar through the centre and the two circumferential side arms.
    w = min(ARM_WIDTH_MM, a / 3.0, c / 3.0)
    side = (c - w) / 2
    centers = [[0, 0, 0], [0, -(w + side) / 2, 0], [0, (w + side) / 2, 0]]
    halves = [[a / 2, w / 2, t / 2], [w / 2, side / 2, t / 2], [w / 2, side / 2, t / 2]]
    return np.array(centers, dtype=float), np.array(halves, dtype=float)


def shape_boxes(shape: str, size_mm: Sequence[float]) -> np.ndarray:
    """``(k, 8, 3)`` box corners (mm) of ``shape`` in the marker's local frame.

    Columns are (axial, circumferential, radial); the corners of each box follow the
    mesh's box order, so ``shape_boxes("bar", design.marker_size_mm)`` is exactly the box
    :func:`stent_instantiation.geometry.mesh.marker_boxes` builds (one box, ``k = 1``).

    Raises:
        DesignError: an unknown shape name (naming the field ``shape`` and the value) or
            a bad size.
    """
    centers, halves = shape_parts(shape, size_mm)
    return centers[:, None, :] + (2.0 * _UNIT_CORNERS)[None, :, :] * halves[:, None, :]
