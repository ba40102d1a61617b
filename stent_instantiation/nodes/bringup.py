"""Run the graph: all four nodes in one process (``bringup``) or one node alone.

``stent-instantiation bringup --params config/pipeline.yaml`` composes ``fluoro_ingest``,
``marker_segmentation``, ``segment_pose`` and ``graft_mesh`` in one process, each node on
its own thread with its own single-threaded executor (:class:`PerNodeExecutors`), or on
one ``MultiThreadedExecutor`` (``--executor multi``). The nodes hand messages to each
other in the process (:mod:`stent_instantiation.nodes.intra_process`; a frame's whole
chain runs in the ingest node's thread), DDS only carrying what subscribers outside the
process need; ``--no-intra-process``: every message over DDS, the stages of consecutive
frames overlapping on the nodes' threads. Every node also runs alone
as its own console script (``ros2 run stent_instantiation segment_pose --ros-args
--params-file config/pipeline.yaml``); separate processes talk over DDS.

DDS: before ROS starts, ``bringup`` and every node script point Fast DDS at the shipped
large-image profile (``config/fastdds_large_images.xml``, :func:`set_dds_environment`)
unless the user set a DDS configuration, and say so on stderr (docs/ros.md, "Large images
between processes").

The parameter file is a standard ROS 2 one (``/**:`` keys so remapped namespaces still
match), applied through ``--ros-args --params-file``.

Namespaces: every topic but ``/diagnostics`` is relative, so ``bringup --namespace
/cath1`` (or ``create_pipeline(..., namespace="/cath1")``, or ``--ros-args -r
__ns:=/cath1``) runs a graph that reads ``/cath1/fluoro/image_raw`` and publishes
``/cath1/stent/...``; two C-arms (biplane) run two such graphs side by side.

Errors at start-up: the scripts (``<node>_main``, :func:`bringup_main`) go through the
node scripts' error boundary (:mod:`stent_instantiation.nodes.script_boundary`): a bad
parameter file, parameter, design or C-arm file is exit status 2 with one line naming it;
anything else is an internal error, exit status 1 ("internal error: ... please
report"), the traceback with ``--debug`` or ``STENT_INSTANTIATION_DEBUG=1``.
"""

from __future__ import annotations

import argparse
import errno
import gc
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.exceptions import ParameterException
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

from stent_instantiation.io.resources import config_dir
from stent_instantiation.nodes.fluoro_ingest import FluoroIngestNode
from stent_instantiation.nodes.graft_mesh import GraftMeshNode
from stent_instantiation.nodes.intra_process import IntraProcessBus
from stent_instantiation.nodes.marker_segmentation import MarkerSegmentationNode
from stent_instantiation.nodes.pipeline_node import PipelineNode
from stent_instantiation.nodes.script_boundary import (
    ConfigureError,
    ParameterError,
    debug_requested,
    init_ros,
    is_bad_input,
    run_script,
)
from stent_instantiation.nodes.segment_pose import SegmentPoseNode

#: The graph's nodes, upstream first.
NODE_CLASSES: dict[str, type[PipelineNode]] = {
    "fluoro_ingest": FluoroIngestNode,
    "marker_segmentation": MarkerSegmentationNode,
    "segment_pose": SegmentPoseNode,
    "graft_mesh": GraftMeshNode,
}


#: docs/ros.md, "Large images between processes": the variable bringup and the node
#: scripts set for their own process, and the shipped profile it names.
DDS_PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
DDS_PROFILE_NAME = "fastdds_large_images.xml"
#: Any of these set (the user's own DDS configuration): nothing is set.
DDS_USER_VARIABLES = (
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "FASTDDS_DEFAULT_PROFILES_FILE",
    "FASTDDS_BUILTIN_TRANSPORTS",
)
#: RMW implementations the profile is for (unset: Jazzy's default, Fast DDS).
FASTDDS_RMWS = ("", "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")


def dds_profile() -> Path:
    """The shipped Fast DDS profile for large images (``config/fastdds_large_images.xml``)."""
    return config_dir() / DDS_PROFILE_NAME


