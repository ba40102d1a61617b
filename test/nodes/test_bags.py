"""Simulated fluoroscopy streams, MCAP bags (record-sim) and the bag player (play)."""

from __future__ import annotations

import argparse
import io
import json
import math
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import TransformStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.interfaces import QosDurability
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Image
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters import cloud_to_markers, msg_to_image, msg_to_poses
from msg_adapters.transforms import transform_to_carm
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.io.resources import config_dir
from stent_instantiation.nodes.tools import bag_record
from stent_instantiation.nodes.tools.bag_play import (
    BagPlayer,
    BagPlayError,
    PlayOptions,
    add_play_arguments,
    message_class,
    run_play,
)
from stent_instantiation.nodes.tools.bag_record import (
    DEFAULT_START_NS,
    TOPICS,
    BagRecordError,
    add_record_sim_arguments,
    frame_stamp_ns,
    record_sim,
    run_record_sim,
)
from stent_instantiation.nodes.tools.bag_verify import verify_bag
from stent_instantiation.sim.background import rescale_carm
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import RenderOptions
from stent_instantiation.sim.stream import FluoroStream, MotionParams, move_scene

CONFIG = config_dir()
SHIPPED_BAG = Path(__file__).parents[1] / "data" / "sim_fenestrated.mcap"
SHIPPED_FRAMES = 20
#: Written once at the start (``/tf_static`` again only when the view changes).
START_TOPICS = ["/sim/design", "/tf_static"]
PER_FRAME_TOPICS = [t for t in TOPICS if t not in START_TOPICS]


@pytest.fixture(scope="module")
def small_carm(carm) -> CArm:
    """The same detector read out at 128 x 128 (fast frames)."""
    return rescale_carm(carm, (128, 128))


def _messages(path: Path) -> list[tuple[str, str, int, bytes]]:
    with Reader(path) as reader:
        return [(c.topic, c.msgtype, ts, bytes(raw)) for c, ts, raw in reader.messages()]


# ---------------------------------------------------------------------- stream (core)


def test_stream_motion_is_smooth_rigid_and_periodic(design, small_carm) -> None:
    motion = MotionParams(cardiac_amplitude_mm=0.0, respiratory_phase_rad=0.3)
    stream = FluoroStream(
        design,
        small_carm,
        SceneOptions("paper", distractors=True, catheter=True),
        RenderOptions(background="none", noise=False),
        fps=15.0,
        motion=motion,
        seed=5,
    )
    frames = list(stream.frames(8))
    assert [f.time_s for f in frames] == pytest.approx([k / 15.0 for k in range(8)])
    base = stream.base_scene.deployment.marker_positions.reshape(-1, 3)
    iso = []
    for f in frames:
        # The rendered ground truth is the base scene moved by the frame's rigid motion.
        R_ci, t_ci = f.frame.camera_from_isocenter
        p_iso = (f.frame.marker_position_mm - t_ci) @ R_ci
        np.testing.assert_allclose(p_iso, f.motion.apply(base), atol=1e-9)
        iso.append(p_iso)
        # Ground truth reprojects with the C-arm intrinsics.
        h = f.frame.marker_position_mm @ f.view.K.T
        np.testing.assert_allclose(h[:, :2] / h[:, 2:], f.frame.marker_uv, atol=1e-6)
    iso = np.array(iso)
    # Smooth: per-frame steps and second differences within the sinusoid's bounds.
    w = 2 * math.pi / motion.respiratory_period_s
    r_max = float(np.linalg.norm(base - stream.pivot_mm, axis=1).max())
    rot = math.radians(motion.respiratory_rotation_deg)
    dt = 1 / 15.0
    v_max = motion.respiratory_amplitude_mm * w + rot * w * r_max
    a_max = motion.respiratory_amplitude_mm * w**2 + rot * w**2 * r_max
    steps = np.linalg.norm(np.diff(iso, axis=0), axis=2)
    assert steps.max() <= v_max * dt * 1.01
    assert steps.min() > 0.01  # it does move
    second = np.linalg.norm(np.diff(iso, n=2, axis=0), axis=2)
    assert second.max() <= a_max * dt**2 * 1.01 + 1e-9
    # Mostly cranio-caudal (patient z), a few mm, back where it started after one period.
    d = np.array([stream.motion_at(t).displacement_mm for t in np.linspace(0, 4, 81)])
    assert np.abs(d).max(axis=0)[2] == pytest.approx(2.5 / np.linalg.norm([0, 0.25, 1]), rel=1e-3)
    assert np.abs(d[:, 2]).max() > 3 * np.abs(d[:, :2]).max()
    period = stream.frame(60)  # t = 4 s = one breathing period
    np.testing.assert_allclose(period.frame.marker_uv, frames[0].frame.marker_uv, atol=1e-9)
    np.testing.assert_array_equal(period.frame.image, frames[0].frame.image)
    # Distractors and the catheter move with the graft.
    moved = frames[3].scene
    np.testing.assert_allclose(
        moved.distractor_positions,
        frames[3].motion.apply(stream.base_scene.distractor_positions),
        atol=1e-9,
    )
    np.testing.assert_allclose(
        moved.mesh.graft.vertices,
        frames[3].motion.apply(stream.base_scene.mesh.graft.vertices),
        atol=1e-9,
    )
    axes = moved.distractor_axes
    np.testing.assert_allclose(
        axes @ axes.transpose(0, 2, 1), np.broadcast_to(np.eye(3), axes.shape), atol=1e-9
    )


