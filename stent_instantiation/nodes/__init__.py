"""ROS 2 nodes: thin wrappers (parameters, topics, diagnostics) around the core.

Owns the graph's four nodes, upstream first: ``fluoro_ingest`` (validate and normalise
each frame), ``marker_segmentation`` (the marker detector), ``segment_pose``
(classification, RPnP, per-segment statuses) and ``graft_mesh`` (shape, mesh, centreline,
target paths); their base class and QoS profiles (``pipeline_node``: declared parameters,
frame ids, counters, latency, ``/diagnostics``); the C-arm view they share
(``carm_source``, ``fluoro/carm``); and ``bringup`` (the nodes composed in one process,
one executor per node, a namespace for all, the console scripts). ``tools/`` drives the
graph: bags, a harness, the demo job. Topic names are relative (namespaces apply), but
``/diagnostics``. Topics, parameters and QoS: docs/ros.md.

May import: the core, ``msg_adapters``, rclpy and the ROS message packages. The only
layer that imports rclpy; the core never imports this package. Each node is a class that
can be composed into one process (``bringup``) or run alone through its console script.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from stent_instantiation.lazy_exports import lazy_exports

#: Public name -> the module that defines it (imported on first use, PEP 562): importing
#: one tool or node module does not load the whole graph.
_PUBLIC = {
    "NODE_CLASSES": "stent_instantiation.nodes.bringup",
    "PerNodeExecutors": "stent_instantiation.nodes.bringup",
    "create_pipeline": "stent_instantiation.nodes.bringup",
    "ros_args": "stent_instantiation.nodes.bringup",
    "spin": "stent_instantiation.nodes.bringup",
    "CARM_TOPIC": "stent_instantiation.nodes.carm_source",
    "CArmSource": "stent_instantiation.nodes.carm_source",
    "carm_from_json": "stent_instantiation.nodes.carm_source",
    "FluoroIngestNode": "stent_instantiation.nodes.fluoro_ingest",
    "ingest_image": "stent_instantiation.nodes.fluoro_ingest",
    "GraftMeshNode": "stent_instantiation.nodes.graft_mesh",
    "topic_name": "stent_instantiation.nodes.graft_mesh",
    "MarkerSegmentationNode": "stent_instantiation.nodes.marker_segmentation",
    "COMMON_PARAMS": "stent_instantiation.nodes.pipeline_node",
    "DEFAULT_HARDWARE_ID": "stent_instantiation.nodes.pipeline_node",
    "DIAGNOSTICS_TOPIC": "stent_instantiation.nodes.pipeline_node",
    "LATCHED_QOS": "stent_instantiation.nodes.pipeline_node",
    "RELIABLE_QOS": "stent_instantiation.nodes.pipeline_node",
    "FrameRejectedError": "stent_instantiation.nodes.pipeline_node",
    "NodeStats": "stent_instantiation.nodes.pipeline_node",
    "Param": "stent_instantiation.nodes.pipeline_node",
    "PipelineNode": "stent_instantiation.nodes.pipeline_node",
    "image_qos": "stent_instantiation.nodes.pipeline_node",
    "SegmentPoseNode": "stent_instantiation.nodes.segment_pose",
}

__all__ = [
    "CARM_TOPIC",
    "COMMON_PARAMS",
    "DEFAULT_HARDWARE_ID",
    "DIAGNOSTICS_TOPIC",
    "LATCHED_QOS",
    "NODE_CLASSES",
    "RELIABLE_QOS",
    "CArmSource",
    "FluoroIngestNode",
    "FrameRejectedError",
    "GraftMeshNode",
    "MarkerSegmentationNode",
    "NodeStats",
    "Param",
    "PerNodeExecutors",
    "PipelineNode",
    "SegmentPoseNode",
    "carm_from_json",
    "create_pipeline",
    "image_qos",
    "ingest_image",
    "ros_args",
    "spin",
    "topic_name",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from stent_instantiation.nodes.bringup import (
        NODE_CLASSES,
        PerNodeExecutors,
        create_pipeline,
        ros_args,
        spin,
    )
    from stent_instantiation.nodes.carm_source import CARM_TOPIC, CArmSource, carm_from_json
    from stent_instantiation.nodes.fluoro_ingest import FluoroIngestNode, ingest_image
    from stent_instantiation.nodes.graft_mesh import GraftMeshNode, topic_name
    from stent_instantiation.nodes.marker_segmentation import MarkerSegmentationNode
    from stent_instantiation.nodes.pipeline_node import (
        COMMON_PARAMS,
        DEFAULT_HARDWARE_ID,
        DIAGNOSTICS_TOPIC,
        LATCHED_QOS,
        RELIABLE_QOS,
        FrameRejectedError,
        NodeStats,
        Param,
        PipelineNode,
        image_qos,
    )
    from stent_instantiation.nodes.segment_pose import SegmentPoseNode

__getattr__, __dir__ = lazy_exports(__name__, _PUBLIC)
