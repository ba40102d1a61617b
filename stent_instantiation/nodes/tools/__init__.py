"""Tools around the ROS 2 graph: bag record and play, an in-process graph harness, the demo job.

Owns ``bag_record`` (a simulated fluoroscopy stream written as a rosbag2 MCAP bag,
``record-sim``; layout in docs/bags.md), ``bag_play`` (a bag published into a running
graph, ``play``), ``graph_run`` (:class:`GraphHarness`: the graph in this process, fed
frame by frame, every output recorded by stamp; used by the tests, the latency benchmark
and the demo), ``graph_accuracy`` (one frame's outputs against the bag's ground truth)
and ``demo_job`` (``make demo``: record, run, report).

May import: the core, ``msg_adapters``, ``stent_instantiation.nodes``, rclpy, rosbags
(``stent_instantiation.cli`` for the shared ``record-sim`` options, and
``stent_instantiation.evaluation`` for the demo report's accuracy and pictures). Nothing outside
this package imports it but the command line (lazily), tests and benchmarks.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from stent_instantiation.lazy_exports import lazy_exports

#: Public name -> the module that defines it (imported on first use, PEP 562): importing
#: one tool or node module does not load the whole graph.
_PUBLIC = {
    "BagPlayer": "stent_instantiation.nodes.tools.bag_play",
    "BagPlayError": "stent_instantiation.nodes.tools.bag_play",
    "PlayOptions": "stent_instantiation.nodes.tools.bag_play",
    "PlayStats": "stent_instantiation.nodes.tools.bag_play",
    "add_play_arguments": "stent_instantiation.nodes.tools.bag_play",
    "message_class": "stent_instantiation.nodes.tools.bag_play",
    "open_bag": "stent_instantiation.nodes.tools.bag_play",
    "run_play": "stent_instantiation.nodes.tools.bag_play",
    "TOPICS": "stent_instantiation.nodes.tools.bag_record",
    "BagError": "stent_instantiation.nodes.tools.mcap_check",
    "VerifiedBag": "stent_instantiation.nodes.tools.bag_verify",
    "verify_bag": "stent_instantiation.nodes.tools.bag_verify",
    "BagRecordError": "stent_instantiation.nodes.tools.bag_record",
    "RecordResult": "stent_instantiation.nodes.tools.bag_record",
    "add_record_sim_arguments": "stent_instantiation.nodes.tools.bag_record",
    "camera_info_msg": "stent_instantiation.nodes.tools.bag_record",
    "frame_stamp_ns": "stent_instantiation.nodes.tools.bag_record",
    "record_sim": "stent_instantiation.nodes.tools.bag_record",
    "run_record_sim": "stent_instantiation.nodes.tools.bag_record",
    "run_demo_job": "stent_instantiation.nodes.tools.demo_job",
    "FrameAccuracy": "stent_instantiation.nodes.tools.graph_accuracy",
    "frame_accuracy": "stent_instantiation.nodes.tools.graph_accuracy",
    "BagFrame": "stent_instantiation.nodes.tools.graph_run",
    "FrameOutputs": "stent_instantiation.nodes.tools.graph_run",
    "GraphHarness": "stent_instantiation.nodes.tools.graph_run",
    "read_bag_frames": "stent_instantiation.nodes.tools.graph_run",
    "stamp_key": "stent_instantiation.nodes.tools.graph_run",
}

__all__ = [
    "TOPICS",
    "BagError",
    "BagFrame",
    "BagPlayError",
    "BagPlayer",
    "BagRecordError",
    "FrameAccuracy",
    "FrameOutputs",
    "GraphHarness",
    "PlayOptions",
    "PlayStats",
    "RecordResult",
    "VerifiedBag",
    "add_play_arguments",
    "add_record_sim_arguments",
    "camera_info_msg",
    "frame_accuracy",
    "frame_stamp_ns",
    "message_class",
    "open_bag",
    "read_bag_frames",
    "record_sim",
    "run_demo_job",
    "run_play",
    "run_record_sim",
    "stamp_key",
    "verify_bag",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from stent_instantiation.nodes.tools.bag_play import (
        BagPlayer,
        BagPlayError,
        PlayOptions,
        PlayStats,
        add_play_arguments,
        message_class,
        open_bag,
        run_play,
    )
    from stent_instantiation.nodes.tools.bag_record import (
        TOPICS,
        BagRecordError,
        RecordResult,
        add_record_sim_arguments,
        camera_info_msg,
        frame_stamp_ns,
        record_sim,
        run_record_sim,
    )
    from stent_instantiation.nodes.tools.bag_verify import VerifiedBag, verify_bag
    from stent_instantiation.nodes.tools.demo_job import run_demo_job
    from stent_instantiation.nodes.tools.graph_accuracy import FrameAccuracy, frame_accuracy
    from stent_instantiation.nodes.tools.graph_run import (
        BagFrame,
        FrameOutputs,
        GraphHarness,
        read_bag_frames,
        stamp_key,
    )
    from stent_instantiation.nodes.tools.mcap_check import BagError

__getattr__, __dir__ = lazy_exports(__name__, _PUBLIC)
