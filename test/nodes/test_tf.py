"""The C-arm pose as a ``/tf_static`` transform: the adapter round trip and the nodes.

``tf2_msgs`` does not install here: a stand-in (test/nodes/standins/tf2_msgs, a plain
``TFMessage`` of ``geometry_msgs/TransformStamped``) is put on ``sys.path``; it has no
ROS type support, so its messages are handed to the node's callback directly. A
``fluoro/carm`` view that disagrees with the pose from TF is a WARN (once per distinct
disagreement). DDS on loopback, domain 93.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from std_msgs.msg import String

from msg_adapters.poses import quaternion_to_rotation
from msg_adapters.transforms import (
    TransformConversionError,
    carm_to_transform,
    tf_message_class,
    transform_to_carm,
)
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm
from stent_instantiation.nodes.bringup import create_pipeline
from stent_instantiation.nodes.carm_source import carm_from_json

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
STANDINS = str(Path(__file__).parent / "standins")
CARM = load_carm(resolve_carm(DEFAULT_CARM))


@pytest.fixture
def tf2_standin(monkeypatch):
    monkeypatch.syspath_prepend(STANDINS)
    for name in [m for m in sys.modules if m.startswith("tf2_msgs")]:
        monkeypatch.delitem(sys.modules, name)
    yield tf_message_class()
    for name in [m for m in sys.modules if m.startswith("tf2_msgs")]:
        monkeypatch.delitem(sys.modules, name)


@pytest.mark.parametrize(("primary", "secondary"), [(0, 0), (30, -20), (-90, 10), (135, 45)])
def test_carm_pose_round_trip_against_the_carm_model(primary: float, secondary: float) -> None:
    view = CARM.with_angles(primary, secondary)
    msg = carm_to_transform(view, (5, 6), "iso", "src")
    assert (msg.header.frame_id, msg.child_frame_id) == ("iso", "src")
    t = msg.transform.translation
    assert np.allclose([t.x, t.y, t.z], view.source_position_mm / 1000.0, atol=1e-12)
    r = msg.transform.rotation
    R = quaternion_to_rotation(np.array([r.x, r.y, r.z, r.w]))
    assert np.allclose(R, view.camera_axes_in_isocenter(), atol=1e-12)
    back = transform_to_carm(msg, CARM)
    assert back.primary_angle_deg == pytest.approx(primary, abs=1e-9)
    assert back.secondary_angle_deg == pytest.approx(secondary, abs=1e-9)
    assert back.source_to_isocenter_mm == pytest.approx(view.source_to_isocenter_mm)
    R1, t1 = back.camera_from_isocenter()
    R0, t0 = view.camera_from_isocenter()
    assert np.allclose(R1, R0, atol=1e-12) and np.allclose(t1, t0, atol=1e-9)
    assert back.K.tolist() == CARM.K.tolist()  # intrinsics kept


def test_a_transform_the_model_cannot_make_is_refused() -> None:
    msg = carm_to_transform(CARM.with_angles(20, 5), (0, 0))
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = 0.0, 0.0, 0.0, 1.0  # identity: a roll about the ray as well
    with pytest.raises(TransformConversionError, match="rotation is"):
        transform_to_carm(msg, CARM)
    msg = carm_to_transform(CARM, (0, 0))
    msg.transform.translation.y = -5.0  # 5 m: beyond the SID
    with pytest.raises(TransformConversionError, match="source-to-isocenter distance"):
        transform_to_carm(msg, CARM)


def test_tf_message_class_is_none_without_tf2_msgs() -> None:
    try:
        import tf2_msgs  # noqa: F401
    except ImportError:
        assert tf_message_class() is None
    else:  # pragma: no cover - a ROS install
        assert tf_message_class() is not None


def test_nodes_take_the_carm_pose_from_tf_static(tf2_standin) -> None:
    assert tf2_standin is not None and tf2_standin.__module__ == "tf2_msgs.msg"
    ctx = Context()
    rclpy.init(context=ctx, domain_id=93)
    try:
        (pose,) = create_pipeline(ctx, names=["segment_pose"])
        source = pose.carm_source
        assert source.tf_pose is None and source.carm.primary_angle_deg == 0.0
        view = CARM.with_angles(25.0, -15.0)
        other = carm_to_transform(view, (0, 0), "some_frame", "xray_source")
        source._on_tf(tf2_standin(transforms=[other]))
        assert source.tf_updates == 0  # not the isocenter -> source transform
        wanted = carm_to_transform(view, (0, 0), "carm_isocenter", "xray_source")
        source._on_tf(tf2_standin(transforms=[other, wanted]))
        assert source.tf_updates == 1
        assert source.carm.primary_angle_deg == pytest.approx(25.0)
        assert source.carm.secondary_angle_deg == pytest.approx(-15.0)
        # A later fluoro/carm message (the fallback) keeps the pose from TF, not silently.
        warned: list[str] = []
        pose.warn = lambda message, stamp=None: warned.append(message)
        doc = CARM.with_angles(-60.0, 0.0).to_dict()
        source._on_msg(String(data=json.dumps(doc)))
        assert source.updates == 1
        assert source.carm.primary_angle_deg == pytest.approx(25.0)
        assert carm_from_json(json.dumps(doc)).primary_angle_deg == -60.0
        assert len(warned) == 1 and source.tf_overrides == 1
        assert "fluoro/carm view (primary -60 deg, secondary 0 deg" in warned[0]
        assert "pose from /tf_static (primary 25 deg, secondary -15 deg" in warned[0]
        assert warned[0].endswith("using /tf_static")
        source._on_msg(String(data=json.dumps(doc)))  # the same disagreement: counted only
        assert len(warned) == 1 and source.tf_overrides == 2
        doc = CARM.with_angles(-60.0, 5.0).to_dict()  # another one: warned
        source._on_msg(String(data=json.dumps(doc)))
        assert len(warned) == 2 and "secondary 5 deg" in warned[1]
        agree = CARM.with_angles(25.0, -15.0).to_dict()  # agrees: nothing to say
        source._on_msg(String(data=json.dumps(agree)))
        assert len(warned) == 2 and source.tf_overrides == 3 and source.updates == 4
        pose.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_a_tf_pose_that_replaces_another_fluoro_carm_view_is_a_warning(tf2_standin) -> None:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=93)
    try:
        (pose,) = create_pipeline(ctx, names=["segment_pose"])
        source = pose.carm_source
        warned: list[str] = []
        pose.warn = lambda message, stamp=None: warned.append(message)
        doc = CARM.with_angles(10.0, 0.0).to_dict()
        source._on_msg(String(data=json.dumps(doc)))
        assert source.updates == 1 and warned == []
        same = carm_to_transform(CARM.with_angles(10.0, 0.0), (0, 0))  # agrees: quiet
        source._on_tf(tf2_standin(transforms=[same]))
        assert source.tf_updates == 1 and warned == [] and source.tf_overrides == 0
        other = carm_to_transform(CARM.with_angles(40.0, 0.0), (0, 0))  # TF to TF: quiet
        source._on_tf(tf2_standin(transforms=[other]))
        assert source.tf_updates == 2 and warned == []
        assert source.carm.primary_angle_deg == pytest.approx(40.0)
        pose.destroy_node()
        (pose,) = create_pipeline(ctx, names=["segment_pose"])
        source = pose.carm_source
        pose.warn = lambda message, stamp=None: warned.append(message)
        source._on_msg(String(data=json.dumps(doc)))
        source._on_tf(tf2_standin(transforms=[other]))  # fluoro/carm 10 deg, TF 40 deg
        assert len(warned) == 1 and source.tf_overrides == 1
        assert "fluoro/carm view (primary 10 deg" in warned[0]
        assert "(primary 40 deg" in warned[0]
        pose.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