def test_stream_determinism_still_background_and_carm_sweep(design, small_carm) -> None:
    kwargs = dict(fps=10.0, seed=11)
    a = FluoroStream(design, small_carm, None, RenderOptions(), **kwargs)
    b = FluoroStream(design, small_carm, None, RenderOptions(), **kwargs)
    f3 = a.frame(3)
    np.testing.assert_array_equal(f3.frame.image, b.frame(3).frame.image)  # random access
    assert not np.array_equal(a.frame(2).frame.image, f3.frame.image)  # new noise, moved
    assert a.parameters()["seed"] == 11 and a.parameters()["fps"] == 10.0
    json.dumps(a.parameters())
    doc = f3.ground_truth("fenestrated")
    assert doc["stream"]["index"] == 3 and doc["stream"]["time_s"] == pytest.approx(0.3)
    # No motion and no noise: the background does not change between frames.
    still = FluoroStream(
        design, small_carm, None, RenderOptions(noise=False), motion=MotionParams.still(), seed=1
    )
    np.testing.assert_array_equal(still.frame(0).frame.image, still.frame(7).frame.image)
    # A slow C-arm sweep changes the view angles linearly with time.
    sweep = FluoroStream(
        design,
        small_carm.with_angles(10.0, -5.0),
        None,
        RenderOptions(background="none", noise=False),
        fps=15.0,
        motion=MotionParams(primary_rate_deg_per_s=3.0, secondary_rate_deg_per_s=-1.5),
        seed=2,
    )
    f = sweep.frame(30)  # t = 2 s
    assert f.view.primary_angle_deg == pytest.approx(16.0)
    assert f.view.secondary_angle_deg == pytest.approx(-8.0)
    assert f.frame.carm == f.view
    with pytest.raises(ValueError, match="fps"):
        FluoroStream(design, small_carm, fps=0.0)
    with pytest.raises(ValueError, match="respiratory_period_s"):
        MotionParams(respiratory_period_s=0.0)
    with pytest.raises(ValueError, match="rotation"):
        move_scene(a.base_scene, 2 * np.eye(3), np.zeros(3))


# ---------------------------------------------------------------------- record


