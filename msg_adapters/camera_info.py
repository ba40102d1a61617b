"""``sensor_msgs/CameraInfo`` <-> the C-arm's intrinsics.

A C-arm driver publishes, beside each image, a ``CameraInfo`` whose ``K`` holds the
focal lengths and the principal point in pixels of the full detector; ``binning_x`` /
``binning_y`` and ``roi`` say how the published image was taken from it (ROS's
convention, as ``image_geometry`` applies it): image pixel ``u = (u_full - roi.x_offset)
/ binning_x`` (0 counts as 1), so ``fx_image = fx / binning_x``, ``cx_image = (cx -
roi.x_offset) / binning_x`` and the size is ``roi.width / binning_x`` (the full
``width`` when the ROI is empty), likewise in y.

The C-arm model (geometry/carm.py, DESIGN.md) has ``f = source_to_detector_mm /
pixel_spacing_mm``: :func:`carm_with_intrinsics` keeps the C-arm's SID, SOD and angles
and takes focal lengths, principal point and size from the intrinsics (the pixel spacing
becomes ``SID / f``). :func:`intrinsics_differences` names each value that differs
between a ``CameraInfo`` and a configured C-arm beyond a tolerance, both values given.
:func:`intrinsics_to_camera_info` writes the effective intrinsics back (no binning, no
ROI, ``plumb_bob`` with ``D = 0``, ``P = [K | 0]``).

Distortion is **not corrected**: the poses assume an undistorted image (the pinhole of
``K``; an X-ray flat panel has none, an image intensifier has). ``D`` is not part of the
intrinsics; :func:`uncorrected_distortion` describes a non-zero ``D`` so that the node
can say, once, that it is ignored (docs/ros.md, "Intrinsics: CameraInfo").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sensor_msgs.msg import CameraInfo

from msg_adapters.errors import MessageConversionError
from msg_adapters.header import StampLike, make_header
from stent_instantiation.geometry.carm import CArm


class CameraInfoConversionError(MessageConversionError):
    """A ``sensor_msgs/CameraInfo`` that gives no usable intrinsics."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the image as published (binning and ROI applied).

    Attributes:
        fx: focal length along the columns, pixels.
        fy: focal length along the rows, pixels.
        cx: principal point column, pixels.
        cy: principal point row, pixels.
        width: image width, pixels.
        height: image height, pixels.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def of_carm(cls, carm: CArm) -> Intrinsics:
        """The intrinsics of a C-arm (``f = SID / pixel spacing``)."""
        fx, fy = (float(f) for f in carm.f_px)
        cx, cy = (float(c) for c in carm.principal_point_px)
        return cls(fx, fy, cx, cy, int(carm.width), int(carm.height))


def camera_info_to_intrinsics(msg: CameraInfo) -> Intrinsics:
    """The effective intrinsics of ``msg`` (module docstring: binning and ROI).

    Raises:
        CameraInfoConversionError: ``k`` not 9 finite numbers, ``fx`` / ``fy`` not > 0,
            a skew term, an empty image, or a ROI outside the full image.
    """
    k = [float(v) for v in msg.k]
    if len(k) != 9 or not all(math.isfinite(v) for v in k):
        raise CameraInfoConversionError(f"camera_info: k must be 9 finite numbers, got {k}")
    fx, skew, cx, _, fy, cy = k[0], k[1], k[2], k[3], k[4], k[5]
    if not (fx > 0 and fy > 0):
        raise CameraInfoConversionError(f"camera_info: k has fx = {fx:g}, fy = {fy:g}, not > 0")
    if skew != 0.0 or k[3] != 0.0 or k[6:] != [0.0, 0.0, 1.0]:
        raise CameraInfoConversionError(
            f"camera_info: k must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {k}"
        )
    bx, by = max(int(msg.binning_x), 1), max(int(msg.binning_y), 1)
    roi = msg.roi
    full_w, full_h = int(msg.width), int(msg.height)
    if full_w <= 0 or full_h <= 0:
        raise CameraInfoConversionError(
            f"camera_info: width x height = {full_w} x {full_h}, not a positive size"
        )
    x0, y0 = int(roi.x_offset), int(roi.y_offset)
    roi_w = int(roi.width) or full_w - x0
    roi_h = int(roi.height) or full_h - y0
    if x0 + roi_w > full_w or y0 + roi_h > full_h or roi_w <= 0 or roi_h <= 0:
        raise CameraInfoConversionError(
            f"camera_info: roi {x0},{y0} {roi_w}x{roi_h} is outside the {full_w}x{full_h} image"
        )
    return Intrinsics(
        fx=fx / bx,
        fy=fy / by,
        cx=(cx - x0) / bx,
        cy=(cy - y0) / by,
        width=roi_w // bx,
        height=roi_h // by,
    )


