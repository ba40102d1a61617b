"""config/pipeline.yaml lists every parameter the nodes declare, with a value of its type."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from stent_instantiation.nodes import fluoro_ingest, graft_mesh, marker_segmentation, segment_pose
from stent_instantiation.nodes.pipeline_node import COMMON_PARAMS

CONFIG = Path(__file__).parents[2] / "config" / "pipeline.yaml"
NODE_PARAMS = {
    "fluoro_ingest": fluoro_ingest.PARAMS,
    "marker_segmentation": marker_segmentation.PARAMS,
    "segment_pose": segment_pose.PARAMS,
    "graft_mesh": graft_mesh.PARAMS,
}


@pytest.mark.parametrize("node", list(NODE_PARAMS))
def test_the_parameter_file_lists_every_parameter_of_each_node(node: str) -> None:
    doc = yaml.safe_load(CONFIG.read_text(encoding="utf-8"))
    common = doc["/**"]["ros__parameters"]
    own = doc[f"/**/{node}"]["ros__parameters"]
    assert not set(common) & set(own), "a parameter listed twice"
    values = {**common, **own}
    declared = {p.name: p for p in (*COMMON_PARAMS, *NODE_PARAMS[node])}
    for name in set(own) | {p.name for p in COMMON_PARAMS}:
        assert name in declared, f"{node}: {name} is not a parameter of the node"
    for name, param in declared.items():
        assert name in values, f"{node}: {name} missing from {CONFIG.name}"
        # ROS takes a parameter's type from its default: an int is refused for a double
        assert type(values[name]) is type(param.default), (name, values[name], param.default)


def test_the_lifecycle_and_camera_info_parameters_keep_their_defaults() -> None:
    doc = yaml.safe_load(CONFIG.read_text(encoding="utf-8"))
    assert doc["/**"]["ros__parameters"]["autostart"] is True
    ingest = doc["/**/fluoro_ingest"]["ros__parameters"]
    assert ingest["camera_info_required"] is False
    assert ingest["camera_info_tolerance_px"] == 0.5
    assert doc["/**/segment_pose"]["ros__parameters"]["publish_ambiguous"] is False  # safe
