"""The one table of input limits: sizes, nesting, counts and magnitudes of every input.

Every file and document the package reads (design and C-arm YAML, the markers JSON, any
other JSON, image files) is checked against these bounds before the work or the
allocation it would ask for; ``docs/design-format.md`` ("Limits") lists the same table
with the reason for each value, and ``test/io/test_limits.py`` checks that the two agree.

A value outside a bound raises a :class:`~stent_instantiation.errors.LimitError` that is
also the error type of the input's kind (:func:`limit_error`: a design's is both a
``DesignError`` and a ``LimitError``), so callers that catch ``DesignError`` still do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from stent_instantiation.errors import (
    CArmError,
    DesignError,
    DetectionError,
    LimitError,
    StentInstantiationError,
)

KIB = 1024
MIB = 1024 * KIB


@dataclass(frozen=True)
class Bound:
    """A closed (or left-open) interval of allowed values, with its unit and its reason.

    Attributes:
        low: smallest allowed value (None: no lower bound).
        high: largest allowed value (None: no upper bound).
        unit: the unit of the value as written in messages and docs (``"mm"``, ``""``).
        why: one phrase, the reason for the bound (the docs' "why" column).
        low_exclusive: the value must be strictly greater than ``low``.
    """

    low: float | None
    high: float | None
    unit: str
    why: str
    low_exclusive: bool = False

    def describe(self) -> str:
        """The interval as text, e.g. ``"(0, 200] mm"`` or ``"<= 1048576 bytes"``."""
        unit = f" {self.unit}" if self.unit else ""
        if self.low is None:
            return f"<= {_g(self.high)}{unit}"
        if self.high is None:
            return f"{'>' if self.low_exclusive else '>='} {_g(self.low)}{unit}"
        left = "(" if self.low_exclusive else "["
        return f"{left}{_g(self.low)}, {_g(self.high)}]{unit}"

    def below_low(self, value: float) -> bool:
        """Whether ``value`` is under the lower bound (a sign or zero error, not a limit)."""
        if self.low is None:
            return False
        return value <= self.low if self.low_exclusive else value < self.low

    def above_high(self, value: float) -> bool:
        """Whether ``value`` is over the upper bound."""
        return self.high is not None and value > self.high

    def problem(self, value: float) -> str | None:
        """What is wrong with ``value`` (``"must be > 0"``, ``"must be within ..."``), or None.

        A negative value (or 0 where 0 is not allowed) under a lower bound >= 0 reads
        ``must be > 0`` / ``must be >= 0``, the way every sign error of the package reads;
        any other violation names the interval.
        """
        if not (isinstance(value, int) or math.isfinite(value)):
            return "must be finite"
        if self.low is not None and self.low >= 0 and value <= 0 and self.below_low(value):
            zero_allowed = self.low == 0 and not self.low_exclusive
            return "must be >= 0" if zero_allowed else "must be > 0"
        if self.below_low(value) or self.above_high(value):
            return f"must be within {self.describe()} ({self.why})"
        return None


def _g(x: float | None) -> str:
    """A bound's value as the docs write it (integers without a decimal point)."""
    if x is None:
        return ""
    if float(x).is_integer() and abs(x) < 1e16:
        return str(int(x))
    return f"{x:g}"


def _count(high: int, why: str, low: int | None = None) -> Bound:
    return Bound(low, high, "", why)


def _mm(low: float, high: float, why: str, low_exclusive: bool = True) -> Bound:
    return Bound(low, high, "mm", why, low_exclusive)


#: The one table of input limits (key -> bound). ``docs/design-format.md`` ("Limits")
#: lists every row with its value; keys are ``<input>.<field>``.
LIMITS: dict[str, Bound] = {
    # ---------------------------------------------------------------- files and documents
    "yaml.file_bytes": Bound(
        None, 1 * MIB, "bytes", "the largest shipped design is ~3 KB; read before parsing"
    ),
    "yaml.depth": _count(32, "the design schema is 4 levels deep; no recursion in the parser"),
    "yaml.nodes": _count(
        20_000,
        "aliases expanded, counted before the document is built; the largest valid "
        "design, every count at its limit, has ~4500",
    ),
    "yaml.integer_digits": _count(100, "longer literals are refused before conversion"),
    "json.file_bytes": Bound(
        None, 16 * MIB, "bytes", "4096 detections are ~0.6 MB; read before parsing"
    ),
    "json.depth": _count(32, "every JSON contract is at most 5 levels deep"),
    "json.integer_digits": _count(100, "longer literals are refused before conversion"),
    "text.message_value_chars": _count(60, "values quoted in error messages are cut to this"),
    # ---------------------------------------------------------------- images
    "image.file_bytes": Bound(
        None, 300 * MIB, "bytes", "an uncompressed float32 8192 x 8192 TIFF is 256 MiB"
    ),
    "image.side_px": Bound(
        1, 8192, "px", "16x the paper's 512 px frames; read from the header before decoding"
    ),
    # ---------------------------------------------------------------- design
    "design.name_chars": _count(63, "a ROS topic token and a file name"),
    "design.description_chars": _count(2000, "free text, one paragraph"),
    "design.segments": _count(64, "the longest grafts have ~12 stents", low=1),
    "design.markers": _count(32, "the paper sews 5 markers per stent", low=4),
    "design.fenestrations": _count(16, "commercial grafts have at most 4-5 holes"),
    "design.scallops": _count(8, "one or two at the proximal edge"),
    "design.graft_knots": _count(1024, "a piecewise-linear radius profile"),
    "design.height_mm": _mm(0, 200, "a stent's height h'; real ones are 5-30 mm"),
    "design.radius_mm": _mm(0, 50, "aortic grafts are at most ~46 mm in diameter"),
    "design.gap_mm": _mm(0, 200, "fabric between two stents"),
    "design.margin_mm": _mm(0, 200, "fabric beyond the first or last stent", low_exclusive=False),
    "design.graft_height_mm": _mm(0, 1000, "the longest grafts are ~300 mm"),
    "design.sine_cycles": _count(64, "N_s apices per edge; real stents have 4-8", low=1),
    "design.vertices": _count(100_000, "N_v wire vertices, mesh size grows with it", low=4),
    "design.knot_height_mm": _mm(0, 1000, "a radius knot's height", low_exclusive=False),
    "design.center_height_mm": _mm(0, 1000, "a fenestration's centre height"),
    "design.angle_deg": Bound(-360, 360, "deg", "an angle around the graft axis"),
    "design.marker_type": _count(31, "types 0 .. n-1 of at most 32 markers", low=0),
    "design.marker_height_mm": _mm(-100, 100, "from the segment centre", low_exclusive=False),
    "design.hole_size_mm": _mm(0, 200, "a fenestration's or scallop's width, height, depth"),
    "design.marker_size_mm": _mm(0, 20, "a marker solid; real markers are 1-5 mm"),
    "design.wire_diameter_mm": _mm(0, 5, "stent wire; real wire is 0.2-0.6 mm"),
    # ---------------------------------------------------------------- C-arm
    "carm.source_to_detector_mm": _mm(
        100, 5000, "SID; C-arms have 800-1300 mm, a value in m or cm is refused", False
    ),
    "carm.source_to_isocenter_mm": _mm(0, 5000, "SOD, also < SID"),
    "carm.pixel_spacing_mm": Bound(
        1e-4,
        1e3,
        "mm",
        "keeps f_px finite; the detector itself names a unit mistake, m or um",
    ),
    "carm.image_size_px": Bound(1, 8192, "px", "the image bound above"),
    "carm.name_chars": _count(256, "free text"),
    # ---------------------------------------------------------------- markers JSON
    "markers.count": _count(4096, "twice the largest design's 64 x 32 markers"),
    "markers.uv_px": Bound(-0.5, 8191.5, "px", "a centre on an image within the image bound"),
    "markers.label": _count(63, "segment < 64 and type < 32, the design limits", low=0),
    "markers.score_area": Bound(-1e9, 1e9, "", "detector outputs, accepted and ignored"),
}


#: Error kind -> the subclass that is also a LimitError (:func:`limit_error`).
_LIMIT_ERRORS: dict[type[StentInstantiationError], type[StentInstantiationError]] = {}


class DesignLimitError(DesignError, LimitError):
    """A design exceeds a limit of :data:`LIMITS`."""


class CArmLimitError(CArmError, LimitError):
    """A C-arm file exceeds a limit of :data:`LIMITS`."""


class DetectionLimitError(DetectionError, LimitError):
    """An image file exceeds a limit of :data:`LIMITS` (its size, its declared dimensions)."""


for _cls in (DesignLimitError, CArmLimitError, DetectionLimitError):
    _LIMIT_ERRORS[_cls.__mro__[1]] = _cls


def limit_error(kind: type[StentInstantiationError]) -> type[StentInstantiationError]:
    """The error to raise for an input of error type ``kind`` that exceeds a limit.

    Both ``kind`` and :class:`~stent_instantiation.errors.LimitError` (made once per
    kind and kept, for kinds other than designs, C-arms and images).
    """
    if issubclass(kind, LimitError):
        return kind
    if issubclass(LimitError, kind):  # StentInstantiationError, ValueError
        return LimitError
    cls = _LIMIT_ERRORS.get(kind)
    if cls is None:
        name = kind.__name__.removesuffix("Error") + "LimitError"
        cls = type(name, (kind, LimitError), {"__doc__": f"{kind.__doc__} (over a limit)"})
        _LIMIT_ERRORS[kind] = cls
    return cls


def limits_markdown() -> str:
    """:data:`LIMITS` as the Markdown table of ``docs/design-format.md`` ("Limits")."""
    rows = ["| limit | allowed | why |", "|---|---|---|"]
    rows += [f"| `{key}` | {b.describe()} | {b.why} |" for key, b in LIMITS.items()]
    return "\n".join(rows) + "\n"
