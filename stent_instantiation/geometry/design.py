"""Stent graft design model: YAML schema, validation and derived reference geometry.

A design is what the manufacturer knows about a (fenestrated) stent graft before it is
deployed (reference paper §II-A, Fig. 3): sine-wave stent segments from distal to
proximal, the graft gaps between them, the graft radius along the height, fenestrations,
scallops and the marker pattern sewn onto every stent segment, each marker with an
optional shape (:mod:`stent_instantiation.geometry.marker_shapes`; ``Design.shape_coded``
when the types' shapes are pairwise distinct). The file format is documented in
``docs/design-format.md``.

Frames and units (DESIGN.md): lengths in mm, angles in radians in code (degrees in YAML);
graft frame z along the axis from the distal end (z = 0) upward, a circle vertex is
``[r cos(theta), r sin(theta), z]``; the segment frame has its origin on the axis at the
centre (mid-height) of that stent segment.

Every validation error is a :class:`~stent_instantiation.errors.DesignError` whose message
names the file, the field path (``segments[2].height_mm``) and the bad value, on one line.
Every number, count and length is bounded by the one table of limits
(:data:`~stent_instantiation.io.limits.LIMITS`; a value beyond one raises a
``DesignLimitError``, also a ``LimitError``), list lengths before their entries are
read; the design ``name`` and the hole names are names in the sense of
:func:`~stent_instantiation.io.fields.name` (ROS topic tokens and file-name stems).
The file itself is read by the bounded YAML loader (:mod:`stent_instantiation.io.yaml_file`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stent_instantiation.errors import DesignError
from stent_instantiation.geometry.holes import EllipticHole
from stent_instantiation.geometry.marker_shapes import (
    MARKER_SHAPES,
    default_shape_size,
    shape_boxes,
)
from stent_instantiation.io import fields
from stent_instantiation.io.limits import LIMITS, limit_error
from stent_instantiation.io.messages import quote, source_name
from stent_instantiation.io.yaml_file import read_yaml

#: Smallest allowed spread of a segment's markers out of their best-fit plane (mm, RMS).
#: Below ~2 mm RPnP poses fail at ~750 mm from the source with 1 px noise (docs/pose.md).
MIN_MARKER_NONPLANARITY_MM = 2.0
#: Smallest allowed distance between two markers' centres on one segment (mm).
MIN_MARKER_SEPARATION_MM = 1.0
#: Largest allowed difference between a stent's radius and the graft radius (mm).
MAX_STENT_GRAFT_RADIUS_MISMATCH_MM = 2.0
#: Smallest allowed distance between the edges of two holes (mm, unrolled plane).
MIN_HOLE_SEPARATION_MM = 0.0


@dataclass(frozen=True)
class StentSegment:
    """One sine-wave (Z-) stent segment with the graft sewn onto it.

    Attributes:
        index: position from distal (0) to proximal.
        height_mm: stent height h' (mm).
        radius_distal_mm: the paper's r_n: stent radius at the segment's distal edge (mm).
        radius_proximal_mm: the paper's r_x: stent radius at its proximal edge (mm).
        sine_cycles: N_s, the number of sine-wave cycles (apices on each edge).
        vertices: N_v, the number of wire vertices of the stent model.
        center_height_mm: height of the segment centre in the graft frame (mm).
    """

    index: int
    height_mm: float
    radius_distal_mm: float
    radius_proximal_mm: float
    sine_cycles: int
    vertices: int
    center_height_mm: float

    @property
    def bottom_mm(self) -> float:
        """Height of the segment's distal edge in the graft frame (mm)."""
        return self.center_height_mm - self.height_mm / 2.0

    @property
    def top_mm(self) -> float:
        """Height of the segment's proximal edge in the graft frame (mm)."""
        return self.center_height_mm + self.height_mm / 2.0

    def stent_radius(self, z_local_mm: np.ndarray) -> np.ndarray:
        """Stent radius (mm) at heights ``z_local_mm`` relative to the segment centre.

        The paper's ``r = r_n + (r_x - r_n) (z + h'/2) / h'`` (§II-A).
        """
        frac = (np.asarray(z_local_mm, float) + self.height_mm / 2.0) / self.height_mm
        return self.radius_distal_mm + (self.radius_proximal_mm - self.radius_distal_mm) * frac


