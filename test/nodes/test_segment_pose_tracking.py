"""``segment_pose`` tracks a stream: lock-on, resets (gap, lifecycle, design), shape probabilities.

The node is driven directly (its frame callback on clouds built by ``msg_adapters``), no
graph: ROS_DOMAIN_ID 63 on loopback.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from rclpy.context import Context

from msg_adapters import MarkerDetections, markers_to_cloud, msg_to_segment_statuses
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import resolve_carm, resolve_design
from stent_instantiation.nodes.segment_pose import SegmentPoseNode
from stent_instantiation.sim.detections import synthetic_detections
from stent_instantiation.sim.stream import FluoroStream, move_scene

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
DOMAIN = 63


@pytest.fixture
def node():
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    n = SegmentPoseNode(context=ctx)
    if not n.active:
        n.autostart()
    published: list = []
    n._pub_status.publish = published.append  # the statuses, as sent
    n.published = published
    yield n
    n.destroy_node()
    rclpy.shutdown(context=ctx)


def _clouds(n_frames: int, fps: float = 15.0, shape_probs: bool = False):
    design = load_design(resolve_design("fenestrated"))
    carm = load_carm(resolve_carm("flat_panel_512"))
    stream = FluoroStream(design, carm, seed=321, fps=fps)
    rng = np.random.default_rng(321)
    for k in range(n_frames):
        m = stream.motion_at(stream.time_s(k))
        scene = move_scene(stream.base_scene, m.R, m.t_mm)
        truth = synthetic_detections(scene.deployment.marker_positions, carm, rng, 0.5)
        probs = rng.dirichlet(np.ones(5), size=len(truth.uv)) if shape_probs else None
        ns = round(1e9 * k / fps)
        stamp = Time(sec=100 + ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        yield markers_to_cloud(MarkerDetections(truth.uv, shape_probs=probs), stamp)


def _statuses(node) -> list[str]:
    return [str(r.status) for r in msg_to_segment_statuses(node.published[-1])]


def test_the_node_locks_on_and_reports_ok_segments(node) -> None:
    for cloud in _clouds(4):
        node._process(cloud)
    assert node._tracker is not None and node._tracker.state.locked
    assert node._locks == 1 and node._releases == 0
    assert "ok" in _statuses(node)
    values = node.diagnostic_values()
    assert values["tracking_locked"] and values["tracking_locks"] == 1


def test_a_gap_a_transition_and_a_new_design_reset_the_tracker(node) -> None:
    clouds = list(_clouds(3))
    node._process(clouds[0])
    node._process(clouds[1])
    first = node._tracker
    assert first.state.locked
    late = clouds[2]
    late.header.stamp.sec += 5  # a 5 s gap: a new stream
    node._process(late)
    # the stream is forgotten (the same design and view reuse the tracker object, reset):
    # one frame seen since the reset, locked again on it
    assert node._locks == 2
    assert node._tracker.state.frame == 1 and node._tracker.state.locked_frames == 0
    node.on_transition()  # what activate / deactivate call
    assert node._tracker is None
    node._process(clouds[0])
    assert node._tracker is first and node._tracker.state.frame == 1
    node.apply_parameters({"design_file": "fenestrated"})
    assert node._tracker is None
    node._process(clouds[1])  # a new design (object): a new tracker for it
    assert node._tracker is not first and node._tracker.design is node._design


def test_shape_probabilities_travel_to_the_tracker(node) -> None:
    for cloud in _clouds(2, shape_probs=True):  # a plain design: accepted, not used
        node._process(cloud)
    assert node._tracker.state.locked


def test_tracking_off_classifies_every_frame(node) -> None:
    node.apply_parameters({"tracking": False})
    node.set_parameters([rclpy.parameter.Parameter("tracking", value=False)])
    for cloud in _clouds(2):
        node._process(cloud)
    assert node._tracker is None


def test_the_tracker_and_pattern_model_are_built_at_configure(node) -> None:
    from stent_instantiation.classify import pattern

    # configure built the tracker of the design and the C-arm file's view, and with it
    # the design's pattern model (shared with the cold classification): the first frame
    # does not pay for them
    _, spare = node._spare_tracker
    assert spare.design is node._design and not spare.state.locked
    assert pattern._MODEL_CACHE[id(node._design)][0] is node._design
    node._process(next(_clouds(1)))
    assert node._tracker is spare
    # a new design (object) gets its own at once, before any frame
    node.apply_parameters({"design_file": "fenestrated"})
    assert node._spare_tracker[1] is not spare
    assert node._spare_tracker[1].design is node._design
    assert pattern._MODEL_CACHE[id(node._design)][0] is node._design