def uncorrected_distortion(msg: CameraInfo) -> str:
    """The distortion ``msg`` declares (not corrected here: module docstring); "" for none.

    An empty ``d`` or one of zeros is no distortion; anything else (a non-finite value
    too) is described as ``distortion_model <model>, d = [k1, k2, ...]``.
    """
    d = [float(v) for v in msg.d]
    if all(v == 0.0 for v in d):
        return ""
    values = ", ".join(f"{v:.6g}" for v in d)
    return f"distortion_model {msg.distortion_model or '(empty)'}, d = [{values}]"


def intrinsics_to_camera_info(
    intrinsics: Intrinsics, stamp: StampLike, frame_id: str
) -> CameraInfo:
    """A ``CameraInfo`` of the effective intrinsics (no binning, no ROI, no distortion)."""
    i = intrinsics
    msg = CameraInfo()
    msg.header = make_header(stamp, frame_id)
    msg.width, msg.height = int(i.width), int(i.height)
    msg.distortion_model = "plumb_bob"
    msg.d = [0.0] * 5
    msg.k = [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def carm_with_intrinsics(carm: CArm, intrinsics: Intrinsics, source: str) -> CArm:
    """``carm`` with the focal lengths, principal point and size of ``intrinsics``.

    SID, SOD, angles and name stay; the pixel spacing becomes ``SID / f``; the result is
    validated as a C-arm file is.

    Raises:
        stent_instantiation.geometry.carm.CArmError: the result is not a valid C-arm
            (a principal point off the image, a spacing out of range), naming ``source``.
    """
    i = intrinsics
    if Intrinsics.of_carm(carm) == i:
        return carm
    doc = carm.to_dict()
    sid = carm.source_to_detector_mm
    doc["pixel_spacing_mm"] = [sid / i.fx, sid / i.fy]
    doc["image_size_px"] = [int(i.width), int(i.height)]
    doc["principal_point_px"] = [i.cx, i.cy]
    return CArm.from_dict(doc, source=source)


def intrinsics_differences(
    carm: CArm, intrinsics: Intrinsics, tolerance_px: float, carm_name: str = "C-arm"
) -> list[str]:
    """Each value of ``intrinsics`` that differs from ``carm``'s, with both values.

    Focal lengths and principal point differ when they are more than ``tolerance_px``
    apart; sizes when they are not equal. Empty: they agree.
    """
    ref = Intrinsics.of_carm(carm)
    out = []
    for key in ("fx", "fy", "cx", "cy"):
        got, want = getattr(intrinsics, key), getattr(ref, key)
        if abs(got - want) > tolerance_px:
            out.append(f"{key} {got:.6g} px (camera_info) vs {want:.6g} px ({carm_name})")
    if (intrinsics.width, intrinsics.height) != (ref.width, ref.height):
        out.append(
            f"size {intrinsics.width}x{intrinsics.height} px (camera_info) vs "
            f"{ref.width}x{ref.height} px ({carm_name})"
        )
    return out