@dataclass(frozen=True)
class MarkerSpec:
    """One marker of the per-segment pattern (the same on every segment).

    Attributes:
        type: marker type, 0 .. n-1 (the classes of the paper's Fig. 3d).
        angle_rad: angle theta around the graft axis (rad).
        height_mm: height relative to the segment centre (mm), within +-h'/2.
        shape: the marker's shape, one of
            :data:`~stent_instantiation.geometry.marker_shapes.MARKER_SHAPES` (default
            ``"bar"``: the box of the design's ``marker_size_mm``).
        size_mm: the shape's bounding size (axial, circumferential, radial) in mm, or
            None for the shape's default (:meth:`Design.marker_shape_size`).
    """

    type: int
    angle_rad: float
    height_mm: float
    shape: str = "bar"
    size_mm: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Design:
    """A validated stent graft design. Build it with :func:`load_design` or ``from_dict``.

    Attributes:
        name: design name.
        description: free text.
        segments: stent segments from distal to proximal.
        gaps_mm: graft gap lengths between consecutive segments, ``(n_segments - 1,)``.
        distal_margin_mm: graft fabric below the first stent (mm).
        proximal_margin_mm: graft fabric above the last stent (mm).
        radius_knots_mm: ``(k, 2)`` array of (height, radius) knots of the graft radius,
            piecewise linear, covering [0, height_mm].
        fenestrations: the fenestration holes.
        scallops: the scallop holes (at the proximal edge).
        markers: the marker pattern, sorted by type.
        marker_size_mm: marker solid (axial length, circumferential width, radial
            thickness) in mm.
        stent_wire_diameter_mm: stent wire diameter (mm).
        source: the file the design came from (for messages).
    """

    name: str
    description: str
    segments: tuple[StentSegment, ...]
    gaps_mm: tuple[float, ...]
    distal_margin_mm: float
    proximal_margin_mm: float
    radius_knots_mm: np.ndarray = field(repr=False)
    fenestrations: tuple[EllipticHole, ...]
    scallops: tuple[EllipticHole, ...]
    markers: tuple[MarkerSpec, ...]
    marker_size_mm: tuple[float, float, float]
    stent_wire_diameter_mm: float
    source: str = "<dict>"

    # ------------------------------------------------------------------ derived geometry
    @property
    def height_mm(self) -> float:
        """Total graft height (mm)."""
        return self.segments[-1].top_mm + self.proximal_margin_mm

    @property
    def holes(self) -> tuple[EllipticHole, ...]:
        """Fenestrations then scallops."""
        return self.fenestrations + self.scallops

    def graft_radius(self, z_mm: np.ndarray) -> np.ndarray:
        """Graft radius (mm) at heights ``z_mm`` (graft frame), piecewise linear."""
        knots = self.radius_knots_mm
        return np.interp(np.asarray(z_mm, float), knots[:, 0], knots[:, 1])

    @property
    def marker_shapes(self) -> tuple[str, ...]:
        """The shape of each marker type, by type (``("bar",) * n`` for a plain design)."""
        return tuple(m.shape for m in self.markers)

    @property
    def marker_shape_ids(self) -> tuple[int, ...]:
        """The shape class id (index in ``MARKER_SHAPES``) of each marker type, by type."""
        return tuple(MARKER_SHAPES.index(m.shape) for m in self.markers)

    @property
    def shape_coded(self) -> bool:
        """True iff the marker types' shapes are pairwise distinct.

        Then a marker's shape alone names its type, and a detector with a shape head can
        say which type each detection is. A design with >= 4 marker types whose shapes
        are pairwise distinct has at most one ``bar``, so a plain design (every type a
        ``bar``, the default) is never shape-coded; a design that shares one shape among
        two types is not shape-coded either.
        """
        shapes = self.marker_shapes
        return len(set(shapes)) == len(shapes)

    @property
    def plain_markers(self) -> bool:
        """True iff every marker is the default ``bar`` of ``marker_size_mm``."""
        return all(m.shape == "bar" and m.size_mm is None for m in self.markers)

    def marker_shape_size(self, marker_type: int) -> tuple[float, float, float]:
        """Bounding size (axial, circumferential, radial) of a marker type's shape, mm.

        The marker's ``size_mm`` when given, else the shape's default
        (:func:`~stent_instantiation.geometry.marker_shapes.default_shape_size`; a
        ``bar`` is ``marker_size_mm``).
        """
        m = self.markers[marker_type]
        if m.size_mm is not None:
            return m.size_mm
        return default_shape_size(m.shape, self.marker_size_mm)

    def marker_local_boxes(self, marker_type: int) -> np.ndarray:
        """``(k, 8, 3)`` box corners of a marker type's shape, mm, local frame.

        Columns (axial, circumferential, radial), centred on the marker centre
        (:func:`~stent_instantiation.geometry.marker_shapes.shape_boxes`).
        """
        m = self.markers[marker_type]
        return shape_boxes(m.shape, self.marker_shape_size(marker_type))

    def segment_markers_local(self, segment: int) -> np.ndarray:
        """``(n_markers, 3)`` reference marker positions (mm) in the segment frame.

        Rows follow the marker types 0 .. n-1. A marker sits on the graft surface at its
        angle and height: ``[r cos(theta), r sin(theta), h]`` with r the graft radius.
        """
        seg = self.segments[segment]
        theta = np.array([m.angle_rad for m in self.markers])
        h = np.array([m.height_mm for m in self.markers])
        r = self.graft_radius(seg.center_height_mm + h)
        return np.column_stack([r * np.cos(theta), r * np.sin(theta), h])

    def segment_markers(self, segment: int) -> np.ndarray:
        """``(n_markers, 3)`` reference marker positions (mm) in the graft frame."""
        local = self.segment_markers_local(segment)
        return local + np.array([0.0, 0.0, self.segments[segment].center_height_mm])

    def all_markers(self) -> np.ndarray:
        """``(n_segments, n_markers, 3)`` reference marker positions (mm), graft frame."""
        return np.stack([self.segment_markers(i) for i in range(len(self.segments))])

    def segment_centers(self) -> np.ndarray:
        """``(n_segments, 3)`` segment centres (mm) in the graft frame (on the axis)."""
        return np.array([[0.0, 0.0, s.center_height_mm] for s in self.segments])

    def locate_heights(self, z_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which part of the graft each height belongs to.

        Args:
            z_mm: ``(N,)`` heights in the graft frame (mm).

        Returns:
            ``owner (N,) int``: the segment index (>= 0) whose span holds the height (the
            distal margin belongs to segment 0, the proximal margin to the last), or
            ``-(g + 1)`` inside gap ``g`` (between segments g and g + 1); and
            ``fraction (N,)``: the position across the gap (0 at segment g's proximal
            edge, 1 at segment g + 1's distal edge), 0 for segment heights.
        """
        z = np.asarray(z_mm, dtype=float)
        segs = self.segments
        owner = np.zeros(z.shape, dtype=np.int64)
        frac = np.zeros(z.shape)
        for g in range(len(segs) - 1):
            lo, hi = segs[g].top_mm, segs[g + 1].bottom_mm
            owner[z >= hi] = g + 1
            inside = (z > lo) & (z < hi)
            owner[inside] = -(g + 1)
            frac[inside] = (z[inside] - lo) / (hi - lo)
        return owner, frac

    def to_summary(self) -> dict[str, Any]:
        """The ``design show --json`` document (DESIGN.md contract), graft frame, mm."""
        markers = self.all_markers()
        return {
            "name": self.name,
            "height_mm": self.height_mm,
            "segments": [
                {
                    "index": seg.index,
                    "center_mm": [0.0, 0.0, seg.center_height_mm],
                    "height_mm": seg.height_mm,
                    "radius_distal_mm": seg.radius_distal_mm,
                    "radius_proximal_mm": seg.radius_proximal_mm,
                    "markers": [
                        {
                            "type": m.type,
                            "shape": m.shape,
                            "position_mm": markers[seg.index, j].tolist(),
                        }
                        for j, m in enumerate(self.markers)
                    ],
                }
                for seg in self.segments
            ],
            "gaps_mm": list(self.gaps_mm),
            "marker_shapes": [
                {"type": m.type, "shape": m.shape, "size_mm": list(self.marker_shape_size(j))}
                for j, m in enumerate(self.markers)
            ],
            "shape_coded": self.shape_coded,
            "fenestrations": [_hole_summary(h) for h in self.fenestrations],
            "scallops": [_hole_summary(h) for h in self.scallops],
        }

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dict(cls, data: Any, source: str = "<dict>") -> Design:
        """Validate a parsed YAML document and build the design (raises DesignError)."""
        return _parse_design(data, source)


def _hole_summary(h: EllipticHole) -> dict[str, Any]:
    out: dict[str, Any] = {
        "name": h.name,
        "angle_deg": math.degrees(h.center_angle_rad),
        "center_height_mm": h.center_height_mm,
        "width_mm": 2.0 * h.semi_width_mm,
    }
    if h.kind == "scallop":
        out["depth_mm"] = h.semi_height_mm
    else:
        out["height_mm"] = 2.0 * h.semi_height_mm
    return out


def load_design(path: str | Path) -> Design:
    """Load and validate a design YAML file (raises DesignError naming the file)."""
    data = read_yaml(path, DesignError, "design")
    return Design.from_dict(data, source=str(path))


# ---------------------------------------------------------------------- parsing helpers
class _Node:
    """A mapping being read, with its field path, for messages that name the field."""

    def __init__(self, data: Any, path: str, source: str) -> None:
        self.source = source
        self.path = path
        if not isinstance(data, Mapping):
            raise self.error(f"must be a mapping, got {type(data).__name__} {quote(data)}")
        self.data = data
        self.used: set[str] = set()

    def field_path(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def where(self, key: str | None = None) -> str:
        """``source: field.path`` of ``key`` (or of this mapping), the start of a message."""
        where = self.field_path(key) if key is not None else (self.path or "<top level>")
        return f"{self.source}: {where}"

    def error(self, message: str, key: str | None = None) -> DesignError:
        return DesignError(f"{self.where(key)}: {message}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is not ...:
                return default
            raise self.error("required field is missing", key)
        return self.data[key]

    def number(self, key: str, limit: str, default: Any = ...) -> float:
        """The number ``key`` within ``LIMITS[limit]`` (raises DesignError)."""
        return _check_number(self, key, self.raw(key, default), limit)

    def integer(self, key: str, limit: str, default: Any = ...) -> int:
        """The integer ``key`` within ``LIMITS[limit]`` (raises DesignError)."""
        return fields.integer(self.raw(key, default), self.where(key), DesignError, LIMITS[limit])

    def name(self, key: str) -> str:
        """The name ``key``: a ROS topic token and file name (:func:`fields.name`)."""
        return fields.name(self.raw(key), self.where(key), DesignError)

    def child(self, key: str) -> _Node:
        return _Node(self.raw(key), self.field_path(key), self.source)

    def children(self, key: str, limit: str, default: Any = ...) -> list[_Node]:
        """The mappings of the list ``key``, its length checked against ``LIMITS[limit]``."""
        value = self.raw(key, default)
        if not isinstance(value, list):
            raise self.error(f"must be a list, got {quote(value)}", key)
        fields.count(value, self.where(key), DesignError, LIMITS[limit])
        return [_Node(v, f"{self.field_path(key)}[{i}]", self.source) for i, v in enumerate(value)]

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used, key=str)
        if unknown:
            raise self.error(
                f"unknown key {quote(unknown[0])} (allowed: {', '.join(sorted(self.used))})",
                None,
            )


def _check_number(node: _Node, key: str, value: Any, limit: str) -> float:
    """``value`` (of ``key`` in ``node``) as a finite float within ``LIMITS[limit]``."""
    return fields.number(value, node.where(key), DesignError, LIMITS[limit])


_SEGMENT_KEYS = ("height_mm", "radius_distal_mm", "radius_proximal_mm", "sine_cycles", "vertices")


def _parse_segments(top: _Node) -> list[dict[str, Any]]:
    defaults_node = top.child("segment_defaults") if top.has("segment_defaults") else None
    defaults: dict[str, Any] = {}
    if defaults_node is not None:
        for key in _SEGMENT_KEYS:
            if defaults_node.has(key):
                defaults[key] = defaults_node.raw(key)
        defaults_node.finish()
    nodes = top.children("segments", "design.segments")
    if len(nodes) < 1:
        raise top.error("needs at least one stent segment, got []", "segments")
    out = []
    for node in nodes:
        values: dict[str, Any] = {}
        for key in _SEGMENT_KEYS:
            if node.has(key):
                raw, where = node.raw(key), node
            elif key in defaults:
                raw, where = defaults[key], defaults_node
            else:
                raw, where = node.raw(key), node  # raises "missing"
            if key in ("sine_cycles", "vertices"):
                bound = LIMITS[f"design.{key}"]
                values[key] = fields.integer(raw, where.where(key), DesignError, bound)
            else:
                limit = "design.height_mm" if key == "height_mm" else "design.radius_mm"
                values[key] = _check_number(where, key, raw, limit)
        if values["vertices"] < 4 * values["sine_cycles"]:
            raise node.error(
                f"must be >= 4 * sine_cycles = {4 * values['sine_cycles']} to draw the sine "
                f"wave, got {values['vertices']}",
                "vertices",
            )
        node.finish()
        out.append(values)
    return out


def _parse_radius_profile(graft: _Node, height_mm: float) -> np.ndarray | None:
    if not graft.has("radius_mm"):
        return None
    value = graft.raw("radius_mm")
    key = "radius_mm"
    if not isinstance(value, list):
        r = _check_number(graft, key, value, "design.radius_mm")
        return np.array([[0.0, r], [height_mm, r]])
    fields.count(value, graft.where(key), DesignError, LIMITS["design.graft_knots"])
    if len(value) < 2:
        raise graft.error(f"needs >= 2 [height_mm, radius_mm] knots, got {quote(value)}", key)
    knots = []
    for i, pair in enumerate(value):
        where = f"{key}[{i}]"
        if not isinstance(pair, list) or len(pair) != 2:
            raise graft.error(f"must be a [height_mm, radius_mm] pair, got {quote(pair)}", where)
        z = _check_number(graft, f"{where}[0]", pair[0], "design.knot_height_mm")
        r = _check_number(graft, f"{where}[1]", pair[1], "design.radius_mm")
        knots.append((z, r))
    arr = np.array(knots)
    if np.any(np.diff(arr[:, 0]) <= 0.0):
        raise graft.error(f"knot heights must increase strictly, got {arr[:, 0].tolist()}", key)
    if abs(arr[0, 0]) > 1e-9 or abs(arr[-1, 0] - height_mm) > 1e-9:
        raise graft.error(
            f"knots must span the graft from 0 to its height {height_mm:g} mm, "
            f"got {arr[0, 0]:g} .. {arr[-1, 0]:g}",
            key,
        )
    return arr


def _derived_radius_profile(segments: Sequence[StentSegment], height_mm: float) -> np.ndarray:
    """Graft radius following the stents: r_n..r_x across each segment, linear in gaps."""
    knots = [(0.0, segments[0].radius_distal_mm)]
    for seg in segments:
        knots.append((seg.bottom_mm, seg.radius_distal_mm))
        knots.append((seg.top_mm, seg.radius_proximal_mm))
    knots.append((height_mm, segments[-1].radius_proximal_mm))
    arr = np.array(knots)
    keep = np.concatenate([[True], np.diff(arr[:, 0]) > 1e-12])
    return arr[keep]


def _parse_hole(node: _Node, kind: str, height_mm: float, radius_at: Any) -> EllipticHole:
    name = node.name("name")
    angle = math.radians(node.number("angle_deg", "design.angle_deg"))
    if kind == "fenestration":
        center = node.number("center_height_mm", "design.center_height_mm")
        if node.has("diameter_mm"):
            if node.has("width_mm") or node.has("height_mm"):
                raise node.error(
                    "give either diameter_mm or width_mm and height_mm, not both",
                    "diameter_mm",
                )
            width = height = node.number("diameter_mm", "design.hole_size_mm")
            width_key = "diameter_mm"
        elif node.has("width_mm") or node.has("height_mm"):
            width = node.number("width_mm", "design.hole_size_mm")
            height = node.number("height_mm", "design.hole_size_mm")
            width_key = "width_mm"
        else:
            raise node.error("needs diameter_mm, or width_mm and height_mm", "diameter_mm")
        hole = EllipticHole(name, kind, angle, center, width / 2.0, height / 2.0)
        if center - height / 2.0 <= 0.0 or center + height / 2.0 >= height_mm:
            raise node.error(
                f"fenestration spans {center - height / 2:g} .. {center + height / 2:g} mm, "
                f"outside the graft (0 .. {height_mm:g} mm)",
                "center_height_mm",
            )
        circumference_z = center
    else:
        width = node.number("width_mm", "design.hole_size_mm")
        depth = node.number("depth_mm", "design.hole_size_mm")
        if depth >= height_mm:
            raise node.error(
                f"scallop depth {depth:g} mm reaches past the graft's distal end "
                f"(graft height {height_mm:g} mm)",
                "depth_mm",
            )
        hole = EllipticHole(name, kind, angle, height_mm, width / 2.0, depth)
        width_key, circumference_z = "width_mm", height_mm
    node.finish()
    circumference = 2.0 * math.pi * float(radius_at(circumference_z))
    if width >= 0.5 * circumference:
        raise node.error(
            f"{kind} width {width:g} mm is more than half the graft circumference "
            f"({circumference:.3g} mm) at its height",
            width_key,
        )
    return hole


def _holes_overlap(a: EllipticHole, b: EllipticHole, radius_at: Any) -> bool:
    """Whether two holes overlap (or touch), tested on dense edge samples of each."""
    for first, second in ((a, b), (b, a)):
        edge = first.boundary(1440)
        z = first.center_height_mm + edge[:, 1]
        r = radius_at(z)
        theta = first.center_angle_rad + edge[:, 0] / r
        s, w = second.unrolled(z, theta, r)
        if np.any(second.rho(s, w) <= 1.0 + 1e-9):
            return True
    # One entirely inside the other: its centre is inside.
    s, w = b.unrolled(a.center_height_mm, a.center_angle_rad, radius_at(a.center_height_mm))
    return bool(b.contains(s, w))


def _parse_markers(top: _Node) -> list[MarkerSpec]:
    nodes = top.children("markers", "design.markers")
    if len(nodes) < 4:
        raise top.error(
            f"needs at least 4 markers per segment for RPnP (5 recommended), got {len(nodes)}",
            "markers",
        )
    markers = []
    for node in nodes:
        mtype = node.integer("type", "design.marker_type")
        angle = math.radians(node.number("angle_deg", "design.angle_deg"))
        h = node.number("height_mm", "design.marker_height_mm")
        shape = _parse_shape(node)
        size = _parse_shape_size(node) if node.raw("size_mm", None) is not None else None
        node.finish()
        markers.append(MarkerSpec(mtype, angle, h, shape, size))
    types = [m.type for m in markers]
    if sorted(types) != list(range(len(markers))):
        raise top.error(
            f"marker types must be 0 .. {len(markers) - 1}, each once, got {types}", "markers"
        )
    return sorted(markers, key=lambda m: m.type)


def _parse_shape(node: _Node) -> str:
    """A marker's ``shape``: one of ``MARKER_SHAPES`` (default ``"bar"``)."""
    value = node.raw("shape", "bar")
    if not isinstance(value, str) or value not in MARKER_SHAPES:
        raise node.error(
            f"unknown marker shape {quote(value)} (allowed: {', '.join(MARKER_SHAPES)})",
            "shape",
        )
    return value


def _parse_shape_size(node: _Node) -> tuple[float, float, float]:
    """A marker's ``size_mm``: ``[axial, circumferential, radial]``, mm, each > 0."""
    raw = node.raw("size_mm")
    if not isinstance(raw, list) or len(raw) != 3:
        raise node.error(
            f"must be [axial, circumferential, radial] in mm, got {quote(raw)}", "size_mm"
        )
    return tuple(  # type: ignore[return-value]
        _check_number(node, f"size_mm[{i}]", v, "design.marker_size_mm") for i, v in enumerate(raw)
    )


def _parse_gaps(top: _Node, n: int) -> list[float]:
    """``gaps_mm``: one number for every gap, or a list of ``n - 1`` positive gaps (mm)."""
    gaps_raw = top.raw("gaps_mm", [] if n == 1 else ...)
    if isinstance(gaps_raw, (int, float)) and not isinstance(gaps_raw, bool):
        gaps_raw = [gaps_raw] * (n - 1)
    if not isinstance(gaps_raw, list) or len(gaps_raw) != n - 1:
        raise top.error(
            f"must be one number or a list of n_segments - 1 = {n - 1} gaps, got {quote(gaps_raw)}",
            "gaps_mm",
        )
    return [_check_number(top, f"gaps_mm[{i}]", g, "design.gap_mm") for i, g in enumerate(gaps_raw)]


def _stack_segments(
    seg_values: list[dict[str, Any]], gaps: list[float], distal_margin: float
) -> list[StentSegment]:
    """The segments stacked from the distal end: margin, segment, gap, segment, ... (mm)."""
    n = len(seg_values)
    segments = []
    z = distal_margin
    for i, values in enumerate(seg_values):
        segments.append(
            StentSegment(
                index=i,
                height_mm=values["height_mm"],
                radius_distal_mm=values["radius_distal_mm"],
                radius_proximal_mm=values["radius_proximal_mm"],
                sine_cycles=values["sine_cycles"],
                vertices=values["vertices"],
                center_height_mm=z + values["height_mm"] / 2.0,
            )
        )
        z += values["height_mm"] + (gaps[i] if i < n - 1 else 0.0)
    return segments


def _check_graft_height(height_mm: float, source: str) -> None:
    """The graft's total height (margins, stents and gaps) within ``design.graft_height_mm``."""
    bound = LIMITS["design.graft_height_mm"]
    if bound.above_high(height_mm):
        raise limit_error(DesignError)(
            f"{source}: segments: the graft is {height_mm:g} mm high (margins, stents and "
            f"gaps), more than the limit of {bound.describe()} ({bound.why})"
        )


def _check_stents_fit_graft(segments: list[StentSegment], radius_at: Any, source: str) -> None:
    """Each stent's radius within :data:`MAX_STENT_GRAFT_RADIUS_MISMATCH_MM` of the graft's."""
    for seg in segments:
        zl = np.linspace(-seg.height_mm / 2.0, seg.height_mm / 2.0, 33)
        mismatch = np.max(np.abs(seg.stent_radius(zl) - radius_at(seg.center_height_mm + zl)))
        if mismatch > MAX_STENT_GRAFT_RADIUS_MISMATCH_MM:
            raise DesignError(
                f"{source}: segments[{seg.index}]: stent radius differs from the graft radius "
                f"by up to {mismatch:.3g} mm (> {MAX_STENT_GRAFT_RADIUS_MISMATCH_MM} mm); "
                "check radius_distal_mm / radius_proximal_mm against graft.radius_mm"
            )


def _check_holes(
    fens: list[EllipticHole], scallops: list[EllipticHole], radius_at: Any, source: str
) -> None:
    """Hole names unique across fenestrations and scallops, and no two holes overlapping."""
    holes = [("fenestrations", i, h) for i, h in enumerate(fens)] + [
        ("scallops", i, h) for i, h in enumerate(scallops)
    ]
    names = [h.name for _, _, h in holes]
    for key, i, h in holes:
        if names.count(h.name) > 1:
            raise DesignError(f"{source}: {key}[{i}].name: duplicate hole name {quote(h.name)}")
    for a_idx in range(len(holes)):
        for b_idx in range(a_idx + 1, len(holes)):
            ka, ia, ha = holes[a_idx]
            kb, ib, hb = holes[b_idx]
            if _holes_overlap(ha, hb, radius_at):
                raise DesignError(
                    f"{source}: {kb}[{ib}]: {quote(hb.name)} overlaps {ka}[{ia}] {quote(ha.name)}"
                )


def _parse_marker_size(top: _Node) -> tuple[float, float, float]:
    """``marker_size_mm``: ``[axial_length, width, thickness]``, mm, each > 0."""
    size_raw = top.raw("marker_size_mm", [3.0, 1.0, 0.5])
    if not isinstance(size_raw, list) or len(size_raw) != 3:
        raise top.error(
            f"must be [axial_length, width, thickness] in mm, got {quote(size_raw)}",
            "marker_size_mm",
        )
    return tuple(  # type: ignore[return-value]
        _check_number(top, f"marker_size_mm[{i}]", v, "design.marker_size_mm")
        for i, v in enumerate(size_raw)
    )


def _parse_design(data: Any, source: str) -> Design:
    design_source, source = source, source_name(source)
    top = _Node(data, "", source)
    name = top.name("name")
    description = fields.text(
        top.raw("description", ""),
        top.where("description"),
        DesignError,
        int(LIMITS["design.description_chars"].high),
    )
    seg_values = _parse_segments(top)
    gaps = _parse_gaps(top, len(seg_values))

    graft = top.child("graft") if top.has("graft") else _Node({}, "graft", source)
    distal_margin = graft.number("distal_margin_mm", "design.margin_mm", 0.0)
    proximal_margin = graft.number("proximal_margin_mm", "design.margin_mm", 0.0)
    segments = _stack_segments(seg_values, gaps, distal_margin)
    height = segments[-1].top_mm + proximal_margin
    _check_graft_height(height, source)

    knots = _parse_radius_profile(graft, height)
    graft.finish()
    if knots is None:
        knots = _derived_radius_profile(segments, height)

    def radius_at(zq: Any) -> np.ndarray:
        return np.interp(np.asarray(zq, float), knots[:, 0], knots[:, 1])

    _check_stents_fit_graft(segments, radius_at, source)
    fens = [
        _parse_hole(nd, "fenestration", height, radius_at)
        for nd in top.children("fenestrations", "design.fenestrations", [])
    ]
    scallops = [
        _parse_hole(nd, "scallop", height, radius_at)
        for nd in top.children("scallops", "design.scallops", [])
    ]
    _check_holes(fens, scallops, radius_at, source)

    markers = _parse_markers(top)
    marker_size = _parse_marker_size(top)
    wire = top.number("stent_wire_diameter_mm", "design.wire_diameter_mm", 0.4)
    top.finish()

    design = Design(
        name=name,
        description=description,
        segments=tuple(segments),
        gaps_mm=tuple(gaps),
        distal_margin_mm=distal_margin,
        proximal_margin_mm=proximal_margin,
        radius_knots_mm=knots,
        fenestrations=tuple(fens),
        scallops=tuple(scallops),
        markers=tuple(markers),
        marker_size_mm=marker_size,
        stent_wire_diameter_mm=wire,
        source=design_source,
    )
    _validate_markers(design)
    return design


def _validate_markers(design: Design) -> None:
    source = source_name(design.source)
    for seg in design.segments:
        for j, m in enumerate(design.markers):
            if abs(m.height_mm) > seg.height_mm / 2.0:
                raise DesignError(
                    f"{source}: markers[{j}].height_mm: marker type {m.type} at "
                    f"{m.height_mm:g} mm from the segment centre is outside segments"
                    f"[{seg.index}] (height {seg.height_mm:g} mm, so |h| <= "
                    f"{seg.height_mm / 2:g} mm)"
                )
        pts = design.segment_markers(seg.index)
        r = np.hypot(pts[:, 0], pts[:, 1])
        theta = np.arctan2(pts[:, 1], pts[:, 0])
        for j, m in enumerate(design.markers):
            for hole in design.holes:
                s, w = hole.unrolled(pts[j, 2], theta[j], r[j])
                if hole.contains(s, w):
                    raise DesignError(
                        f"{source}: markers[{j}]: marker type {m.type} on segments"
                        f"[{seg.index}] lies inside {hole.kind} {hole.name!r}"
                    )
        dist = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
        dist[np.diag_indices(len(pts))] = np.inf
        i, k = np.unravel_index(np.argmin(dist), dist.shape)
        if dist[i, k] < MIN_MARKER_SEPARATION_MM:
            a, b = sorted((int(i), int(k)))
            raise DesignError(
                f"{source}: markers[{b}]: duplicate marker: type {design.markers[b].type} is "
                f"{dist[i, k]:.3g} mm from type {design.markers[a].type} on segments"
                f"[{seg.index}] (minimum {MIN_MARKER_SEPARATION_MM} mm)"
            )
        centred = pts - pts.mean(axis=0)
        spread = np.linalg.svd(centred, compute_uv=False)[-1] / math.sqrt(len(pts))
        if spread < MIN_MARKER_NONPLANARITY_MM:
            raise DesignError(
                f"{source}: markers: the marker pattern is (nearly) coplanar on segments"
                f"[{seg.index}]: RMS distance from the best-fit plane {spread:.3g} mm "
                f"(minimum {MIN_MARKER_NONPLANARITY_MM} mm); RPnP needs non-coplanar markers"
            )