def test_record_sim_round_trip(design, small_carm, tmp_path) -> None:
    out = tmp_path / "tiny.mcap"
    result = record_sim(out, design, small_carm, n_frames=3, fps=15.0, seed=4, progress=None)
    assert result.path == out and out.is_file() and result.n_frames == 3
    assert result.message_counts == {t: (1 if t in START_TOPICS else 3) for t in TOPICS}

    with Reader(out) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == TOPICS
        assert reader.message_count == 2 + 3 * len(PER_FRAME_TOPICS)
        (tf_conn,) = [c for c in reader.connections if c.topic == "/tf_static"]
        (qos,) = tf_conn.ext.offered_qos_profiles
        assert qos.durability == QosDurability.TRANSIENT_LOCAL  # latched, as tf2 has it
    msgs = _messages(out)
    assert [m[0] for m in msgs] == START_TOPICS + PER_FRAME_TOPICS * 3  # order in a frame

    stream = FluoroStream(design, small_carm, fps=15.0, seed=4)  # the same defaults
    by_time: dict[int, dict[str, object]] = defaultdict(dict)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    for topic, msgtype, ts, raw in msgs:
        if topic == "/tf_static":  # tf2_msgs does not import here: rosbags reads it
            by_time[ts][topic] = typestore.deserialize_cdr(raw, msgtype)
        else:
            by_time[ts][topic] = deserialize_message(raw, message_class(msgtype))
    stamps = sorted(by_time)
    assert stamps == [frame_stamp_ns(k, 15.0) for k in range(3)]
    assert stamps[0] == DEFAULT_START_NS and stamps[1] - stamps[0] == 66_666_667

    design_doc = json.loads(by_time[stamps[0]]["/sim/design"].data)
    assert design_doc["name"] == "fenestrated"
    assert design_doc["design_yaml"] == (CONFIG / "designs" / "fenestrated.yaml").read_text()
    assert design_doc["generator"]["seed"] == 4 and design_doc["generator"]["n_frames"] == 3

    _check_tf_static(by_time[stamps[0]]["/tf_static"], stream.frame(0).view, stamps[0])
    for k, ts in enumerate(stamps):
        group = by_time[ts]
        assert set(group) - set(START_TOPICS) == set(PER_FRAME_TOPICS)
        sec, nsec = divmod(ts, 1_000_000_000)
        for topic in ("/fluoro/camera_info", "/fluoro/image_raw") + tuple(
            t for t in PER_FRAME_TOPICS if t.startswith("/sim/ground_truth/") and "frame" not in t
        ):
            header = group[topic].header
            assert (header.stamp.sec, header.stamp.nanosec) == (sec, nsec), topic
            assert header.frame_id == "xray_source"
        sf = stream.frame(k)
        image_msg = group["/fluoro/image_raw"]
        assert image_msg.encoding == "mono16" and (image_msg.width, image_msg.height) == (128, 128)
        np.testing.assert_array_equal(msg_to_image(image_msg), sf.frame.image)
        # rosbags' own deserialiser agrees with rclpy's bytes.
        raw = next(m[3] for m in msgs if m[0] == "/fluoro/image_raw" and m[2] == ts)
        rb = typestore.deserialize_cdr(raw, "sensor_msgs/msg/Image")
        assert bytes(rb.data) == bytes(image_msg.data)

        info = group["/fluoro/camera_info"]
        np.testing.assert_allclose(np.reshape(info.k, (3, 3)), small_carm.K, rtol=1e-12)
        assert info.k[0] == pytest.approx(
            small_carm.source_to_detector_mm / small_carm.pixel_spacing_mm[0]
        )
        assert (info.width, info.height) == (128, 128)
        assert CArm.from_dict(json.loads(group["/fluoro/carm"].data)) == sf.view

        poses = msg_to_poses(group["/sim/ground_truth/segment_poses"])
        assert poses.valid.all()
        np.testing.assert_allclose(poses.R, sf.frame.segment_R, atol=1e-9)
        np.testing.assert_allclose(poses.t_mm, sf.frame.segment_t, atol=1e-9)
        det = cloud_to_markers(group["/sim/ground_truth/markers_2d"], required=("u", "v"))
        np.testing.assert_allclose(det.uv, sf.frame.marker_uv, atol=1e-4)  # float32
        np.testing.assert_array_equal(det.segment, sf.frame.marker_segment)
        np.testing.assert_array_equal(det.type, sf.frame.marker_type)
        gt = json.loads(group["/sim/ground_truth/frame"].data)
        assert gt["stamp"] == {"sec": sec, "nanosec": nsec}
        assert gt["stream"]["index"] == k
        uv = np.array([[m["u"], m["v"]] for m in gt["markers"]])
        np.testing.assert_allclose(uv, sf.frame.marker_uv, atol=1e-12)
        # The recorded ground truth reprojects through the recorded CameraInfo.
        h = np.array([m["position_mm"] for m in gt["markers"]]) @ np.reshape(info.k, (3, 3)).T
        np.testing.assert_allclose(h[:, :2] / h[:, 2:], uv, atol=1e-6)

    # Deterministic to the byte; no overwrite without asking.
    # (the file name is inside the MCAP's rosbag2 metadata record: same name, other folder)
    again = record_sim(
        tmp_path / "again" / "tiny.mcap", design, small_carm, 3, 15.0, 4, progress=None
    )
    assert again.path.read_bytes() == out.read_bytes()
    with pytest.raises(BagRecordError, match="exists"):
        record_sim(out, design, small_carm, 1, progress=None)
    record_sim(out, design, small_carm, 1, overwrite=True, progress=None)
    assert len(_messages(out)) == 2 + len(PER_FRAME_TOPICS)


