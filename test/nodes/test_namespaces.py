"""Namespaces: two graphs (biplane) in one process and one DDS domain, each on its own topics.

The bringup graph under ``/cath1`` and a second one under ``/cath2`` share a context
(domain 87); each gets frames of its own and must answer on its own topics only, with
the input image's ``frame_id`` on its outputs. A node started with ``-r __ns:=/cath3``
(domain 88) lives under it. ``/diagnostics`` stays absolute.
"""

from __future__ import annotations

import copy
import os
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.context import Context

from msg_adapters import DiagnosticLevel, msg_to_segment_statuses
from stent_instantiation.nodes.bringup import add_bringup_arguments, create_pipeline, ros_args
from stent_instantiation.nodes.tools.graph_run import GraphHarness, read_bag_frames, stamp_key

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
BAG = Path(__file__).parents[1] / "data" / "sim_fenestrated.mcap"
# publish_ambiguous: the shipped bag's segments are all ambiguous until #15 calibrates
# `ok`; with the safe default (false) the graphs would answer with no pose at all.
ARGS = (
    "-p",
    "image_qos:=reliable",
    "-p",
    "mesh_period_s:=0.0",
    "-p",
    "publish_ambiguous:=true",
)
CATH1_FRAME = "cath1_xray_optical"


@pytest.fixture(scope="module")
def biplane():
    """Two graphs, /cath1 and /cath2, in one context; frames 0-1 to cath1, 2-3 to cath2."""
    frames = read_bag_frames(str(BAG))[:4]
    ctx = Context()
    rclpy.init(context=ctx, domain_id=87, args=ros_args(None, ARGS))
    graphs = {}
    try:
        for ns in ("/cath1", "/cath2"):
            graphs[ns] = GraphHarness(87, namespace=ns, context=ctx)
        for g in graphs.values():
            assert g.wait_for_graph(20.0)
            g.publish_carm(frames[0].carm_json)
        time.sleep(0.3)
        cath1 = []
        for f in frames[:2]:
            image = copy.deepcopy(f.image)
            image.header.frame_id = CATH1_FRAME  # a driver's camera frame
            cath1.append(image)
        graphs["/cath1"].feed(cath1, timeout_s=10.0)
        graphs["/cath2"].feed([f.image for f in frames[2:]], timeout_s=10.0)
        time.sleep(0.5)
        yield graphs, frames
    finally:
        rclpy.try_shutdown(context=ctx)
        for g in graphs.values():
            g.close()


def answered(g: GraphHarness) -> set:
    return {k for k, out in g.frames.items() if out.poses is not None or out.centerline}


def test_each_graph_answers_on_its_own_topics_only(biplane) -> None:
    graphs, frames = biplane
    keys = [stamp_key(f.image.header) for f in frames]
    assert answered(graphs["/cath1"]) == set(keys[:2])
    assert answered(graphs["/cath2"]) == set(keys[2:])
    for ns, g in graphs.items():
        for key in answered(g):
            out = g.frames[key]
            assert out.status is not None and out.mesh is not None and out.target_paths
            assert len(msg_to_segment_statuses(out.status)) == 5
        assert [n.get_namespace() for n in g.nodes] == [ns] * 4
        # Every output topic of the graph is under its namespace; none at the root.
        for topic in ("stent/image", "stent/segment_poses", "stent/graft_mesh_shape"):
            infos = g.sink.get_publishers_info_by_topic(f"{ns}/{topic}")
            assert {i.node_namespace for i in infos} == {ns}, topic
            assert g.sink.get_publishers_info_by_topic(f"/{topic}") == []


def test_the_input_frame_id_is_the_source_frame_of_the_outputs(biplane) -> None:
    graphs, _ = biplane
    for ns, frame_id in (("/cath1", CATH1_FRAME), ("/cath2", "xray_source")):
        g = graphs[ns]
        for key in answered(g):
            out = g.frames[key]
            for msg in (out.markers_2d, out.labeled, out.status, out.poses, out.centerline):
                assert msg.header.frame_id == frame_id, (ns, type(msg).__name__)
            assert {m.header.frame_id for m in out.target_paths.markers} == {frame_id}
            assert np.isfinite([p.position.z for p in out.poses.poses]).all()


def test_diagnostics_stay_absolute_and_name_their_node(biplane) -> None:
    graphs, _ = biplane
    g = graphs["/cath1"]
    infos = g.sink.get_publishers_info_by_topic("/diagnostics")
    assert {i.node_namespace for i in infos} >= {"/cath1", "/cath2"}
    for node in [*graphs["/cath1"].nodes, *graphs["/cath2"].nodes]:
        node.publish_diagnostics()
    time.sleep(0.5)
    seen = {
        (st.name, dict((kv.key, kv.value) for kv in st.values)["node"])
        for d in g.diagnostics
        for st in d.status
        if st.name.startswith("segment_pose: ")
    }
    assert ("segment_pose: segment poses", "/cath1/segment_pose") in seen
    assert ("segment_pose: segment poses", "/cath2/segment_pose") in seen


def test_a_ns_remapping_moves_a_node_and_its_topics() -> None:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=88, args=ros_args(None, ("-r", "__ns:=/cath3")))
    try:
        (node,) = create_pipeline(ctx, names=["fluoro_ingest"])
        assert node.get_fully_qualified_name() == "/cath3/fluoro_ingest"
        name = node.get_name()
        t_end = time.monotonic() + 5.0
        while True:  # the graph cache learns of the node's own topics within moments
            subs = {t for t, _ in node.get_subscriber_names_and_types_by_node(name, "/cath3")}
            pubs = {t for t, _ in node.get_publisher_names_and_types_by_node(name, "/cath3")}
            if "/diagnostics" in pubs or time.monotonic() > t_end:
                break
            time.sleep(0.05)
        assert {"/cath3/fluoro/image_raw", "/cath3/fluoro/carm", "/cath3/stent/centerline"} <= subs
        assert {"/cath3/stent/image", "/diagnostics"} <= pubs
        # the image's sibling CameraInfo in, the intrinsics used out: both in the namespace
        assert "/cath3/fluoro/camera_info" in subs and "/cath3/stent/camera_info" in pubs
        # No frame yet: the summary is STALE, named "<node>: <task>".
        assert node.summary_level() == (DiagnosticLevel.STALE, "waiting for input")
        assert node.diagnostic_name() == "fluoro_ingest: image ingest"
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_bringup_has_a_namespace_option() -> None:
    import argparse

    parser = argparse.ArgumentParser()
    add_bringup_arguments(parser)
    assert parser.parse_args(["--namespace", "/cath1"]).namespace == "/cath1"
    assert parser.parse_args([]).namespace is None
