"""The C-arm pose <-> ``geometry_msgs/TransformStamped`` (``/tf_static``).

The view of a C-arm (primary / secondary angle, source-to-isocenter distance) is the
pose of the X-ray source frame in the isocenter frame: ``header.frame_id`` the isocenter
frame (``carm_isocenter``), ``child_frame_id`` the source frame (``xray_source``), the
translation the focal spot in the isocenter frame (metres, REP 103), the rotation the
camera axes in isocenter coordinates (geometry/carm.py: ``C(α, β) = R_z(α) R_x(-β) C0``).
:func:`carm_to_transform` writes it; :func:`transform_to_carm` reads it back onto a C-arm
(its intrinsics and SID kept): ``SOD = |t|``, the detector direction ``d = -t / |t|``
gives ``β = asin(d_z)``, ``α = atan2(d_x, -d_y)``, and the rotation must be the C-arm's
``C(α, β)`` (a roll about the central ray, which the model has not, is refused).

``tf2_msgs/msg/TFMessage`` (what ``/tf_static`` carries) is built on these messages; the
``tf2_msgs`` package is imported only where it is needed (:func:`tf_message_class`), as
not every install has it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from geometry_msgs.msg import TransformStamped

from msg_adapters.errors import MessageConversionError
from msg_adapters.frames import CARM_ISOCENTER_FRAME, XRAY_SOURCE_FRAME
from msg_adapters.header import StampLike, make_header
from msg_adapters.poses import quaternion_to_rotation, rotation_to_quaternion
from msg_adapters.units import m_to_mm, mm_to_m
from stent_instantiation.geometry.carm import CArm

#: The topic of static transforms (absolute, as tf2 has it).
TF_STATIC_TOPIC = "/tf_static"
#: Largest angle (deg) between a transform's rotation and the C-arm model's for its view.
ROTATION_TOLERANCE_DEG = 0.01


class TransformConversionError(MessageConversionError):
    """A ``TransformStamped`` that is not a C-arm pose."""


def tf_message_class() -> Any | None:
    """``tf2_msgs.msg.TFMessage``, or None where ``tf2_msgs`` does not import."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


def carm_to_transform(
    carm: CArm,
    stamp: StampLike,
    isocenter_frame: str = CARM_ISOCENTER_FRAME,
    source_frame: str = XRAY_SOURCE_FRAME,
) -> TransformStamped:
    """The pose of the source frame in the isocenter frame (module docstring)."""
    R_iso_cam, t_iso_cam = carm.isocenter_from_camera()
    msg = TransformStamped()
    msg.header = make_header(stamp, isocenter_frame)
    msg.child_frame_id = source_frame
    x, y, z = (float(v) for v in mm_to_m(np.asarray(t_iso_cam, dtype=float)))
    msg.transform.translation.x, msg.transform.translation.y = x, y
    msg.transform.translation.z = z
    q = rotation_to_quaternion(R_iso_cam)
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = (float(v) for v in q)
    return msg


def transform_to_carm(msg: TransformStamped, carm: CArm) -> CArm:
    """``carm`` with the view (angles, SOD) of the transform ``msg`` (module docstring).

    Raises:
        TransformConversionError: a non-finite or zero translation, a rotation that is not
            the C-arm model's for the view the translation gives, or a SOD that is not
            below the C-arm's SID (naming the frames and the value).
    """
    what = f"transform {msg.header.frame_id} -> {msg.child_frame_id}"
    tr, rot = msg.transform.translation, msg.transform.rotation
    S = m_to_mm(np.array([tr.x, tr.y, tr.z], dtype=float))
    q = np.array([rot.x, rot.y, rot.z, rot.w], dtype=float)
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(q))) or np.linalg.norm(q) < 1e-9:
        raise TransformConversionError(f"{what}: not finite ({S} mm, {q})")
    sod = float(np.linalg.norm(S))
    if sod <= 0 or sod >= carm.source_to_detector_mm:
        raise TransformConversionError(
            f"{what}: source-to-isocenter distance {sod:g} mm must be within (0, "
            f"{carm.source_to_detector_mm:g}) mm (the C-arm's SID)"
        )
    d = -S / sod
    secondary = math.degrees(math.asin(float(np.clip(d[2], -1.0, 1.0))))
    primary = math.degrees(math.atan2(float(d[0]), float(-d[1])))
    doc = carm.to_dict()
    doc.update(source_to_isocenter_mm=sod, primary_angle_deg=primary, secondary_angle_deg=secondary)
    try:
        out = CArm.from_dict(doc, source=what)
    except ValueError as exc:
        raise TransformConversionError(str(exc)) from exc
    R = quaternion_to_rotation(q / np.linalg.norm(q))
    cos = (np.trace(out.camera_axes_in_isocenter().T @ R) - 1.0) / 2.0
    angle = math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0))))
    if angle > ROTATION_TOLERANCE_DEG:
        raise TransformConversionError(
            f"{what}: rotation is {angle:.3g} deg off the C-arm's for primary "
            f"{primary:.6g} deg, secondary {secondary:.6g} deg (a roll about the central ray?)"
        )
    return out
