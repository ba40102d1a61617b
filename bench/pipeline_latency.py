"""Benchmark: image-to-target-paths latency of the ROS 2 graph, one process or two.

Usage: .venv/bin/python bench/pipeline_latency.py [--frames 300] [--fps 15] [--processes 1|2]

Renders a simulated fluoroscopy stream (fenestrated graft, 512 x 512 mono16, breathing
and cardiac motion, real-anatomy background) in memory and publishes it at ``--fps`` with
reliable QoS, as a C-arm driver would; latency = arrival of a frame's
``/stent/target_paths`` at this process's subscriber minus the publication of its image.
The nodes run with the shipped ``config/pipeline.yaml`` and ``image_qos: reliable``
(``--image-qos``). The first ``--warmup`` frames of the stream (default 5) are published
before the measured ones and not counted: the graph locks on to the stream on them.

- ``--processes 1``: the four nodes in this process, each on its own executor thread as
  ``bringup`` runs them (``bringup.PerNodeExecutors``), beside the driver.
- ``--processes 2``: this process is only the driver; the four nodes run in a second
  process started exactly as a user starts them, ``stent_instantiation_bringup --params
  config/pipeline.yaml``, with this process's environment (``ROS_DOMAIN_ID``,
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and nothing else unless ``--graph-env``
  adds it (``--driver-env`` sets a variable in this, the driver's, process before ROS
  starts). DDS settings the graph needs are bringup's own (docs/ros.md, "Large images
  between processes").

The reference: the segmentation network alone, an onnxruntime session made as the node
makes it (``make_session`` with the node's ``intra_op_threads`` / ``onnx_spinning`` from
``config/pipeline.yaml``), run on the network inputs of the same frames, before and after
the graph run (in this process, nothing else running). Every latency is also printed as
a ratio to its p50. The per-frame CPU table (``--processes 1``) books each node's
callbacks (``time.thread_time`` around each subscription and timer callback), each node's
spinning thread, and the rest of the process (onnxruntime's worker thread, DDS), and
compares everything but the network with the network's own CPU time per frame.

The machine's reference: a standard U-Net (4 levels, 16-32-64-128, random weights;
``bench/detect.py``'s) run the same way on 15 of the same inputs, before and after the
graph, so that figures from different machines compare (needs torch and onnx, the
``train`` extra, which ``make test`` installs; skipped without them).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np
import yaml

from msg_adapters import image_to_msg
from stent_instantiation.geometry.carm import load_carm
from stent_instantiation.geometry.design import load_design
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.nodes.bringup import NODE_EXECUTORS, default_params_file
from stent_instantiation.progress import progress
from stent_instantiation.sim.stream import FluoroStream

#: The graph's console script, beside this interpreter (the venv's bin/).
BRINGUP = Path(sys.executable).with_name("stent_instantiation_bringup")


def node_params(params_file: Path, node: str) -> dict[str, Any]:
    """The ``/**`` and ``/**/<node>`` parameters of a ROS 2 parameter file."""
    data = yaml.safe_load(params_file.read_text(encoding="utf-8"))
    out: dict[str, Any] = {}
    for key in ("/**", f"/**/{node}"):
        out.update((data.get(key) or {}).get("ros__parameters") or {})
    return out


class _RecordingSession:
    """An onnxruntime session stand-in that keeps the inputs it is run on."""

    def __init__(self, session: Any) -> None:
        self._session = session
        self.feeds: list[dict[str, np.ndarray]] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._session, name)

    def run(self, outputs: Any, feed: dict[str, np.ndarray], *args: Any) -> Any:
        self.feeds.append({k: np.array(v, copy=True) for k, v in feed.items()})
        return self._session.run(outputs, feed, *args)


def network_reference(images: list[np.ndarray], carm: Any, params: dict[str, Any]) -> Any:
    """The node's model, a session made as the node makes it, and each frame's input.

    The inputs are what the node's detector hands the network (its own ``detect``, run
    once per frame through a recording session), so the reference sees the same tensors.
    Returns ``(session, output names, [feed dict per frame])``.
    """
    from stent_instantiation.detect.onnx_backend import MarkerDetector, make_session

    threads = int(params.get("intra_op_threads", 2))
    spinning = bool(params.get("onnx_spinning", False))
    det = MarkerDetector.load(
        params.get("model_path") or None,
        intra_op_threads=threads,
        allow_spinning=spinning,
        fallback=False,
    )
    recorder = _RecordingSession(det.session)
    det.session = recorder
    for image in progress(images, desc="network inputs", unit="frame"):
        det.detect(image, carm)
    session = make_session(det.model_path, threads, spinning)
    outputs = [o.name for o in session.get_outputs()]
    return session, outputs, recorder.feeds


def standard_reference(params: dict[str, Any], feeds: list[dict]) -> Any:
    """The standard U-Net as a session made like the node's and its feeds, or None.

    None (with a line on stderr) when torch / onnx are missing.
    """
    from stent_instantiation.detect.onnx_backend import make_session

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from detect import standard_unet_onnx  # bench/detect.py, beside this file

    channels = int(next(iter(feeds[0].values())).shape[1])
    folder = Path(tempfile.mkdtemp(prefix="standard_unet_"))
    path = standard_unet_onnx(folder, channels)
    if path is None:
        print("(standard U-Net reference skipped: torch and onnx not installed)", file=sys.stderr)
        return None
    threads = int(params.get("intra_op_threads", 2))
    session = make_session(path, threads, bool(params.get("onnx_spinning", False)))
    name = session.get_inputs()[0].name
    outputs = [o.name for o in session.get_outputs()]
    step = max(1, len(feeds) // 15)  # 15 frames each time: it is ~15 x slower than the network
    return session, outputs, [{name: next(iter(f.values()))} for f in feeds[::step]]


def time_network(
    session: Any, outputs: list[str], feeds: list[dict], period_s: float = 0.0
) -> np.ndarray:
    """``(n, 2)``: wall ms and process CPU ms of one ``session.run`` per feed (one warm-up).

    ``period_s`` > 0: one run every ``period_s`` (idle in between, as in a stream) instead
    of back to back.
    """
    session.run(outputs, feeds[0])
    out = np.empty((len(feeds), 2))
    for k, feed in enumerate(feeds):
        c0, t0 = time.process_time(), time.perf_counter()
        session.run(outputs, feed)
        out[k] = (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3
        if period_s > 0.0:
            time.sleep(max(0.0, period_s - (time.perf_counter() - t0)))
    return out


def _proc_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds (user + system) of each thread of process ``pid``, keyed ``comm/tid``."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            stat = (task / "stat").read_text()
        except OSError:
            continue
        comm = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        out[f"{comm}/{task.name}"] = (int(fields[11]) + int(fields[12])) / tick
    return out


def _env_pairs(pairs: list[str]) -> dict[str, str]:
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"expected NAME=VALUE, got {pair!r}")
        out[name] = value
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument(
        "--warmup",
        type=int,
        default=5,
        help="frames of the stream published first and not counted (the graph locks on)",
    )
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--design", default="fenestrated")
    parser.add_argument("--domain-id", type=int, default=151)
    parser.add_argument("--processes", type=int, choices=(1, 2), default=1)
    parser.add_argument(
        "--image-qos",
        choices=("reliable", "sensor_data"),
        default="reliable",
        help="the ingest node's image_qos (the driver always publishes reliable)",
    )
    parser.add_argument(
        "--node-executor",
        choices=list(NODE_EXECUTORS),
        default="single",
        help="each node thread's executor (bringup --node-executor)",
    )
    parser.add_argument(
        "--no-intra-process",
        dest="intra_process",
        action="store_false",
        help="messages between the nodes over DDS (bringup --no-intra-process; default: "
        "handed over in the process)",
    )
    parser.add_argument(
        "--graph-env",
        action="append",
        default=[],
        help="NAME=VALUE added to the graph process's environment (--processes 2)",
    )
    parser.add_argument(
        "--driver-env",
        action="append",
        default=[],
        help="NAME=VALUE set in this (the driver's) process before ROS starts",
    )
    parser.add_argument("--json", default=None, help="also write the numbers here")
    parser.add_argument(
        "--gil-switch-interval-ms",
        type=float,
        default=None,
        help="set Python's GIL switch interval (default: CPython's 5 ms; 1 ms measured worse)",
    )
    parser.add_argument(
        "--ros-param", action="append", default=[], help="NAME:=VALUE for the nodes (repeatable)"
    )
    args = parser.parse_args()
    user_env = dict(os.environ)
    os.environ.update(_env_pairs(args.driver_env))
    load1 = os.getloadavg()[0]

    design = load_design(resolve_design(args.design))
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    stream = FluoroStream(design, carm, fps=args.fps, seed=args.seed)
    t0 = time.perf_counter()
    arrays, images = [], []
    from stent_instantiation.nodes.tools.bag_record import frame_stamp_ns

    total = args.warmup + args.frames
    frames = progress(stream.frames(total), desc="rendering", total=total, unit="frame")
    for k, sf in enumerate(frames):
        ns = frame_stamp_ns(k, args.fps)
        arrays.append(sf.frame.image)
        images.append(image_to_msg(sf.frame.image, "mono16", (ns // 10**9, ns % 10**9)))
    frames.close()
    args.warm_images, images = images[: args.warmup], images[args.warmup :]
    arrays = arrays[args.warmup :]
    print(f"rendered {total} frames ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)

    params_file = default_params_file()
    seg_params = node_params(params_file, "marker_segmentation")
    session, outputs, feeds = network_reference(arrays, carm, seg_params)
    standard = standard_reference(seg_params, feeds)
    net_before = time_network(session, outputs, feeds)
    std_times = [time_network(*standard)] if standard else []

    overrides = tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False)
    with overrides:
        yaml.safe_dump(
            {"/**/fluoro_ingest": {"ros__parameters": {"image_qos": args.image_qos}}}, overrides
        )
    ros = ["--params-file", overrides.name, *[x for a in args.ros_param for x in ("-p", a)]]
    if args.gil_switch_interval_ms is not None:
        sys.setswitchinterval(args.gil_switch_interval_ms / 1e3)
    try:
        if args.processes == 1:
            run = run_one_process(args, params_file, ros, images, carm)
        else:
            run = run_two_processes(args, params_file, ros, images, carm, user_env)
    finally:
        os.unlink(overrides.name)
    net_after = time_network(session, outputs, feeds)
    # The same network paced at the stream's rate (60 runs): what idle time between frames
    # costs it (power management, waking its threads); not the ratios' reference.
    args.paced_ms = float(
        np.median(
            time_network(
                session, outputs, feeds[:: max(1, len(feeds) // 60)], period_s=1.0 / args.fps
            )[:, 0]
        )
    )
    if standard:
        std_times.append(time_network(*standard))
    args.standard_ms = float(np.median(np.concatenate(std_times)[:, 0])) if std_times else None
    report(args, run, net_before, net_after, load1)
    return 0


def run_one_process(args: Any, params_file: Path, ros: list, images: list, carm: Any) -> dict:
    """The graph in this process; latencies, node stats and the CPU bookkeeping."""
    from stent_instantiation.nodes.tools.graph_run import GraphHarness, stamp_key

    with GraphHarness(
        args.domain_id,
        params_file=str(params_file),
        ros_arguments=ros,
        record=("target_paths",),
        node_executor=args.node_executor,
        intra_process=args.intra_process,
        measure_cpu=True,
        keep_messages=False,
    ) as g:
        if not g.wait_for_graph():
            raise SystemExit("the graph did not come up")
        g.publish_carm(json.dumps(carm.to_dict()))
        if not g.prime(images[0], timeout_s=60.0):
            raise SystemExit("no frame came through the graph while priming")
        gc.freeze()  # as bringup does once its nodes are up (docs/ros.md, "Latency")
        g.feed(args.warm_images, rate_hz=args.fps)
        g.settle(0.5)
        cb0, th0 = dict(g.callback_cpu_s), g.thread_cpu_s()
        done0 = {nd.get_name(): nd.stats.frames_in - nd.stats.dropped for nd in g.nodes}
        dropped0 = g.nodes[0].stats.dropped
        rejected0 = sum(n.stats.rejected for n in g.nodes)
        proc0, main0 = time.process_time(), time.thread_time()
        t_start = time.perf_counter()
        g.feed(images, rate_hz=args.fps)
        g.settle(1.0)
        wall = time.perf_counter() - t_start
        proc, main = time.process_time() - proc0, time.thread_time() - main0
        cb = {k: v - cb0[k] for k, v in g.callback_cpu_s.items()}
        th1 = g.thread_cpu_s()
        th = {k: th1[k] - th0[k] for k in th1 if k in th0}
        lat = np.array([g.frames[stamp_key(m.header)].latency_ms for m in images])
        stages = {
            n.get_name(): {k: round(v, 2) for k, v in n.stats.percentiles().items()}
            for n in g.nodes
        }
        dropped = g.nodes[0].stats.dropped - dropped0
        rejected = sum(n.stats.rejected for n in g.nodes) - rejected0
        done = {
            nd.get_name(): max(1, nd.stats.frames_in - nd.stats.dropped - done0[nd.get_name()])
            for nd in g.nodes
        }
    # Per frame processed: a node's own CPU over the frames it processed (not dropped),
    # the process's over the frames that came out as target paths.
    n = max(1, int(np.isfinite(lat).sum()))
    nodes_thread = sum(v for k, v in th.items() if k != "graph_harness")
    harness = th.get("graph_harness", 0.0) + main
    cpu = {
        "callback_ms": {k: 1e3 * v / done[k] for k, v in cb.items()},
        "thread_ms": {k: 1e3 * v / done.get(k, n) for k, v in th.items()},
        "driver_ms": 1e3 * harness / n,
        "other_threads_ms": 1e3 * (proc - nodes_thread - harness) / n,
        "graph_ms": 1e3 * (proc - harness) / n,
    }
    return {
        "label": f"one process, 4 nodes ({args.node_executor} executors, {_hops(args)})",
        "lat": lat,
        "wall": wall,
        "stages": stages,
        "dropped": dropped,
        "rejected": rejected,
        "cpu": cpu,
    }


def run_two_processes(
    args: Any, params_file: Path, ros: list, images: list, carm: Any, user_env: dict
) -> dict:
    """This process drives ``stent_instantiation_bringup`` running in a second process."""
    from stent_instantiation.nodes.tools.graph_run import GraphHarness, stamp_key

    env = {
        **user_env,
        "ROS_DOMAIN_ID": str(args.domain_id),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"],
        **_env_pairs(args.graph_env),
    }
    cmd = [str(BRINGUP), "--params", str(params_file)]
    cmd += ["--node-executor", args.node_executor]
    cmd += [] if args.intra_process else ["--no-intra-process"]
    cmd += ["--ros-args", *ros]
    log = tempfile.TemporaryFile("w+")
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        with GraphHarness(
            args.domain_id, nodes=(), record=("target_paths",), keep_messages=False
        ) as g:
            gc.freeze()  # as bringup does once its nodes are up (docs/ros.md, "Latency")
            if not g.wait_for_graph(timeout_s=60.0):
                raise SystemExit("the graph process did not come up")
            g.publish_carm(json.dumps(carm.to_dict()))
            if not g.prime(images[0], timeout_s=60.0):
                raise SystemExit("no frame came through the graph process while priming")
            g.feed(args.warm_images, rate_hz=args.fps)
            g.settle(1.5)  # a diagnostics period: the counts after priming and warming up
            counts0 = g.node_counts()
            cpu0 = _proc_cpu_s(proc.pid)
            t_start = time.perf_counter()
            g.feed(images, rate_hz=args.fps)
            g.settle(1.0)
            wall = time.perf_counter() - t_start
            cpu1 = _proc_cpu_s(proc.pid)
            g.settle(1.5)
            counts1 = g.node_counts()
            lat = np.array([g.frames[stamp_key(m.header)].latency_ms for m in images])
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.seek(0)
        lines = [ln.rstrip() for ln in log if "bringup" in ln or "DDS" in ln or "Fast" in ln]
        log.close()
    n = max(1, int(np.isfinite(lat).sum()))  # per frame that came out as target paths
    threads = {k: 1e3 * (v - cpu0.get(k, 0.0)) / n for k, v in cpu1.items()}
    delta = {
        node: {k: v - counts0.get(node, {}).get(k, 0) for k, v in c.items()}
        for node, c in counts1.items()
    }
    ingest = delta.get("/fluoro_ingest", {})
    return {
        "label": f"two processes, driver and bringup ({args.node_executor} executors, "
        f"{_hops(args)})",
        "lat": lat,
        "wall": wall,
        "stages": {},
        "arrived": ingest.get("frames_in"),
        "dropped": ingest.get("dropped"),
        "rejected": sum(c.get("rejected", 0) for c in delta.values()) if delta else None,
        "cpu": {"graph_ms": sum(threads.values()), "graph_threads_ms": threads},
        "graph_log": lines[:8],
        "graph_env": _env_pairs(args.graph_env),
        "driver_env": _env_pairs(args.driver_env),
    }


def _hops(args: Any) -> str:
    """How the nodes pass messages, for the table's label."""
    return "intra-process hand-off" if args.intra_process else "DDS between the nodes"