def set_dds_environment(environ: Any = None) -> str | None:
    """Point Fast DDS at the large-image profile in this process unless the user chose.

    Must run before ``rclpy.init`` (Fast DDS reads the variable when it makes the first
    participant). Sets :data:`DDS_PROFILE_VARIABLE` in ``environ`` (default
    ``os.environ``) only when none of :data:`DDS_USER_VARIABLES` is set and the RMW is
    Fast DDS. Returns the line to log (what was set, or why nothing was), None when
    another RMW is in use.
    """
    env = os.environ if environ is None else environ
    rmw = env.get("RMW_IMPLEMENTATION", "")
    if rmw not in FASTDDS_RMWS:
        return None
    user = [name for name in DDS_USER_VARIABLES if env.get(name)]
    if user and env[user[0]] == str(dds_profile()):  # set by the launch files
        return f"DDS: {user[0]}={env[user[0]]} (the shipped large-image profile)"
    if user:
        return (
            f"DDS: {user[0]} is set ({env[user[0]]}); the shipped large-image profile is not used"
        )
    env[DDS_PROFILE_VARIABLE] = str(dds_profile())
    return (
        f"DDS: {DDS_PROFILE_VARIABLE}={env[DDS_PROFILE_VARIABLE]} for this process (a 16 MiB "
        "shared-memory segment for 512 x 512 mono16 images; set it, "
        "FASTDDS_DEFAULT_PROFILES_FILE or FASTDDS_BUILTIN_TRANSPORTS yourself to choose; "
        "a driver in another process needs it too: docs/ros.md)"
    )


def _init_ros_with_dds(args: Sequence[str], prog: str) -> None:
    """:func:`set_dds_environment`, ``init_ros(args)``, then its line as a ROS INFO log.

    The line goes through the ROS logger (console and log files, like the nodes' own
    lines), not onto ``sys.stderr``, which stays for the one-line errors of the script.
    """
    line = set_dds_environment()
    init_ros(args)
    if line:
        rclpy.logging.get_logger(prog).info(line)


def default_params_file() -> Path:
    """The shipped ``config/pipeline.yaml``."""
    return config_dir() / "pipeline.yaml"


def ros_args(params_file: str | Path | None, extra: Sequence[str] = ()) -> list[str]:
    """``rclpy.init`` arguments applying a parameter file (checked to exist)."""
    args = ["stent-instantiation"]
    ros: list[str] = []
    if params_file is not None:
        path = Path(params_file)
        if not path.is_file():
            raise FileNotFoundError(errno.ENOENT, "parameter file not found", str(path))
        ros += ["--params-file", str(path)]
    ros += list(extra)
    return args + (["--ros-args", *ros] if ros else [])


def create_pipeline(
    context: Context | None = None,
    names: Sequence[str] | None = None,
    namespace: str | None = None,
    autostart: bool | None = None,
    intra_process: bool = True,
    **kwargs: Any,
) -> list[PipelineNode]:
    """The graph's nodes (all, or ``names``, upstream first), created in ``context``.

    ``intra_process`` (default True): the nodes share one
    :class:`~stent_instantiation.nodes.intra_process.IntraProcessBus`, so a message from
    one to another is handed over in the process, not through DDS (docs/ros.md,
    "Intra-process hand-off"); False: every message goes over DDS.

    A node that fails to start (bad design file, say) destroys the ones already made and
    re-raises. ``namespace`` (e.g. ``"/cath1"``; None or ``""``: the root, or whatever a
    ``__ns`` remapping says) applies to every node, and with it to every topic but
    ``/diagnostics``. ``autostart`` overrides the nodes' ``autostart`` parameter (None:
    the parameter, true unless a parameter file or ``-p autostart:=false`` says so;
    False: the nodes stay unconfigured for a lifecycle manager, :func:`drive_lifecycle`).
    ``kwargs`` go to every node's constructor (``parameter_overrides``, ...).

    Raises:
        ValueError: an unknown node name.
        ParameterError: a node refused a parameter value (type, range), naming it.
    """
    if namespace:
        kwargs["namespace"] = namespace
    if autostart is not None:
        overrides = list(kwargs.get("parameter_overrides") or [])
        kwargs["parameter_overrides"] = [*overrides, Parameter("autostart", value=autostart)]
    if intra_process:
        kwargs["intra_process_bus"] = IntraProcessBus()
    nodes: list[PipelineNode] = []
    try:
        for name in names or NODE_CLASSES:
            if name not in NODE_CLASSES:
                raise ValueError(f"unknown node {name!r}; known: {', '.join(NODE_CLASSES)}")
            nodes.append(NODE_CLASSES[name](context=context, **kwargs))
    except Exception as exc:
        for node in nodes:
            node.destroy_node()
        if isinstance(exc, ParameterException):  # bad input: the parameter file or -p
            raise ParameterError(f"bad parameter of node {name!r}: {exc}") from exc
        raise
    return nodes