def _check_tf_static(msg, view: CArm, stamp_ns: int) -> None:
    """``msg`` (a rosbags TFMessage) holds ``view``'s pose, isocenter -> source frame."""
    (ts,) = msg.transforms
    assert (ts.header.frame_id, ts.child_frame_id) == ("carm_isocenter", "xray_source")
    assert ts.header.stamp.sec * 10**9 + ts.header.stamp.nanosec == stamp_ns
    # carried over into an rclpy TransformStamped, it reads back as the view
    raw = get_typestore(Stores.ROS2_JAZZY).serialize_cdr(ts, "geometry_msgs/msg/TransformStamped")
    back = transform_to_carm(deserialize_message(bytes(raw), TransformStamped), view)
    assert back.primary_angle_deg == pytest.approx(view.primary_angle_deg, abs=1e-9)
    assert back.secondary_angle_deg == pytest.approx(view.secondary_angle_deg, abs=1e-9)
    assert back.source_to_isocenter_mm == pytest.approx(view.source_to_isocenter_mm, abs=1e-9)
    t = ts.transform.translation
    np.testing.assert_allclose([t.x, t.y, t.z], view.source_position_mm / 1000.0, atol=1e-12)


def test_record_sim_tf_static_follows_a_carm_sweep(design, small_carm, tmp_path) -> None:
    out = tmp_path / "sweep.mcap"
    motion = MotionParams(primary_rate_deg_per_s=3.0)
    record_sim(out, design, small_carm, n_frames=3, fps=15.0, seed=1, motion=motion, progress=None)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    stream = FluoroStream(design, small_carm, fps=15.0, seed=1, motion=motion)
    tfs = [(ts, raw) for topic, _, ts, raw in _messages(out) if topic == "/tf_static"]
    assert [ts for ts, _ in tfs] == [frame_stamp_ns(k, 15.0) for k in range(3)]  # every view
    for k, (ts, raw) in enumerate(tfs):
        msg = typestore.deserialize_cdr(raw, "tf2_msgs/msg/TFMessage")
        _check_tf_static(msg, stream.frame(k).view, ts)