def cpu_rows(cpu: dict, net_cpu: float) -> list[tuple[str, float]]:
    """The CPU table's rows: ``(what, ms per frame)``."""
    rows: list[tuple[str, float]] = []
    for name, ms in cpu.get("callback_ms", {}).items():
        rows.append((f"{name} callbacks", ms))
    for name, ms in cpu.get("thread_ms", {}).items():
        if name != "graph_harness":
            # with the hand-off, a frame's later stages run in the ingest node's thread
            rows.append((f"{name} thread (its executor and the callbacks it runs)", ms))
    if "other_threads_ms" in cpu:
        rows.append(
            ("other threads of the graph (onnxruntime worker, DDS)", cpu["other_threads_ms"])
        )
    for name, ms in sorted(cpu.get("graph_threads_ms", {}).items(), key=lambda kv: -kv[1])[:8]:
        rows.append((f"graph process thread {name}", ms))
    rows.append(("the graph in all (its process's threads but the driver's)", cpu["graph_ms"]))
    rows.append(("the network alone", net_cpu))
    rows.append(
        ("everything except the network (graph - network alone)", cpu["graph_ms"] - net_cpu)
    )
    return rows


def report(args: Any, run: dict, net_before: np.ndarray, net_after: np.ndarray, load1: float):
    """Print the tables (and write ``--json``)."""
    lat = run["lat"]
    got = np.isfinite(lat)
    p50, p95, p99 = np.percentile(lat[got], [50, 95, 99]) if got.any() else (np.nan,) * 3
    net = np.concatenate([net_before, net_after])
    ref = float(np.median(net[:, 0]))
    net_cpu = float(np.median(net[:, 1]))
    print(
        f"\n{os.cpu_count()} cores (load average {load1:.2f} at start); {args.design}, "
        f"{args.frames} frames 512 x 512 at {args.fps:g} fps (driver reliable, ingest "
        f"{args.image_qos}), GIL switch interval {sys.getswitchinterval() * 1e3:g} ms, "
        f"{run['wall']:.1f} s"
    )
    for key in ("driver_env", "graph_env"):
        if run.get(key):
            print(f"{key.replace('_', ' ')}: {run[key]}")
    for line in run.get("graph_log", []):
        print(f"graph process: {line}")
    print(
        "\nreference: the network alone (same session options, same frames' inputs): p50 "
        f"{np.median(net_before[:, 0]):.1f} ms before the graph run, "
        f"{np.median(net_after[:, 0]):.1f} ms after; p50 of both {ref:.1f} ms (CPU "
        f"{net_cpu:.1f} ms per run)"
    )
    in_graph = run["stages"].get("marker_segmentation", {}).get("detect_network_p50_ms")
    print(
        f"the network alone paced at {args.fps:g} fps (one run per frame period, idle in "
        f"between): p50 {args.paced_ms:.1f} ms = {args.paced_ms / ref:.2f} x the reference"
        + (f"; inside the graph: p50 {in_graph:.1f} ms" if in_graph else "")
    )
    if args.standard_ms is not None:
        print(
            "machine reference: a standard U-Net 16-32-64-128 (same session options, same "
            f"inputs, before and after): p50 {args.standard_ms:.1f} ms = "
            f"{args.standard_ms / ref:.2f} x the network"
        )
    print()
    lost = len(lat) - int(got.sum())
    why = ""
    if run.get("arrived") is not None:
        why = f" (reached ingest {run['arrived']}/{len(lat)}, "
    elif run["dropped"] is not None:
        why = " ("
    if run["dropped"] is not None:
        why += f"dropped by ingest {run['dropped']}, rejected {run['rejected']})"
    print("| latency image -> target paths | p50 (ms) | p95 (ms) | p99 (ms) | frames out | lost |")
    print("|---|---|---|---|---|---|")
    print(
        f"| {run['label']} | {p50:.1f} | {p95:.1f} | {p99:.1f} | {got.sum()}/{len(lat)} | "
        f"{lost}{why} |"
    )
    print(
        f"| ratio to the network's p50 | {p50 / ref:.2f} x | {p95 / ref:.2f} x | "
        f"{p99 / ref:.2f} x | | |"
    )
    cpu = run["cpu"]
    print(
        "\n| CPU per frame processed (a node: per frame it processed; the graph: per frame "
        "out) | ms | ratio to the network alone's CPU |"
    )
    print("|---|---|---|")
    for name, ms in cpu_rows(cpu, net_cpu):
        print(f"| {name} | {ms:.1f} | {ms / net_cpu:.2f} |")
    if "driver_ms" in cpu:
        print(f"(the driver and its subscriber, not counted above: {cpu['driver_ms']:.1f} ms)")
    if run["stages"]:
        cb = {name: s.get("callback_p50_ms", 0.0) for name, s in run["stages"].items()}
        print("\n| node | callback p50 (ms) | ratio to the network's p50 |")
        print("|---|---|---|")
        for name, ms in cb.items():
            print(f"| {name} | {ms:.1f} | {ms / ref:.2f} |")
        print("\nper-stage p50 / p95 (ms):")
        for name, s in run["stages"].items():
            print(f"  {name}: {s}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(
                {
                    "frames": args.frames,
                    "fps": args.fps,
                    "processes": args.processes,
                    "label": run["label"],
                    "latency_ms": {"p50": p50, "p95": p95, "p99": p99},
                    "latency_per_frame_ms": [None if not np.isfinite(x) else float(x) for x in lat],
                    "network_p50_ms": ref,
                    "network_paced_p50_ms": args.paced_ms,
                    "network_cpu_ms": net_cpu,
                    "standard_unet_p50_ms": args.standard_ms,
                    "lost": lost,
                    "arrived": run.get("arrived"),
                    "dropped": run["dropped"],
                    "rejected": run["rejected"],
                    "cpu_ms_per_frame": cpu,
                    "stages": run["stages"],
                },
                f,
                indent=1,
            )


if __name__ == "__main__":
    sys.exit(main())