#: The transitions ``drive_lifecycle`` runs for ``bringup --lifecycle auto``.
BRINGUP_TRANSITIONS = ("configure", "activate")


def drive_lifecycle(nodes: Sequence[PipelineNode], transitions: Sequence[str]) -> None:
    """Run lifecycle ``transitions`` on every node, as a lifecycle manager would.

    ``configure`` and ``cleanup`` go upstream first; ``activate`` goes downstream first
    (every consumer is processing before its producer starts), ``deactivate`` upstream
    first (a producer stops before its consumers).

    Raises:
        RuntimeError: a transition failed (naming the node and the reason); a
            :class:`~stent_instantiation.nodes.script_boundary.ConfigureError` (bad
            input) when ``configure`` refused the node's input (design, C-arm file).
        ValueError: an unknown transition.
    """
    known = {"configure", "activate", "deactivate", "cleanup", "shutdown"}
    for name in transitions:
        if name not in known:
            raise ValueError(f"transition must be one of {', '.join(sorted(known))}, got {name!r}")
        order = list(reversed(nodes)) if name == "activate" else list(nodes)
        for node in order:
            try:
                result = getattr(node, f"trigger_{name}")()
            except Exception as exc:  # rclpy: not a valid transition from this state
                raise RuntimeError(
                    f"{node.get_name()}: {name} failed: not valid in state "
                    f"{node.lifecycle_state()!r} ({exc})"
                ) from exc
            if result != TransitionCallbackReturn.SUCCESS:
                reason = node.configure_error if name == "configure" else None
                message = f"{node.get_name()}: {name} failed" + (f": {reason}" if reason else "")
                if reason is not None and is_bad_input(reason):
                    raise ConfigureError(message) from reason
                raise RuntimeError(message) from reason


#: Executor kinds of :class:`PerNodeExecutors` (``bringup --node-executor``).
NODE_EXECUTORS = ("single", "events")


def make_node_executor(kind: str, context: Context | None = None) -> Any:
    """A one-node executor: ``"single"`` (``SingleThreadedExecutor``) or ``"events"``.

    ``"events"`` is ``rclpy.experimental.EventsExecutor`` (its wait loop in C++; docs/ros.md,
    "Executors", has the measured comparison).

    Raises:
        ValueError: an unknown kind.
    """
    if kind == "single":
        return SingleThreadedExecutor(context=context)
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    raise ValueError(f"node executor must be one of {', '.join(NODE_EXECUTORS)}, got {kind!r}")


