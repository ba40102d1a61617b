"""Benchmark: one 512 x 512 mono16 image between two processes, DDS alone.

Usage: .venv/bin/python bench/transport_probe.py [--frames 150] [--fps 15]
    [--qos reliable|sensor_data] [--echo-env NAME=VALUE] [--driver-env NAME=VALUE]

The driver (this process) publishes ``fluoro/image_raw`` (reliable, as a C-arm driver or
a bag player does) at ``--fps``; an echo process (this script with ``--role echo``,
started here with this environment plus ``--echo-env``) subscribes to it with the ingest
node's QoS (``--qos``: the ingest node's ``image_qos`` choices, depth 10) and answers
each image with its header on ``probe/echo`` (reliable, small). Prints the round trip
(image out, header back) p50 / p99 and how many images came through. It isolates the
transport options of docs/ros.md, "Large images between processes", from the graph's
own time (``bench/pipeline_latency.py --processes 2`` measures both together).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np


def _qos(kind: str) -> object:
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    if kind == "sensor_data":
        profile = QoSProfile(depth=10)
        profile.reliability = qos_profile_sensor_data.reliability
        return profile
    return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def echo(args: argparse.Namespace) -> int:
    """The echo process: every image's header back on ``probe/echo``."""
    import rclpy
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header

    rclpy.init(domain_id=args.domain_id)
    node = rclpy.create_node("transport_probe_echo")
    pub = node.create_publisher(Header, "probe/echo", 50)
    node.create_subscription(
        Image, "fluoro/image_raw", lambda m: pub.publish(m.header), _qos(args.qos)
    )
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def drive(args: argparse.Namespace) -> dict:
    """Start the echo process, publish the frames, collect the round trips (ms)."""
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header

    env = {**os.environ, **dict(p.split("=", 1) for p in args.echo_env)}
    cmd = [sys.executable, __file__, "--role", "echo", "--qos", args.qos]
    cmd += ["--domain-id", str(args.domain_id)]
    child = subprocess.Popen(cmd, env=env)
    os.environ.update(dict(p.split("=", 1) for p in args.driver_env))
    rclpy.init(domain_id=args.domain_id)
    node = rclpy.create_node("transport_probe_driver")
    pub = node.create_publisher(
        Image, "fluoro/image_raw", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    )
    sent: dict[int, float] = {}
    back: dict[int, float] = {}

    def on_echo(h: Header) -> None:
        back[h.stamp.nanosec] = time.monotonic()

    node.create_subscription(Header, "probe/echo", on_echo, 50)
    ex = SingleThreadedExecutor()
    ex.add_node(node)

    def run() -> None:
        try:
            ex.spin()
        except rclpy.executors.ExternalShutdownException:
            pass

    spin = threading.Thread(target=run, daemon=True)
    spin.start()
    rng = np.random.default_rng(0)
    img = Image(height=512, width=512, encoding="mono16", step=1024)
    img.data = rng.integers(0, 4096, 512 * 512, dtype=np.uint16).tobytes()
    try:
        t_end = time.monotonic() + 30.0
        k = 10**8  # warm-up stamps, not counted
        while time.monotonic() < t_end and not any(s >= 10**8 for s in back):
            img.header.stamp.nanosec = k
            pub.publish(img)
            k += 1
            time.sleep(0.2)
        time.sleep(0.5)
        period = 1.0 / args.fps
        t_next = time.monotonic()
        for k in range(args.frames):
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            t_next += period
            img.header.stamp.nanosec = k
            sent[k] = time.monotonic()
            pub.publish(img)
        time.sleep(1.5)
    finally:
        child.terminate()
        child.wait(10)
        rclpy.try_shutdown()
        spin.join(2.0)
    rtt = np.array([(back[k] - sent[k]) * 1e3 for k in sent if k in back])
    return {"sent": len(sent), "received": len(rtt), "rtt_ms": rtt}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--role", choices=("driver", "echo"), default="driver")
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument("--qos", choices=("reliable", "sensor_data"), default="reliable")
    parser.add_argument("--domain-id", type=int, default=152)
    parser.add_argument("--echo-env", action="append", default=[], help="NAME=VALUE (echo side)")
    parser.add_argument(
        "--driver-env", action="append", default=[], help="NAME=VALUE (this, the driver, side)"
    )
    args = parser.parse_args()
    if args.role == "echo":
        return echo(args)
    r = drive(args)
    rtt = r["rtt_ms"]
    p50, p99 = np.percentile(rtt, [50, 99]) if len(rtt) else (np.nan, np.nan)
    print(
        f"qos {args.qos}, driver env {args.driver_env or '-'}, echo env {args.echo_env or '-'}: "
        f"{r['received']}/{r['sent']} images came through, round trip p50 {p50:.2f} ms, "
        f"p99 {p99:.2f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