def test_record_sim_directory_bag_and_cli(small_carm, tmp_path, capsys) -> None:
    bag = tmp_path / "bagdir"
    record_sim(bag, "fenestrated", small_carm, 2, fps=5.0, seed=9, progress=None)
    assert (bag / "metadata.yaml").exists() and (bag / "bagdir.mcap").exists()
    meta = (bag / "metadata.yaml").read_text()
    assert "stent_instantiation.seed: '9'" in meta
    with Reader(bag) as reader:
        assert reader.message_count == 2 + 2 * len(PER_FRAME_TOPICS)
        assert reader.duration == 200_000_000 + 1  # rosbags: end is one past the last stamp

    parser = argparse.ArgumentParser()
    add_record_sim_arguments(parser)
    args = parser.parse_args(["--out", str(tmp_path / "cli.mcap"), "--frames", "1"])
    assert args.design.name == "fenestrated.yaml" and args.fps == 15.0 and args.seed == 0
    assert run_record_sim(args) == 0
    assert "wrote" in capsys.readouterr().err
    with pytest.raises(BagRecordError, match="--overwrite"):
        run_record_sim(args)
    with pytest.raises(BagRecordError, match="n_frames"):
        record_sim(tmp_path / "zero.mcap", "fenestrated", small_carm, 0, progress=None)


def test_record_sim_progress_bar_only_on_a_terminal(small_carm, tmp_path) -> None:
    log = io.StringIO()  # not a terminal: no bar (stent_instantiation.progress)
    result = record_sim(tmp_path / "p.mcap", "fenestrated", small_carm, 2, progress=log)
    assert log.getvalue() == ""
    assert result.n_frames == 2 and result.end_ns == frame_stamp_ns(1, 15.0)
    assert [p.name for p in tmp_path.iterdir()] == ["p.mcap"]  # no temporary folder left


# ---------------------------------------------------------------------- play