class PerNodeExecutors:
    """One single-node executor per node, each spinning on its own thread.

    The nodes' callbacks run in parallel as with a ``MultiThreadedExecutor`` (each node's
    callbacks stay serialised), but every thread blocks in its own wait set. rclpy 7.1's
    ``MultiThreadedExecutor`` re-polls its wait set while callbacks are running; with
    four busy nodes on two cores that polling holds the GIL and roughly doubled the
    image-to-paths latency here (docs/ros.md, "Executors"). ``kind``: the executor of
    each thread (:func:`make_node_executor`: ``"single"``, the default, or ``"events"``).
    """

    def __init__(
        self, nodes: Sequence[Any], context: Context | None = None, kind: str = "single"
    ) -> None:
        self._context = context
        self.kind = kind
        self._executors = []
        for node in nodes:
            ex = make_node_executor(kind, context)
            ex.add_node(node)
            self._executors.append(ex)
        self._names = [n.get_name() for n in nodes]
        self._threads = [
            threading.Thread(target=self._run, args=(ex,), daemon=True, name=f"spin-{name}")
            for ex, name in zip(self._executors, self._names, strict=True)
        ]
        self.error: BaseException | None = None
        self._stop = threading.Event()

    def _run(self, executor: Any) -> None:
        ok = self._context.ok if self._context is not None else rclpy.ok
        try:
            while ok() and not self._stop.is_set():
                executor.spin_once(timeout_sec=0.1)
        except (ExternalShutdownException, KeyboardInterrupt):
            return
        except Exception as exc:  # shutdown races end the thread; others are reported
            if ok():
                self.error = exc

    def start(self) -> None:
        """Start every node's thread."""
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        """Make every thread end after its current wait (the context keeps running)."""
        self._stop.set()

    def alive(self) -> bool:
        """True while any node's thread still spins (they end when the context shuts down)."""
        return any(t.is_alive() for t in self._threads)

    def join(self, timeout_s: float | None = None) -> None:
        """Wait for the threads, each up to ``timeout_s`` seconds (None: until it ends)."""
        for t in self._threads:
            t.join(timeout_s)

    def thread_cpu_s(self) -> dict[str, float]:
        """CPU time (s) each node's spinning thread has used so far, by node name.

        The thread's own CPU clock (callbacks and the executor's waiting alike; not the
        threads a callback hands work to, such as onnxruntime's). A thread not running
        (not started, ended) is left out.
        """
        out = {}
        for name, t in zip(self._names, self._threads, strict=True):
            if t.ident is None or not t.is_alive():
                continue
            try:
                out[name] = time.clock_gettime(time.pthread_getcpuclockid(t.ident))
            except (OSError, ProcessLookupError):  # ended meanwhile
                continue
        return out

    def shutdown(self) -> None:
        """Shut the executors down (after the context, or the threads keep spinning)."""
        for ex in self._executors:
            ex.shutdown(timeout_sec=1.0)


def spin(
    nodes: Sequence[Any],
    context: Context | None = None,
    threads: int = 4,
    executor: str = "per-node",
    node_executor: str = "single",
) -> int:
    """Spin ``nodes`` until shutdown or Ctrl-C; returns 0 (or 130 on Ctrl-C).

    ``executor``: ``"per-node"`` (:class:`PerNodeExecutors`, the default, each thread's
    executor of kind ``node_executor``) or ``"multi"`` (one ``MultiThreadedExecutor``
    with ``threads`` threads). Start-up's objects (modules, models, designs) are moved
    into the permanent generation first (``gc.freeze``): a full garbage collection during
    the stream then scans only what the frames make (docs/ros.md, "Latency").
    """
    gc.freeze()
    try:
        if executor == "multi":
            multi = MultiThreadedExecutor(num_threads=threads, context=context)
            for node in nodes:
                multi.add_node(node)
            try:
                multi.spin()
            finally:
                multi.shutdown()
        elif executor == "per-node":
            per_node = PerNodeExecutors(nodes, context, kind=node_executor)
            per_node.start()
            try:
                while per_node.alive():
                    per_node.join(0.2)
            finally:
                rclpy.try_shutdown(context=context)
                per_node.join(2.0)
                per_node.shutdown()
        else:
            raise ValueError(f"executor must be 'per-node' or 'multi', got {executor!r}")
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return 0


def run_bringup(args: argparse.Namespace) -> int:
    """``stent-instantiation bringup``: the whole graph in this process.

    Sets the large-image Fast DDS profile first unless the user chose (:func:`set_dds_environment`).
    """
    _init_ros_with_dds(ros_args(args.params, args.ros_args or ()), "bringup")
    lifecycle = getattr(args, "lifecycle", "auto")
    nodes: list[PipelineNode] = []
    try:
        nodes = create_pipeline(
            names=args.nodes,
            namespace=args.namespace,
            autostart=False,
            intra_process=getattr(args, "intra_process", True),
        )
        if lifecycle == "auto":
            drive_lifecycle(nodes, BRINGUP_TRANSITIONS)
    except Exception:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        raise
    state = "running" if lifecycle == "auto" else "unconfigured, waiting for a lifecycle manager"
    print(
        f"bringup: {', '.join(n.get_fully_qualified_name() for n in nodes)} {state} "
        f"(parameters {args.params}); Ctrl-C stops",
        file=sys.stderr,
    )
    return spin(
        nodes,
        threads=args.threads,
        executor=args.executor,
        node_executor=getattr(args, "node_executor", "single"),
    )


