"""``sensor_msgs/PointCloud2`` ↔ 2D marker detections (``/stent/markers_2d``).

One point per detected marker, with the fields (:data:`MARKER_FIELDS`)

============ ========== ===============================================================
field        datatype   meaning
============ ========== ===============================================================
``u``        FLOAT32    column of the marker centre, pixels (``0`` = centre of the
                        top-left pixel)
``v``        FLOAT32    row of the marker centre, pixels
``segment``  INT32      stent segment index, ``-1`` unknown / unclassified
``type``     INT32      marker type within the segment, ``-1`` unknown
``score``    FLOAT32    detection confidence (NaN: none given)
``shape_pK`` FLOAT32    optional, ``K = 0, 1, ...``: the probability that the detection
                        has marker shape ``K`` (shape-coded designs; the detector's
                        ``Detections.shape_probs`` row), written only when given
============ ========== ===============================================================

A cloud with ``shape_p0 .. shape_p{K-1}`` carries ``(N, K)`` shape probabilities
(:attr:`MarkerDetections.shape_probs`); a cloud without them (every older message) reads
as ``shape_probs = None``.

Written clouds are unorganised (``height = 1``, ``width = N``), packed (``point_step =
20``, ``row_step = 20 N``), little-endian (``is_bigendian = False``) and dense
(``is_dense = True``: every ``u``, ``v`` is finite; a NaN ``score`` only means "no score").
The fields and the buffer are built here (there is no ``sensor_msgs_py``).

Reading accepts what other tools send: any field order and offsets, extra fields and
padding (``point_step`` larger than the fields), row padding (``row_step``), organised
clouds (``height > 1``, read row by row) and big-endian data. ``u``, ``v`` and ``score``
may be FLOAT32 or FLOAT64; ``segment`` and ``type`` any integer datatype (INT8 .. UINT32).
A field ``count`` must be 1 (0 is read as 1, as older tools write it). Missing or
mistyped fields and inconsistent layouts raise :class:`PointCloudConversionError`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from msg_adapters.errors import PointCloudConversionError
from msg_adapters.frames import XRAY_SOURCE_FRAME
from msg_adapters.header import StampLike, make_header

MARKER_FIELDS: tuple[tuple[str, int], ...] = (
    ("u", PointField.FLOAT32),
    ("v", PointField.FLOAT32),
    ("segment", PointField.INT32),
    ("type", PointField.INT32),
    ("score", PointField.FLOAT32),
)
"""The fields written by :func:`markers_to_cloud`, in order (name, PointField datatype)."""

UNKNOWN = -1
"""``segment`` / ``type`` value of an unclassified marker."""

SHAPE_FIELD_PREFIX = "shape_p"
"""Name prefix of the optional shape-probability fields (``shape_p0``, ``shape_p1``, ...)."""

MAX_SHAPES = 16
"""The most shape-probability fields written or read."""

POINTFIELD_DTYPES: dict[int, np.dtype] = {
    PointField.INT8: np.dtype(np.int8),
    PointField.UINT8: np.dtype(np.uint8),
    PointField.INT16: np.dtype(np.int16),
    PointField.UINT16: np.dtype(np.uint16),
    PointField.INT32: np.dtype(np.int32),
    PointField.UINT32: np.dtype(np.uint32),
    PointField.FLOAT32: np.dtype(np.float32),
    PointField.FLOAT64: np.dtype(np.float64),
}
"""``PointField`` datatype constant → NumPy dtype (native order)."""

_FLOAT_TYPES = (PointField.FLOAT32, PointField.FLOAT64)
_INT_TYPES = (
    PointField.INT8,
    PointField.UINT8,
    PointField.INT16,
    PointField.UINT16,
    PointField.INT32,
    PointField.UINT32,
)
_ACCEPTED = {"u": _FLOAT_TYPES, "v": _FLOAT_TYPES, "score": _FLOAT_TYPES}
_ACCEPTED.update({"segment": _INT_TYPES, "type": _INT_TYPES})
_TYPE_NAMES = {
    value: name
    for name, value in vars(PointField).items()
    if name.isupper() and isinstance(value, int)
}
_WRITE_DTYPE = np.dtype(
    {
        "names": [name for name, _ in MARKER_FIELDS],
        "formats": ["<f4", "<f4", "<i4", "<i4", "<f4"],
        "offsets": [0, 4, 8, 12, 16],
        "itemsize": 20,
    }
)


def _write_dtype(shapes: int) -> np.dtype:
    """The packed little-endian point layout with ``shapes`` shape-probability fields."""
    if not shapes:
        return _WRITE_DTYPE
    names = [name for name, _ in MARKER_FIELDS] + [
        f"{SHAPE_FIELD_PREFIX}{j}" for j in range(shapes)
    ]
    return np.dtype(
        {
            "names": names,
            "formats": ["<f4", "<f4", "<i4", "<i4", "<f4"] + ["<f4"] * shapes,
            "offsets": [0, 4, 8, 12, 16] + [20 + 4 * j for j in range(shapes)],
            "itemsize": 20 + 4 * shapes,
        }
    )


@dataclass(frozen=True, eq=False)
class MarkerDetections:
    """2D marker detections of one image (``N`` markers; pixels, no mm/m conversion).

    Attributes:
        uv: ``(N, 2)`` float64 pixel centres ``[u, v]`` (column, row).
        segment: ``(N,)`` int64 segment index, :data:`UNKNOWN` (-1) if unclassified.
        type: ``(N,)`` int64 marker type, :data:`UNKNOWN` (-1) if unclassified.
        score: ``(N,)`` float64 confidence, NaN where none is given.
        shape_probs: ``(N, K)`` float64 per-detection marker-shape probabilities, or
            None (no shape-coded detector).

    ``segment``, ``type`` and ``score`` may be given as ``None`` (all unknown / NaN).
    The arrays are converted and validated on construction; values must fit an int32 and,
    for ``uv``, be finite.
    """

    uv: np.ndarray
    segment: np.ndarray | None = None
    type: np.ndarray | None = None
    score: np.ndarray | None = None
    shape_probs: np.ndarray | None = None

    def __post_init__(self) -> None:
        uv = np.asarray(self.uv, dtype=np.float64)
        if uv.size == 0:
            uv = uv.reshape(0, 2)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise PointCloudConversionError(f"uv: expected shape (N, 2), got {uv.shape}")
        if not np.all(np.isfinite(uv)):
            raise PointCloudConversionError("uv: marker centres must be finite")
        n = len(uv)
        object.__setattr__(self, "uv", uv)
        for name in ("segment", "type"):
            value = getattr(self, name)
            arr = np.full(n, UNKNOWN, np.int64) if value is None else np.asarray(value)
            if arr.shape != (n,) or (arr.size and arr.dtype.kind not in "iu"):
                raise PointCloudConversionError(
                    f"{name}: expected a ({n},) integer array, got {arr.dtype} {arr.shape}"
                )
            arr = arr.astype(np.int64)
            if arr.size and (arr.min() < -(2**31) or arr.max() > 2**31 - 1):
                raise PointCloudConversionError(f"{name}: values do not fit an int32")
            object.__setattr__(self, name, arr)
        score = np.full(n, np.nan) if self.score is None else np.asarray(self.score, np.float64)
        if score.shape != (n,):
            raise PointCloudConversionError(f"score: expected shape ({n},), got {score.shape}")
        object.__setattr__(self, "score", score)
        if self.shape_probs is not None:
            probs = np.asarray(self.shape_probs, np.float64)
            if probs.ndim != 2 or probs.shape[0] != n or probs.shape[1] < 1:
                raise PointCloudConversionError(
                    f"shape_probs: expected shape ({n}, K) with K >= 1, got {probs.shape}"
                )
            if probs.shape[1] > MAX_SHAPES:
                raise PointCloudConversionError(
                    f"shape_probs: at most {MAX_SHAPES} shapes, got {probs.shape[1]}"
                )
            if not np.all(np.isfinite(probs)):
                raise PointCloudConversionError("shape_probs: values must be finite")
            object.__setattr__(self, "shape_probs", probs)

    def __len__(self) -> int:
        """Number of markers ``N``."""
        return len(self.uv)


def markers_to_cloud(
    detections: MarkerDetections, stamp: StampLike, frame_id: str = XRAY_SOURCE_FRAME
) -> PointCloud2:
    """A packed ``sensor_msgs/PointCloud2`` with the :data:`MARKER_FIELDS` of each marker.

    ``u``, ``v`` and ``score`` are stored as float32 (resolution 6e-5 px below 1024 px,
    5e-4 px below 8192 px).
    """
    n = len(detections)
    probs = detections.shape_probs
    k = 0 if probs is None else probs.shape[1]
    dtype = _write_dtype(k)
    buf = np.zeros(n, dtype=dtype)
    buf["u"] = detections.uv[:, 0]
    buf["v"] = detections.uv[:, 1]
    buf["segment"] = detections.segment
    buf["type"] = detections.type
    buf["score"] = detections.score
    for j in range(k):
        buf[f"{SHAPE_FIELD_PREFIX}{j}"] = probs[:, j]
    names = [name for name, _ in MARKER_FIELDS] + [f"{SHAPE_FIELD_PREFIX}{j}" for j in range(k)]
    types = [dt for _, dt in MARKER_FIELDS] + [PointField.FLOAT32] * k
    msg = PointCloud2(
        header=make_header(stamp, frame_id),
        height=1,
        width=n,
        fields=[
            PointField(name=name, offset=int(dtype.fields[name][1]), datatype=dt, count=1)
            for name, dt in zip(names, types, strict=True)
        ],
        is_bigendian=False,
        point_step=dtype.itemsize,
        row_step=dtype.itemsize * n,
        is_dense=True,  # u, v are finite by construction; a NaN score means "no score"
    )
    msg.data = buf.tobytes()
    return msg


def _field_layout(msg: PointCloud2, names: Iterable[str]) -> dict[str, tuple[int, np.dtype]]:
    """Offset and wire dtype of each wanted field present in ``msg``; validated."""
    order = ">" if msg.is_bigendian else "<"
    wanted = set(names)
    layout: dict[str, tuple[int, np.dtype]] = {}
    for field in msg.fields:
        if field.name not in wanted:
            continue
        if field.name in layout:
            raise PointCloudConversionError(f"fields: '{field.name}' appears more than once")
        accepted = _ACCEPTED.get(field.name, _FLOAT_TYPES)
        if field.datatype not in accepted:
            raise PointCloudConversionError(
                f"fields['{field.name}'].datatype: {field.datatype} "
                f"({_TYPE_NAMES.get(field.datatype, 'unknown')}) is not accepted; expected "
                + " or ".join(_TYPE_NAMES[d] for d in accepted)
            )
        if field.count not in (0, 1):
            raise PointCloudConversionError(
                f"fields['{field.name}'].count: {field.count}, expected 1"
            )
        dtype = POINTFIELD_DTYPES[field.datatype].newbyteorder(order)
        if field.offset + dtype.itemsize > msg.point_step:
            raise PointCloudConversionError(
                f"fields['{field.name}'].offset: {field.offset} + {dtype.itemsize} bytes "
                f"exceeds point_step = {msg.point_step}"
            )
        layout[field.name] = (int(field.offset), dtype)
    return layout


def cloud_to_markers(
    msg: PointCloud2,
    *,
    required: Iterable[str] = ("u", "v", "segment", "type", "score"),
) -> MarkerDetections:
    """The :class:`MarkerDetections` of a ``sensor_msgs/PointCloud2`` (module docstring).

    Args:
        msg: the cloud; points are read row by row (``height * width`` markers).
        required: fields that must be present. ``u`` and ``v`` are always required; an
            absent optional ``segment``/``type`` reads as :data:`UNKNOWN`, ``score`` as NaN.

    Raises:
        PointCloudConversionError: a required field missing, a wrong datatype or count, a
            field outside ``point_step``, ``row_step < width * point_step``, ``len(data)``
            not ``height * row_step``, or NaN/inf marker centres.
    """
    required_set = set(required) | {"u", "v"}
    unknown = required_set - set(_ACCEPTED)
    if unknown:
        raise PointCloudConversionError(
            f"required: unknown field(s) {sorted(unknown)}; known: {list(_ACCEPTED)}"
        )
    shape_names = [f"{SHAPE_FIELD_PREFIX}{j}" for j in range(MAX_SHAPES)]
    layout = _field_layout(msg, [*_ACCEPTED, *shape_names])
    k = 0
    while k < MAX_SHAPES and shape_names[k] in layout:
        k += 1
    missing = [name for name in _ACCEPTED if name in required_set and name not in layout]
    if missing:
        present = [f.name for f in msg.fields]
        raise PointCloudConversionError(f"fields: missing {missing} (the cloud has {present})")
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    n = height * width
    raw = np.frombuffer(msg.data, dtype=np.uint8)
    if n and row_step < width * point_step:
        raise PointCloudConversionError(
            f"row_step: {row_step} is smaller than width * point_step = {width} * "
            f"{point_step} = {width * point_step}"
        )
    if raw.size != height * row_step:
        raise PointCloudConversionError(
            f"data: length {raw.size} does not match height * row_step = {height} * "
            f"{row_step} = {height * row_step}"
        )
    values: dict[str, np.ndarray] = {}
    if n:
        rows = raw.reshape(height, row_step)[:, : width * point_step]
        points = np.ascontiguousarray(rows).reshape(n, point_step)
        for name, (offset, dtype) in layout.items():
            column = np.ascontiguousarray(points[:, offset : offset + dtype.itemsize])
            values[name] = column.view(dtype).reshape(n)
    else:
        values = {name: np.zeros(0, dtype) for name, (_, dtype) in layout.items()}
    uv = np.stack([values["u"], values["v"]], axis=1).astype(np.float64)
    if not np.all(np.isfinite(uv)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(uv), axis=1))[0])
        raise PointCloudConversionError(f"point {bad}: u, v = {uv[bad].tolist()} not finite")
    return MarkerDetections(
        uv=uv,
        segment=values["segment"].astype(np.int64) if "segment" in values else None,
        type=values["type"].astype(np.int64) if "type" in values else None,
        score=values["score"].astype(np.float64) if "score" in values else None,
        shape_probs=(
            np.stack([values[shape_names[j]] for j in range(k)], axis=1).astype(np.float64)
            if k
            else None
        ),
    )