@pytest.fixture
def ros_context(request, monkeypatch):
    """A fresh rclpy context on its own domain (loopback only)."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=request.param)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _spin_until(executor, condition, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)


def _recorder_node(ctx, player: BagPlayer, echo: bool):
    """A node that records everything the player publishes (and echoes a MarkerArray per
    image, standing in for the pipeline, when ``echo``)."""
    node = rclpy.create_node("bag_test_sink", context=ctx)
    got: dict[str, list] = defaultdict(list)
    for topic, name in player.topics.items():
        latched = topic in ("/sim/design", "/tf_static", "/fluoro/carm")
        qos = QoSProfile(
            depth=100,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        node.create_subscription(
            player.message_classes[topic], name, lambda m, t=topic: got[t].append(m), qos
        )
    if echo:
        pub = node.create_publisher(MarkerArray, "/stent/target_paths", 10)

        def answer(img: Image) -> None:
            out = MarkerArray()
            for i in range(2):
                marker = Marker()
                marker.header.stamp = img.header.stamp
                marker.id = i
                out.markers.append(marker)
            pub.publish(out)

        node.create_subscription(Image, "/fluoro/image_raw", answer, 10)
    return node, got


@pytest.mark.parametrize("ros_context", [117], indirect=True)
def test_player_fast_mode_publishes_every_message(ros_context) -> None:
    bag = _messages(SHIPPED_BAG)
    counts = defaultdict(int)
    for topic, *_ in bag:
        counts[topic] += 1
    assert counts["/fluoro/image_raw"] == SHIPPED_FRAMES
    assert counts["/tf_static"] == 1

    player = BagPlayer(
        SHIPPED_BAG,
        PlayOptions(rate=0.0, loops=2, wait_timeout_s=5.0, wait_for_subscribers_s=10.0),
        context=ros_context,
    )
    # tf2_msgs does not import here: /tf_static is skipped, said once, everything else plays
    assert set(player.skipped) == {"/tf_static"} and "tf2_msgs" in player.skipped["/tf_static"]
    assert "/tf_static" not in player.topics
    del counts["/tf_static"]
    sink, got = _recorder_node(ros_context, player, echo=True)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(player)
    executor.add_node(sink)
    try:
        player.start()
        _spin_until(executor, player.done.is_set, 60.0)
        expected = {t: 2 * n for t, n in counts.items()}
        _spin_until(executor, lambda: {t: len(v) for t, v in got.items()} == expected, 5.0)
        assert player.done.is_set() and player.error is None
        stats = player.stats
        assert stats.loops == 2 and stats.frames == 2 * SHIPPED_FRAMES
        assert stats.outputs_matched == 2 * SHIPPED_FRAMES and stats.timeouts == 0
        assert stats.published == expected
        assert {t: len(v) for t, v in got.items()} == expected
        # Stamps arrive in bag order, images unchanged.
        image_ts = [ts for topic, _, ts, _ in bag if topic == "/fluoro/image_raw"]
        received = [
            m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got["/fluoro/image_raw"]
        ]
        assert received == image_ts * 2
        first_raw = next(raw for topic, _, _, raw in bag if topic == "/fluoro/image_raw")
        np.testing.assert_array_equal(
            msg_to_image(got["/fluoro/image_raw"][0]),
            msg_to_image(deserialize_message(first_raw, Image)),
        )
    finally:
        executor.shutdown()
        sink.destroy_node()
        player.destroy_node()


@pytest.mark.parametrize("ros_context", [118], indirect=True)
def test_player_rate_mode_filter_and_prefix(ros_context) -> None:
    topics = ("/sim/design", "/fluoro/image_raw", "/fluoro/camera_info")
    player = BagPlayer(
        SHIPPED_BAG,
        PlayOptions(rate=2.0, topics=topics, prefix="/replay", wait_for_subscribers_s=10.0),
        context=ros_context,
    )
    assert player.topics == {t: "/replay" + t for t in topics}
    sink, got = _recorder_node(ros_context, player, echo=False)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(player)
    executor.add_node(sink)
    try:
        player.start()
        _spin_until(executor, player.done.is_set, 30.0)
        expected = {
            "/sim/design": 1,
            "/fluoro/image_raw": SHIPPED_FRAMES,
            "/fluoro/camera_info": SHIPPED_FRAMES,
        }
        _spin_until(executor, lambda: {t: len(v) for t, v in got.items()} == expected, 5.0)
        assert player.error is None
        assert {t: len(v) for t, v in got.items()} == expected
        # Recorded timing, halved: 19 frame periods at 15 fps take >= 19 / 15 / 2 s.
        assert player.stats.wall_s >= 19 / 15 / 2 * 0.95
        assert player.stats.outputs_matched == 0 and player.stats.timeouts == 0
    finally:
        executor.shutdown()
        sink.destroy_node()
        player.destroy_node()


@pytest.mark.parametrize("ros_context", [119], indirect=True)
def test_player_bad_bag_gives_clear_errors(ros_context, tmp_path) -> None:
    missing = tmp_path / "missing.mcap"
    with pytest.raises(BagPlayError, match=r"bag not found: .*missing\.mcap"):
        BagPlayer(missing, context=ros_context)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file at all")
    with pytest.raises(BagPlayError, match=r"cannot read bag .*garbage\.mcap"):
        BagPlayer(garbage, context=ros_context)
    with pytest.raises(BagPlayError, match=r"without metadata\.yaml"):
        (tmp_path / "empty").mkdir()
        BagPlayer(tmp_path / "empty", context=ros_context)
    with pytest.raises(BagPlayError, match="not in"):
        BagPlayer(SHIPPED_BAG, PlayOptions(topics=("/nope",)), context=ros_context)
    # asked for by name, an optional type that does not import refuses the play
    with pytest.raises(BagPlayError, match="tf2_msgs/msg/TFMessage"):
        BagPlayer(SHIPPED_BAG, PlayOptions(topics=("/tf_static",)), context=ros_context)
    with pytest.raises(BagPlayError, match="rate"):
        PlayOptions(rate=-1.0)
    parser = argparse.ArgumentParser()
    add_play_arguments(parser)
    with pytest.raises(BagPlayError, match="bag not found"):
        run_play(parser.parse_args([str(missing), "--fast"]))


# ---------------------------------------------------------------------- record-sim output


def test_record_sim_writes_checksums_and_deletes_only_its_own_folder(small_carm, tmp_path):
    out = tmp_path / "tiny.mcap"
    stale = tmp_path / ".tiny.mcap.tmp"  # what the old recorder removed without asking
    stale.mkdir()
    (stale / "keep.txt").write_text("not ours")
    record_sim(out, "fenestrated", small_carm, 2, progress=None)
    assert (stale / "keep.txt").read_text() == "not ours"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".tiny.mcap.tmp", "tiny.mcap"]
    report = verify_bag(out)
    assert report.checksummed and report.files[0].chunks_with_crc == report.files[0].chunks
    assert report.files[0].data_crc and report.files[0].summary_crc
    folder = tmp_path / "folder_bag"
    record_sim(folder, "fenestrated", small_carm, 1, progress=None)
    assert verify_bag(folder).checksummed
    record_sim(folder, "fenestrated", small_carm, 2, overwrite=True, progress=None)
    assert verify_bag(folder).messages == 2 + 2 * len(PER_FRAME_TOPICS)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        ".tiny.mcap.tmp",
        "folder_bag",
        "tiny.mcap",
    ]


def test_record_sim_overwrites_only_bags(small_carm, tmp_path, capsys) -> None:
    notes = tmp_path / "notes.mcap"
    notes.write_text("my notes, not a bag")
    with pytest.raises(BagRecordError, match="not an MCAP file"):
        record_sim(notes, "fenestrated", small_carm, 1, overwrite=True, progress=None)
    assert notes.read_text() == "my notes, not a bag"
    mixed = tmp_path / "mixed"
    record_sim(mixed, "fenestrated", small_carm, 1, progress=None)
    (mixed / "thesis.tex").write_text("keep me")
    with pytest.raises(BagRecordError, match="not a folder holding only a bag"):
        record_sim(mixed, "fenestrated", small_carm, 1, overwrite=True, progress=None)
    assert (mixed / "thesis.tex").read_text() == "keep me"
    plain = tmp_path / "plain_file"
    plain.write_text("x")
    with pytest.raises(BagRecordError, match="not a folder holding only a bag"):
        record_sim(plain, "fenestrated", small_carm, 1, overwrite=True, progress=None)
    with pytest.raises(BagRecordError, match="is a file, not a folder"):
        record_sim(plain / "x.mcap", "fenestrated", small_carm, 1, progress=None)
    link = tmp_path / "link.mcap"
    link.symlink_to(notes)
    with pytest.raises(BagRecordError, match="symbolic link"):
        record_sim(link, "fenestrated", small_carm, 1, overwrite=True, progress=None)
    # The command line: exit 2, one line, nothing touched.
    assert bag_record.main(["--out", str(notes), "--frames", "1", "--overwrite"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(notes) in err[0] and "not replacing it" in err[0], err
    assert notes.read_text() == "my notes, not a bag"


def test_a_failed_recording_keeps_the_old_bag(small_carm, tmp_path, monkeypatch) -> None:
    out = tmp_path / "kept.mcap"
    record_sim(out, "fenestrated", small_carm, 1, progress=None)
    before = out.read_bytes()

    def broken(*args, **kwargs):
        raise RuntimeError("renderer failed")

    monkeypatch.setattr(bag_record, "_write_frames", broken)
    with pytest.raises(RuntimeError, match="renderer failed"):
        record_sim(out, "fenestrated", small_carm, 3, overwrite=True, progress=None)
    assert out.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["kept.mcap"]  # no temporary folder left
