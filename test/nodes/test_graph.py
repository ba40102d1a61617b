"""The ROS 2 graph end to end: the shipped bag through the four nodes, bad frames,
parameters, the isocenter frame, and the nodes in separate processes.

Every test runs DDS on loopback in a domain of its own (domain ids 131-139).

Some of the shipped bag's segments are ``ambiguous`` (the first frames, before the stream
locks on, and segments the tracker cannot verify; docs/tracking.md): with the safe default
``publish_ambiguous: false`` the graph publishes no pose for them, so every test that
replays the bag and checks every frame's poses or paths sets ``publish_ambiguous:=true``
(:data:`REPLAY`); one test checks the default itself.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.context import Context
from rclpy.parameter import Parameter

from msg_adapters import (
    image_to_msg,
    msg_to_segment_statuses,
    path_to_polyline,
    status_values,
)
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.geometry.mesh import build_mesh
from stent_instantiation.io.resources import resolve_design
from stent_instantiation.nodes.bringup import NODE_CLASSES, PerNodeExecutors
from stent_instantiation.nodes.carm_source import carm_from_json
from stent_instantiation.nodes.tools.graph_accuracy import frame_accuracy
from stent_instantiation.nodes.tools.graph_run import GraphHarness, read_bag_frames, stamp_key
from stent_instantiation.pose.smoothing import PoseSmoother, chordal_mean
from stent_instantiation.shape.builder import ShapeBuilder

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
BAG = Path(__file__).parents[1] / "data" / "sim_fenestrated.mcap"
DESIGN = load_design(resolve_design("fenestrated"))
HOLES = [h.name for h in DESIGN.holes]
# Large best-effort messages over UDP lose fragments under load (sensor-data QoS is the
# right default for a live C-arm, not for a test that counts every frame).
RELIABLE = ("-p", "image_qos:=reliable")
# The bag's segments are all ambiguous until #15 calibrates `ok`: without this the safe
# default publishes no pose and no path for them (test_the_safe_default_...).
PUBLISH_AMBIGUOUS = ("-p", "publish_ambiguous:=true")
# A loaded machine delays frames rather than dropping them (back-pressure: a frame that
# waited max_in_flight frame periods in the ingest node's queue is dropped).
DEEP_QUEUE = ("-p", "max_in_flight:=10")
REPLAY = (*RELIABLE, *PUBLISH_AMBIGUOUS, *DEEP_QUEUE)
# Several processes on one host: frames larger than Fast DDS's default shared-memory
# segment need the shipped profile (docs/ros.md).
DDS_PROFILE_DIR = Path(__file__).parents[2] / "config"
DDS_PROFILE = str(DDS_PROFILE_DIR / "fastdds_large_messages.xml")


def rotation_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    c = (np.einsum("nij,nij->n", Ra, Rb) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


@pytest.fixture(scope="module")
def bag_frames():
    return read_bag_frames(str(BAG))


@pytest.fixture(scope="module")
def one_process_run(bag_frames):
    """The shipped bag through the one-process graph, as fast as it takes it."""
    with GraphHarness(131, target_names=HOLES, ros_arguments=REPLAY) as g:
        g.nodes[3].set_parameters([Parameter("mesh_period_s", value=0.0)])  # mesh every frame
        assert g.wait_for_graph()
        g.publish_carm(bag_frames[0].carm_json)
        g.settle(0.3)
        g.feed([f.image for f in bag_frames])
        assert g.wait_for_paths([f.image for f in bag_frames], also=("mesh",))
        g.settle(0.5)
        for node in g.nodes:
            node.publish_diagnostics()
        g.settle(0.3)
        stats = {n.get_name(): n.stats for n in g.nodes}
        yield dict(g.frames), list(g.diagnostics), stats


def check_against_truth(frames, bag_frames, frame_id: str, carm: CArm | None = None) -> None:
    """Every frame's poses, mesh and target paths against the bag's ground truth."""
    coarse = ShapeBuilder(DESIGN, build_mesh(DESIGN, 4.0, 6.0, 4))
    rot_err, mesh_err, target_err = [], [], []
    for bf in bag_frames:
        out = frames[stamp_key(bf.image.header)]
        assert out.poses is not None and out.centerline is not None
        for msg in (out.poses, out.centerline, out.target_paths.markers[-1], out.mesh):
            assert msg.header.frame_id == frame_id
            assert stamp_key(msg.header) == stamp_key(bf.image.header)
        # RViz-safe: no NaN anywhere in the PoseArray (failed segments are left out).
        values = [(p.position.x, p.orientation.w) for p in out.poses.poses]
        assert np.isfinite(np.asarray(values, dtype=float)).all()
        for name in HOLES:
            path = path_to_polyline(out.targets[name])
            assert np.allclose(np.linalg.norm(np.diff(path, axis=0), axis=1)[:-1], 1.0, atol=1e-6)
        if out.status is not None:  # the radial scale graft_mesh builds with
            reports = msg_to_segment_statuses(out.status)
            assert len(reports) == len(DESIGN.segments)
            assert all(0.6 <= r.radial_scale <= 1.4 for r in reports)
            assert sorted(r.pose_index for r in reports if r.pose_index >= 0) == list(
                range(len(out.poses.poses))
            )
        acc = frame_accuracy(out, bf, coarse, carm)
        assert acc.valid_segments >= 4
        assert len(acc.target_error_mm) == len(HOLES)
        rot_err.extend(acc.rotation_deg)
        mesh_err.append(acc.mesh_distance_mm)
        target_err.extend(acc.target_error_mm)
    # The accuracy of the instantiation issue (manual-correspondence level on this graft).
    assert np.median(rot_err) < 5.0
    assert np.mean(mesh_err) < 2.5
    # Hole centres: ~6 mm on the shipped bag (the along-surface error the cloud-to-mesh
    # distance forgives; docs/ros.md).
    assert np.mean(target_err) < 8.0


@pytest.mark.slow
def test_one_process_graph_replays_the_bag(one_process_run, bag_frames) -> None:
    frames, diagnostics, stats = one_process_run
    check_against_truth(frames, bag_frames, "xray_source")
    for name, s in stats.items():
        assert s.frames_in == len(bag_frames), name
        assert s.frames_out == len(bag_frames), name
        assert s.rejected == 0 and s.dropped == 0, name
    # Per-node summaries reach /diagnostics with counters and per-stage latencies.
    # diagnostic_updater's names, "<node>: <task>", and the C-arm as hardware id.
    names = {st.name for d in diagnostics for st in d.status}
    for node, cls in NODE_CLASSES.items():
        assert f"{node}: {cls.DIAGNOSTIC_TASK}" in names
    assert {st.hardware_id for d in diagnostics for st in d.status} == {"flat_panel_512"}
    summary = [
        status_values(st)
        for d in diagnostics
        for st in d.status
        if st.name == "marker_segmentation: marker detection"
    ][-1]
    assert int(summary["frames_in"]) == len(bag_frames)
    assert float(summary["detect_network_p50_ms"]) > 0


def test_the_safe_default_publishes_no_ambiguous_pose_and_no_path_from_one(bag_frames) -> None:
    """``publish_ambiguous`` false (the default): only ``ok`` segments reach the PoseArray
    (the others' pose_index is -1), and no target path comes from an ambiguous segment."""
    frames_in = bag_frames[:3]
    with GraphHarness(138, target_names=HOLES, ros_arguments=RELIABLE) as g:
        assert g.nodes[2].param("publish_ambiguous") is False
        assert g.wait_for_graph()
        g.publish_carm(bag_frames[0].carm_json)
        g.settle(0.3)
        g.feed([f.image for f in frames_in], expect_output=[False] * len(frames_in))
        g.settle(1.0)
        frames = dict(g.frames)
    ambiguous = 0
    for bf in frames_in:
        out = frames[stamp_key(bf.image.header)]
        assert out.status is not None and out.poses is not None
        reports = msg_to_segment_statuses(out.status)
        assert len(reports) == len(DESIGN.segments)
        ok = [r for r in reports if r.status == "ok"]
        ambiguous += sum(r.status == "ambiguous" for r in reports)
        assert len(out.poses.poses) == len(ok)
        assert sorted(r.pose_index for r in ok) == list(range(len(ok)))
        assert all(r.pose_index == -1 for r in reports if r.status != "ok")
        if not ok:  # nothing but ambiguous or failed segments: no path of any kind
            assert not out.targets and out.centerline is None
            assert out.target_paths is None or not any(m.points for m in out.target_paths.markers)
    assert ambiguous > 0  # the bag does have ambiguous segments (else the test is moot)


@pytest.mark.slow
def test_bad_frames_give_diagnostics_and_no_output(bag_frames) -> None:
    good = bag_frames[0].image
    h, w = good.height, good.width
    img = np.frombuffer(bytes(good.data), np.uint16).reshape(h, w)
    rng = np.random.default_rng(5)
    nan = img.astype(np.float32)
    nan[10, 10] = np.nan
    bad = {
        "encoding": image_to_msg(img.astype(np.uint8), "mono8", (1, 0)),
        "size": image_to_msg(img[:256, :256].copy(), "mono16", (2, 0)),
        "nan": image_to_msg(nan, "32FC1", (3, 0)),
        "black": image_to_msg(np.zeros_like(img), "mono16", (4, 0)),
        "no markers": image_to_msg(rng.normal(1000, 5, (h, w)).astype(np.uint16), "mono16", (5, 0)),
    }
    bad["encoding"].encoding = "rgb8"  # a colour frame
    with GraphHarness(132, ros_arguments=REPLAY) as g:
        assert g.wait_for_graph()
        g.publish_carm(bag_frames[0].carm_json)
        g.settle(0.3)
        g.feed([*bad.values(), good, bag_frames[1].image], expect_output=[False] * 5 + [True, True])
        g.settle(1.5)  # the last mesh message
        frames, diags = g.frames, g.diagnostics
        stats = {n.get_name(): n.stats for n in g.nodes}
    for k in range(1, 6):
        assert frames[(k, 0)].poses is None and frames[(k, 0)].centerline is None
    for msg in (good, bag_frames[1].image):
        assert frames[stamp_key(msg.header)].centerline is not None
    rejected = [st.message for d in diags for st in d.status if "rejected" in st.message]
    joined = "\n".join(rejected)
    assert "rgb8" in joined
    assert "256x256" in joined
    assert "finite" in joined or "NaN" in joined
    assert "contrast" in joined
    # A noise-only frame: too few blobs for the detector, detections that look like
    # noise, or blobs no two adjacent segments explain.
    assert any(
        reason in joined
        for reason in (
            "markers found",
            "no stent segment could be posed",
            "look like noise",
            "no two adjacent stent segments",
        )
    ), joined
    assert stats["fluoro_ingest"].rejected == 4
    assert stats["marker_segmentation"].rejected + stats["segment_pose"].rejected == 1
    assert stats["graft_mesh"].frames_out == 2


@pytest.mark.slow
def test_parameters_are_declared_and_changes_validated() -> None:
    with GraphHarness(133) as g:
        ingest, seg, pose, mesh = g.nodes
        d = seg.describe_parameter("threshold")
        assert d.floating_point_range[0].to_value == 1.0 and "threshold" in d.description
        # In range: applied; out of range, bad choice, bad file, read-only: refused.
        assert seg.set_parameters([Parameter("threshold", value=0.6)])[0].successful
        assert seg._detector.detection_threshold == pytest.approx(0.6)
        r = seg.set_parameters([Parameter("threshold", value=1.5)])[0]
        assert not r.successful
        r = pose.set_parameters([Parameter("output_frame", value="map")])[0]
        assert not r.successful and "output_frame" in r.reason
        r = pose.set_parameters([Parameter("design_file", value="/nonexistent.yaml")])[0]
        assert not r.successful and "nonexistent" in r.reason
        assert pose.param("design_file") == "fenestrated"
        r = seg.set_parameters([Parameter("model_path", value="/missing/model.onnx")])[0]
        assert not r.successful and "model" in r.reason
        # The shape classifier of shape-coded designs: on, a missing file refused, off.
        assert not seg._detector.has_shapes
        assert seg.set_parameters([Parameter("shape_classifier", value="default")])[0].successful
        assert seg._detector.shape_classifier is not None and seg._detector.has_shapes
        r = seg.set_parameters([Parameter("shape_classifier", value="/missing/c.onnx")])[0]
        assert not r.successful and "shape classifier" in r.reason
        assert seg._detector.shape_classifier is not None  # the running detector stays
        assert seg.set_parameters([Parameter("shape_classifier", value="")])[0].successful
        assert seg._detector.shape_classifier is None
        r = ingest.set_parameters([Parameter("image_qos", value="reliable")])[0]
        assert not r.successful and "read-only" in r.reason
        assert mesh.set_parameters([Parameter("design_file", value="thoracic")])[0].successful
        assert mesh._design.name == "thoracic"
        assert ingest.set_parameters([Parameter("marker_polarity", value="dark")])[0].successful
        r = ingest.set_parameters([Parameter("marker_polarity", value="inverted")])[0]
        assert not r.successful and "marker_polarity" in r.reason
        assert seg._detector.resample
        assert seg.set_parameters([Parameter("resample", value=False)])[0].successful
        assert not seg._detector.resample
        assert seg._detector.detection_threshold == pytest.approx(0.6)  # the other values kept


def test_ingest_turns_a_dark_marker_frame_into_the_bright_one(bag_frames) -> None:
    from stent_instantiation.nodes.fluoro_ingest import ingest_image

    good = bag_frames[0].image
    img = np.frombuffer(bytes(good.data), np.uint16).reshape(good.height, good.width)
    dark = image_to_msg((65535 - img.astype(np.int64)).astype(np.uint16), "mono16", (1, 0))
    bright = ingest_image(good, None, 1e-6)
    np.testing.assert_allclose(ingest_image(dark, None, 1e-6, "dark"), bright, atol=1e-6)
    assert not np.allclose(ingest_image(dark, None, 1e-6), bright)
    # Raw transmitted intensity (32-bit float, c * exp(-a)): its -log is the log frame.
    raw = (1e4 * np.exp(-img.astype(np.float64) / 8000.0)).astype(np.float32)
    trans = image_to_msg(raw, "32FC1", (1, 0))
    got = ingest_image(trans, None, 1e-9, "transmission")
    np.testing.assert_allclose(got, bright, atol=1e-3)


@pytest.mark.slow
def test_isocenter_output_frame(bag_frames) -> None:
    params = Path(__file__).parents[1] / "data" / "isocenter_params.yaml"
    with GraphHarness(134, params_file=str(params), target_names=HOLES, ros_arguments=REPLAY) as g:
        assert g.nodes[2].param("output_frame") == "carm_isocenter"
        assert g.wait_for_graph()
        g.publish_carm(bag_frames[0].carm_json)
        g.settle(0.3)
        g.feed([f.image for f in bag_frames[:4]])
        assert g.wait_for_paths([f.image for f in bag_frames[:4]], also=("mesh",))
        g.settle(0.5)
        frames = dict(g.frames)
    check_against_truth(
        frames, bag_frames[:4], "carm_isocenter", carm_from_json(bag_frames[0].carm_json)
    )


@pytest.mark.slow
def test_nodes_in_separate_processes(bag_frames, tmp_path: Path, monkeypatch) -> None:
    """Each node its own process (console scripts) and the bag played by `play` in another,
    talking over DDS on loopback; this process records the outputs."""
    env = {
        **os.environ,
        "ROS_DOMAIN_ID": "135",
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "FASTRTPS_DEFAULT_PROFILES_FILE": DDS_PROFILE,
    }
    bindir = Path(sys.executable).parent
    procs = []
    names = ("fluoro_ingest", "marker_segmentation", "segment_pose", "graft_mesh")
    for node in names:
        log = (tmp_path / f"{node}.log").open("w")
        procs.append(
            subprocess.Popen(
                [str(bindir / node), "--ros-args", "-p", "mesh_period_s:=0.0", *REPLAY],
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        )
    try:
        with GraphHarness(135, nodes=(), target_names=HOLES) as g:
            t_end = time.monotonic() + 60
            while g.sink.count_publishers("stent/target_paths") == 0:
                assert time.monotonic() < t_end, [p.poll() for p in procs]
                time.sleep(0.1)
            # Two loops: the first frame may pass before every connection between the
            # processes is matched; the second loop's outputs replace the first's.
            play = subprocess.run(
                [str(bindir / "stent-instantiation"), "play", str(BAG), "--fast", "--loop", "2"],
                env=env,
                capture_output=True,
                text=True,
                timeout=300,
            )
            g.settle(1.0)
            frames = dict(g.frames)
    finally:
        for p in procs:
            p.terminate()
        hung = []
        for node, p in zip(names, procs, strict=True):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                hung.append(f"{node}: {(tmp_path / f'{node}.log').read_text()[-2000:]}")
    assert not hung, f"nodes still running 30 s after SIGTERM: {hung}"
    assert play.returncode == 0, play.stderr
    assert "40 frames" in play.stderr, play.stderr
    check_against_truth(frames, bag_frames, "xray_source")


def test_pose_smoother_averages_and_flags_jumps() -> None:
    rng = np.random.default_rng(0)
    n = 2
    sm = PoseSmoother(n, window=3, jump_mm=5.0, jump_deg=10.0)
    R0 = np.stack([np.eye(3)] * n)
    ts = [np.array([[0.0, 0, 100], [0, 10, 100]]) + rng.normal(0, 0.3, (n, 3)) for _ in range(3)]
    outs = [sm.update(R0, t, np.ones(n, bool)) for t in ts]
    np.testing.assert_allclose(outs[-1].t, np.mean(ts, axis=0), atol=1e-12)
    assert not any(o.jump.any() for o in outs)
    # A 20 mm move of segment 1: flagged, not averaged with the old poses.
    t_jump = ts[-1].copy()
    t_jump[1, 0] += 20.0
    out = sm.update(R0, t_jump, np.ones(n, bool))
    np.testing.assert_array_equal(out.jump, [False, True])
    np.testing.assert_allclose(out.t[1], t_jump[1])
    # An invalid segment gives NaN and keeps its window.
    out = sm.update(R0, t_jump, np.array([True, False]))
    assert np.isnan(out.t[1]).all() and np.isfinite(out.t[0]).all()
    # Chordal mean of rotations about one axis by +-a is the identity.
    a = math.radians(10)
    Rz = lambda x: np.array(  # noqa: E731
        [[math.cos(x), -math.sin(x), 0], [math.sin(x), math.cos(x), 0], [0, 0, 1]]
    )
    np.testing.assert_allclose(chordal_mean(np.stack([Rz(a), Rz(-a)])), np.eye(3), atol=1e-12)
    with pytest.raises(ValueError, match="window"):
        PoseSmoother(2, 0, 1.0, 1.0)


def test_per_node_executors_spin_until_the_context_shuts_down() -> None:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=137)
    nodes = [rclpy.create_node(f"spin_test_{k}", context=ctx) for k in range(2)]
    runner = PerNodeExecutors(nodes, ctx)
    try:
        assert not runner.alive()
        runner.start()
        assert runner.alive()
    finally:
        rclpy.try_shutdown(context=ctx)
        runner.join(2.0)
        runner.shutdown()
        for node in nodes:
            node.destroy_node()
    assert not runner.alive() and runner.error is None


def test_carm_message_parsing() -> None:
    with pytest.raises(ValueError, match="not JSON"):
        carm_from_json("{")
    with pytest.raises(ValueError):
        carm_from_json('{"source_to_detector_mm": -1}')


def test_rclpy_is_not_imported_by_the_core() -> None:
    """Layering (DESIGN.md): the core runs without ROS."""
    code = (
        "import sys, stent_instantiation.pipeline, stent_instantiation.detect, "
        "stent_instantiation.evaluation.protocol, stent_instantiation.pose.smoothing; "
        "bad = [m for m in sys.modules if m.startswith(('rclpy', 'sensor_msgs', 'geometry_msgs'))];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


@pytest.mark.slow
def test_bringup_and_play_commands(tmp_path: Path) -> None:
    """`stent-instantiation bringup` in one process, `play --fast` in another: the frames
    of the shipped bag come back as target paths."""
    env = {
        **os.environ,
        "ROS_DOMAIN_ID": "136",
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "FASTRTPS_DEFAULT_PROFILES_FILE": DDS_PROFILE,
    }
    exe = str(Path(sys.executable).parent / "stent-instantiation")
    log = (tmp_path / "bringup.log").open("w")
    # bringup reads config/pipeline.yaml, whose per-node keys (/**/segment_pose) win over a
    # `-p` on the command line: REPLAY's values go into a copy of the file instead.
    params = yaml.safe_load((DDS_PROFILE_DIR / "pipeline.yaml").read_text(encoding="utf-8"))
    params["/**/fluoro_ingest"]["ros__parameters"]["image_qos"] = "reliable"
    params["/**/segment_pose"]["ros__parameters"]["publish_ambiguous"] = True
    params_file = tmp_path / "pipeline.yaml"
    params_file.write_text(yaml.safe_dump(params), encoding="utf-8")
    bringup = subprocess.Popen(
        [exe, "bringup", "--params", str(params_file)],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        play = subprocess.run(
            [exe, "play", str(BAG), "--fast", "--loop", "2", "--wait-subscribers", "30"],
            env=env,
            capture_output=True,
            text=True,
            timeout=180,
        )
    finally:
        bringup.terminate()
        bringup.wait(timeout=20)
    assert play.returncode == 0, play.stderr
    # Only the very first frame may pass before every connection between the two
    # processes is matched (DDS discovery); every later one comes back.
    assert "40 frames" in play.stderr, play.stderr
    outputs = int(play.stderr.split("outputs ")[1].split(",")[0])
    assert outputs >= 39, play.stderr
    assert bringup.returncode in (0, -15), (tmp_path / "bringup.log").read_text()
