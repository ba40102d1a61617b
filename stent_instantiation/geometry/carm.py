"""C-arm geometry: the C-arm file model, intrinsics, extrinsics and projection.

A C-arm file (``config/carm/*.yaml``) describes one X-ray C-arm as a pinhole camera whose
centre is the focal spot of the X-ray source and whose image plane is the flat detector.
Every value is validated on load; a :class:`~stent_instantiation.errors.CArmError` names
the file, the key and the bad value. Distances, the pixel pitch and the image size are
also bounded by :data:`~stent_instantiation.io.limits.LIMITS` (``carm.*``; a
``CArmLimitError`` beyond them), and the file is read by the bounded YAML loader.

Keys (units in the name; DESIGN.md, "Contracts")
-------------------------------------------------
``source_to_detector_mm``
    Focal spot to detector distance along the central ray (SID), mm, within [100, 5000].
``source_to_isocenter_mm``
    Focal spot to isocenter distance (SOD), mm, 0 < SOD < SID.
``pixel_spacing_mm``
    Pixel pitch at the detector, mm: a scalar, or ``[sx, sy]`` (column pitch, row pitch);
    each within [1e-4, 1000] (a pitch in m or um is left for the detector to name).
``image_size_px``
    ``[width, height]`` in pixels (whole numbers within [1, 8192]).
``principal_point_px`` (optional)
    ``[u, v]``, where the central ray meets the detector; default the image centre
    ``((width - 1) / 2, (height - 1) / 2)``. Must lie on the image.
``primary_angle_deg`` (optional, default 0)
    LAO positive, RAO negative; within [-180, 180].
``secondary_angle_deg`` (optional, default 0)
    CRAN positive, CAUD negative; within [-90, 90].
``name`` (optional)
    Free text, at most 256 characters.

Pixels
------
Pixel ``(u, v)`` is (column, row) with ``(0, 0)`` the centre of the top-left pixel.
Intrinsics ``K = [[fx, 0, cu], [0, fy, cv], [0, 0, 1]]`` with
``fx = source_to_detector_mm / sx`` and ``fy = source_to_detector_mm / sy`` (pixels).
Normalised image coordinates are ``x = (u - cu) / fx``, ``y = (v - cv) / fy``: the
image of a point ``(X, Y, Z)`` of the X-ray source frame is ``(X / Z, Y / Z)``.

Frames
------
X-ray source (camera) frame, ROS frame id ``xray_source``
    Origin at the focal spot; z from the focal spot toward the detector centre (along
    the central ray), x along image columns (u increasing), y along image rows (v
    increasing): the OpenCV convention, right-handed.
Isocenter / patient frame, ``carm_isocenter``
    DICOM LPS axes: x toward the patient's left, y posterior, z superior (head); origin
    at the isocenter. The patient lies supine, head toward the C-arm's "head" direction.

Extrinsics. At primary = secondary = 0 (the AP view) the source is posterior and the
beam runs posterior to anterior. The camera axes expressed in patient coordinates are
then ``x_c0 = (-1, 0, 0)`` (patient right), ``y_c0 = (0, 0, -1)`` (inferior) and
``z_c0 = (0, -1, 0)`` (anterior); ``x_c0 × y_c0 = z_c0``. For primary angle α and
secondary angle β the camera axes (columns) in patient coordinates are::

    C(α, β) = R_z(α) · R_x(-β) · [x_c0  y_c0  z_c0]

so the unit vector from the isocenter toward the detector centre is
``d = C e_z = (sin α cos β, -cos α cos β, sin β)``: LAO 90° puts the detector on the
patient's left, CRAN tilts it toward the head. The focal spot sits at
``S = -source_to_isocenter_mm · d`` and a patient point maps to the camera frame as
``p_camera = R @ p_iso + t`` with ``R = C^T`` and ``t = -R @ S = (0, 0, SOD)``; the
isocenter always projects onto the principal point.

Image orientation. The raw image defined here is the image *as seen from the source*
looking toward the detector. In the AP view its columns increase toward the patient's
right, so a point on the patient's left appears at smaller ``u``. Radiological display
convention shows the AP image as if facing the patient (patient's right on the viewer's
left): that display is this image mirrored left-right (``u -> width - 1 - u``). Nothing in
this package mirrors images; a display tool that wants the radiological view flips it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stent_instantiation.errors import CArmError, PoseError
from stent_instantiation.io import fields
from stent_instantiation.io.limits import LIMITS
from stent_instantiation.io.messages import quote, source_name
from stent_instantiation.io.yaml_file import read_yaml

__all__ = [
    "PAPER_PRIMARY_ANGLES_DEG",
    "CArm",
    "load_carm",
    "normalized_to_pixels",
    "paper_views",
    "pixels_to_normalized",
    "project_points",
]

#: The paper's acquisition protocol: 13 primary angles, -90° to +90° in 15° steps (§II-E).
PAPER_PRIMARY_ANGLES_DEG: tuple[float, ...] = tuple(float(a) for a in range(-90, 91, 15))

_REQUIRED_KEYS = (
    "source_to_detector_mm",
    "source_to_isocenter_mm",
    "pixel_spacing_mm",
    "image_size_px",
)
_OPTIONAL_KEYS = ("principal_point_px", "primary_angle_deg", "secondary_angle_deg", "name")
_ALL_KEYS = _REQUIRED_KEYS + _OPTIONAL_KEYS

#: The camera axes (columns) in patient LPS coordinates in the AP view (α = β = 0).
_C0 = np.array(
    [
        [-1.0, 0.0, 0.0],
        [0.0, 0.0, -1.0],
        [0.0, -1.0, 0.0],
    ]
)


def _rot_x(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _check_keys(d: Any, source: str) -> None:
    """Check that ``d`` is a mapping with every required C-arm key and no unknown one.

    Raises:
        CArmError: not a mapping, unknown keys (listed with the allowed ones) or missing
            required keys.
    """
    if not isinstance(d, Mapping):
        raise CArmError(f"{source}: a C-arm file must be a mapping of keys, got {type(d).__name__}")
    unknown = sorted(str(k) for k in d if k not in _ALL_KEYS)
    if unknown:
        more = f" and {len(unknown) - 3} more" if len(unknown) > 3 else ""
        raise CArmError(
            f"{source}: unknown key(s) {', '.join(quote(k) for k in unknown[:3])}{more}; "
            f"allowed keys: {', '.join(_ALL_KEYS)}"
        )
    missing = [k for k in _REQUIRED_KEYS if k not in d]
    if missing:
        raise CArmError(f"{source}: missing required key(s) {', '.join(missing)}")


class _FieldReader:
    """Reads the values of one C-arm mapping; its errors start with ``source: key:``."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, message: str) -> CArmError:
        """The error for a bad value of ``key`` (returned, for the caller to raise)."""
        return CArmError(f"{self.source}: {key}: {message}")

    def number(self, key: str, value: Any, limit: str | None = None) -> float:
        """``value`` as a finite float (int and float types, not bool), within a limit.

        Args:
            key: the field, for messages.
            value: the raw value.
            limit: the key of its bound in :data:`~stent_instantiation.io.limits.LIMITS`
                (None: any finite number).
        """
        bound = None if limit is None else LIMITS[limit]
        where = f"{self.source}: {key}"
        return fields.number(value, where, CArmError, bound, what="a number")

    def pair(self, key: str, value: Any) -> tuple[Any, Any]:
        """The two items of a list or tuple of length 2."""
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise self.fail(key, f"expected a list of 2 values, got {quote(value)}")
        return value[0], value[1]

    def pixel_spacing(self, raw: Any) -> tuple[float, float]:
        """``pixel_spacing_mm``: ``[sx, sy]`` or one number for both, mm, > 0."""
        limit = "carm.pixel_spacing_mm"
        if isinstance(raw, (list, tuple)):
            sx_raw, sy_raw = self.pair("pixel_spacing_mm", raw)
            return (
                self.number("pixel_spacing_mm[0]", sx_raw, limit),
                self.number("pixel_spacing_mm[1]", sy_raw, limit),
            )
        if fields.is_number(raw):
            s = self.number("pixel_spacing_mm", raw, limit)
            return (s, s)
        raise self.fail(
            "pixel_spacing_mm",
            f"expected a positive number or a list [sx, sy], got {quote(raw)}",
        )

    def image_size(self, raw: Any) -> tuple[int, int]:
        """``image_size_px``: ``[width, height]``, whole numbers of pixels within the limit."""
        size: list[int] = []
        for i, v in enumerate(self.pair("image_size_px", raw)):
            key = f"image_size_px[{i}]"
            x = self.number(key, v)
            if x != int(x) or x < 1:
                raise self.fail(
                    key, f"expected a positive integer number of pixels, got {quote(v)}"
                )
            fields.check_bound(x, LIMITS["carm.image_size_px"], f"{self.source}: {key}", CArmError)
            size.append(int(x))
        return size[0], size[1]

    def principal_point(self, raw: Any, width: int, height: int) -> tuple[float, float]:
        """``principal_point_px`` ``[u, v]`` on the image; None: the image centre."""
        if raw is None:
            return ((width - 1) / 2.0, (height - 1) / 2.0)
        pu, pv = self.pair("principal_point_px", raw)
        pp = (self.number("principal_point_px[0]", pu), self.number("principal_point_px[1]", pv))
        for i, (p, extent) in enumerate(zip(pp, (width, height), strict=True)):
            if not -0.5 <= p <= extent - 0.5:
                raise self.fail(
                    f"principal_point_px[{i}]",
                    f"must lie on the image, within [-0.5, {extent - 0.5:g}], got {quote(p)}",
                )
        return pp

    def angle(self, key: str, value: Any, limit: int) -> float:
        """An angle in degrees within ``[-limit, limit]``."""
        x = self.number(key, value)
        if not -limit <= x <= limit:
            raise self.fail(key, f"must be within [-{limit}, {limit}], got {quote(x)}")
        return x