def add_bringup_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``bringup``."""
    parser.add_argument(
        "--params",
        type=Path,
        default=default_params_file(),
        help="ROS 2 parameter file (default: the shipped config/pipeline.yaml)",
    )
    parser.add_argument(
        "--nodes",
        nargs="+",
        choices=list(NODE_CLASSES),
        default=None,
        help="run only these nodes (default: all four)",
    )
    parser.add_argument(
        "--namespace",
        default=None,
        help="ROS namespace of every node and topic but /diagnostics (e.g. /cath1; "
        "default: the root, or a __ns remapping)",
    )
    parser.add_argument(
        "--lifecycle",
        choices=["auto", "manual"],
        default="auto",
        help="auto: bringup configures and activates every node (default); manual: the "
        "nodes stay unconfigured for a lifecycle manager (lifecycle_msgs/srv/ChangeState "
        "on <node>/change_state)",
    )
    parser.add_argument(
        "--executor",
        choices=["per-node", "multi"],
        default="per-node",
        help="one single-threaded executor per node on its own thread (default), or one "
        "MultiThreadedExecutor",
    )
    parser.add_argument(
        "--node-executor",
        choices=list(NODE_EXECUTORS),
        default="single",
        help="with --executor per-node, each thread's executor: single "
        "(SingleThreadedExecutor, default) or events (rclpy.experimental.EventsExecutor)",
    )
    parser.add_argument(
        "--threads", type=int, default=4, help="MultiThreadedExecutor threads (default 4)"
    )
    parser.add_argument(
        "--no-intra-process",
        dest="intra_process",
        action="store_false",
        help="send every message between the nodes over DDS (default: handed over in the "
        'process; docs/ros.md, "Intra-process hand-off")',
    )
    parser.add_argument(
        "--ros-args",
        nargs=argparse.REMAINDER,
        default=None,
        help="further ROS arguments (remappings: -r /fluoro/image_raw:=/my/image)",
    )


def _node_main(name: str, argv: Sequence[str] | None = None) -> int:
    """One node alone (its console script); ROS arguments as usual after ``--ros-args``.

    ``--debug`` before ``--ros-args`` (or ``STENT_INSTANTIATION_DEBUG=1``) prints the
    traceback of an internal error; exit statuses: module docstring.
    """
    debug, args = debug_requested(sys.argv if argv is None else argv)

    def command() -> int:
        _init_ros_with_dds(args, name)
        try:
            nodes = create_pipeline(names=[name])
        except BaseException:
            rclpy.try_shutdown()
            raise
        return spin(nodes, threads=2)

    return run_script(name, command, debug)


def bringup_main(argv: Sequence[str] | None = None) -> int:
    """Console script ``stent_instantiation_bringup``: ``stent-instantiation bringup``.

    Takes the options of :func:`add_bringup_arguments` and ``--debug``; ROS arguments
    after ``--ros-args`` (as ``launch_ros`` passes them: ``-r __ns:=/cath1``,
    ``--params-file``). Exit statuses: module docstring.
    """
    prog = "stent_instantiation_bringup"
    parser = argparse.ArgumentParser(prog=prog, description="the whole graph in one process")
    add_bringup_arguments(parser)
    parser.add_argument(
        "--debug",
        action="store_true",
        help="print the traceback of an internal error (also: STENT_INSTANTIATION_DEBUG=1)",
    )
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    debug = args.debug or debug_requested([])[0]
    return run_script(prog, lambda: run_bringup(args), debug)


def fluoro_ingest_main() -> int:
    """Console script ``fluoro_ingest``."""
    return _node_main("fluoro_ingest")


def marker_segmentation_main() -> int:
    """Console script ``marker_segmentation``."""
    return _node_main("marker_segmentation")


def segment_pose_main() -> int:
    """Console script ``segment_pose``."""
    return _node_main("segment_pose")


def graft_mesh_main() -> int:
    """Console script ``graft_mesh``."""
    return _node_main("graft_mesh")