@dataclass(frozen=True)
class CArm:
    """A validated C-arm geometry. Build it with :func:`load_carm` or :meth:`from_dict`.

    Attributes:
        source_to_detector_mm: focal spot to detector distance (SID), mm.
        source_to_isocenter_mm: focal spot to isocenter distance (SOD), mm.
        pixel_spacing_mm: (sx, sy) pixel pitch at the detector, mm (column, row).
        image_size_px: (width, height), pixels.
        principal_point_px: (cu, cv), pixels.
        primary_angle_deg: LAO (+) / RAO (-), degrees.
        secondary_angle_deg: CRAN (+) / CAUD (-), degrees.
        name: optional free-text name.
        source: where the geometry came from (file path or ``"<dict>"``), for messages;
            not part of equality.
    """

    source_to_detector_mm: float
    source_to_isocenter_mm: float
    pixel_spacing_mm: tuple[float, float]
    image_size_px: tuple[int, int]
    principal_point_px: tuple[float, float]
    primary_angle_deg: float = 0.0
    secondary_angle_deg: float = 0.0
    name: str | None = None
    source: str = field(default="<dict>", compare=False)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<dict>") -> CArm:
        """Validate a mapping with the C-arm file's keys and build a :class:`CArm`.

        Raises:
            CArmError: unknown or missing keys, wrong types or list lengths, non-finite
                values, non-positive distances, ``source_to_isocenter_mm >=
                source_to_detector_mm``, angles out of range, a principal point off the
                image. The message names ``source``, the key and the value.
        """
        carm_source, source = source, source_name(source)
        _check_keys(d, source)
        read = _FieldReader(source)
        sdd = read.number(
            "source_to_detector_mm", d["source_to_detector_mm"], "carm.source_to_detector_mm"
        )
        sod = read.number(
            "source_to_isocenter_mm", d["source_to_isocenter_mm"], "carm.source_to_isocenter_mm"
        )
        if sod >= sdd:
            raise read.fail(
                "source_to_isocenter_mm",
                f"must be smaller than source_to_detector_mm ({sdd:g}), got "
                f"{quote(d['source_to_isocenter_mm'])}",
            )
        spacing = read.pixel_spacing(d["pixel_spacing_mm"])
        width, height = read.image_size(d["image_size_px"])
        pp = read.principal_point(d.get("principal_point_px"), width, height)
        primary = read.angle("primary_angle_deg", d.get("primary_angle_deg", 0.0), 180)
        secondary = read.angle("secondary_angle_deg", d.get("secondary_angle_deg", 0.0), 90)
        name = d.get("name")
        if name is not None:
            max_chars = int(LIMITS["carm.name_chars"].high)
            name = fields.text(name, f"{source}: name", CArmError, max_chars)
        return cls(
            source_to_detector_mm=sdd,
            source_to_isocenter_mm=sod,
            pixel_spacing_mm=spacing,
            image_size_px=(width, height),
            principal_point_px=pp,
            primary_angle_deg=primary,
            secondary_angle_deg=secondary,
            name=name,
            source=carm_source,
        )

    def to_dict(self) -> dict[str, Any]:
        """The C-arm file's keys as plain Python values; ``from_dict`` of it is equal."""
        out: dict[str, Any] = {
            "source_to_detector_mm": self.source_to_detector_mm,
            "source_to_isocenter_mm": self.source_to_isocenter_mm,
            "pixel_spacing_mm": [self.pixel_spacing_mm[0], self.pixel_spacing_mm[1]],
            "image_size_px": [self.image_size_px[0], self.image_size_px[1]],
            "principal_point_px": [self.principal_point_px[0], self.principal_point_px[1]],
            "primary_angle_deg": self.primary_angle_deg,
            "secondary_angle_deg": self.secondary_angle_deg,
        }
        if self.name is not None:
            out["name"] = self.name
        return out

    def with_angles(self, primary_deg: float, secondary_deg: float | None = None) -> CArm:
        """The same C-arm at another view (degrees; ``secondary_deg=None`` keeps it)."""
        d = self.to_dict()
        d["primary_angle_deg"] = primary_deg
        if secondary_deg is not None:
            d["secondary_angle_deg"] = secondary_deg
        return CArm.from_dict(d, source=self.source)

    # ------------------------------------------------------------------ intrinsics

    @property
    def width(self) -> int:
        """Image width in pixels."""
        return self.image_size_px[0]

    @property
    def height(self) -> int:
        """Image height in pixels."""
        return self.image_size_px[1]

    @property
    def f_px(self) -> np.ndarray:
        """``(2,)`` focal lengths ``(fx, fy) = source_to_detector_mm / pixel_spacing_mm``, px."""
        return np.array(
            [
                self.source_to_detector_mm / self.pixel_spacing_mm[0],
                self.source_to_detector_mm / self.pixel_spacing_mm[1],
            ]
        )

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` intrinsic matrix (pixels)."""
        fx, fy = self.f_px
        cu, cv = self.principal_point_px
        return np.array([[fx, 0.0, cu], [0.0, fy, cv], [0.0, 0.0, 1.0]])

    # ------------------------------------------------------------------ extrinsics

    @property
    def primary_angle_rad(self) -> float:
        """Primary (LAO + / RAO -) angle in radians."""
        return math.radians(self.primary_angle_deg)

    @property
    def secondary_angle_rad(self) -> float:
        """Secondary (CRAN + / CAUD -) angle in radians."""
        return math.radians(self.secondary_angle_deg)

    def camera_axes_in_isocenter(self) -> np.ndarray:
        """``(3, 3)``: columns are the camera x, y, z axes in patient (LPS) coordinates."""
        return _rot_z(self.primary_angle_rad) @ _rot_x(-self.secondary_angle_rad) @ _C0

    @property
    def detector_direction(self) -> np.ndarray:
        """``(3,)`` unit vector from the isocenter toward the detector centre (patient frame)."""
        a, b = self.primary_angle_rad, self.secondary_angle_rad
        return np.array([math.sin(a) * math.cos(b), -math.cos(a) * math.cos(b), math.sin(b)])

    @property
    def source_position_mm(self) -> np.ndarray:
        """``(3,)`` focal spot position in the isocenter frame, mm."""
        return -self.source_to_isocenter_mm * self.detector_direction

    def camera_from_isocenter(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R (3, 3), t (3,) mm)`` with ``p_camera = R @ p_iso + t``."""
        R = self.camera_axes_in_isocenter().T
        t = -R @ self.source_position_mm
        return R, t

    def isocenter_from_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R (3, 3), t (3,) mm)`` with ``p_iso = R @ p_camera + t`` (the inverse)."""
        R, t = self.camera_from_isocenter()
        return R.T, -R.T @ t

    def projection_matrix(self) -> np.ndarray:
        """``(3, 4)`` ``K [R | t]``: homogeneous pixels from isocenter-frame mm."""
        R, t = self.camera_from_isocenter()
        return self.K @ np.hstack([R, t[:, None]])

    def isocenter_to_camera(self, points_iso_mm: np.ndarray) -> np.ndarray:
        """``(n, 3)`` camera-frame points (mm) from ``(n, 3)`` isocenter-frame points (mm)."""
        p = _as_points(points_iso_mm, 3, "points_iso_mm")
        R, t = self.camera_from_isocenter()
        return p @ R.T + t


def load_carm(path: str | Path) -> CArm:
    """Load and validate a C-arm YAML file (see the module docstring for the keys).

    Raises:
        CArmError: the file cannot be read, is not YAML, or fails validation; the
            message names the file.
    """
    data = read_yaml(path, CArmError, "C-arm")
    return CArm.from_dict(data, source=str(path))


def paper_views(carm: CArm) -> list[CArm]:
    """The paper's 13 views: primary angle -90° .. +90° in 15° steps, secondary unchanged."""
    return [carm.with_angles(a, carm.secondary_angle_deg) for a in PAPER_PRIMARY_ANGLES_DEG]


# ---------------------------------------------------------------------- pixel <-> rays


def _as_points(a: Any, dim: int, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != dim:
        raise PoseError(f"{name} must have shape (n, {dim}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PoseError(f"{name} contains non-finite values (NaN or inf)")
    return arr


def pixels_to_normalized(uv: np.ndarray, carm: CArm) -> np.ndarray:
    """Normalised image coordinates ``(..., 2)`` from pixels ``uv (..., 2)``.

    ``x = (u - cu) / fx``, ``y = (v - cv) / fy`` (focal length 1, principal point 0).
    """
    p = _as_points(uv, 2, "uv")
    return (p - np.asarray(carm.principal_point_px)) / carm.f_px


def normalized_to_pixels(xy: np.ndarray, carm: CArm) -> np.ndarray:
    """Pixels ``(..., 2)`` from normalised image coordinates ``xy (..., 2)``."""
    p = _as_points(xy, 2, "xy")
    return p * carm.f_px + np.asarray(carm.principal_point_px)


def project_points(points_camera_mm: np.ndarray, carm: CArm) -> np.ndarray:
    """Pixels ``(n, 2)`` of X-ray-source-frame points ``(n, 3)`` (mm).

    Raises:
        PoseError: bad shape, non-finite values, or a point with ``z <= 0`` (at or
            behind the focal spot), naming the first such point.
    """
    p = _as_points(points_camera_mm, 3, "points_camera_mm")
    z = p[..., 2]
    bad = np.flatnonzero(~(z > 0.0))
    if bad.size:
        i = int(bad[0])
        raise PoseError(
            f"points_camera_mm: {bad.size} point(s) at or behind the X-ray source "
            f"(z <= 0), first index {i} with z = {float(z.reshape(-1)[i]):g} mm"
        )
    return normalized_to_pixels(p[..., :2] / z[..., None], carm)
