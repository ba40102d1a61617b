"""Soak benchmark: N frames through the per-frame path, bad frames interleaved.

Usage: .venv/bin/python bench/soak.py [--frames 5000] [--bad-every 5] [--json out.json]

The per-frame path of the graph, without the ROS transport (on 2 shared cores the graph
itself is too slow for 5,000 frames in minutes): each frame is a ``sensor_msgs/Image``
handed to a worker thread (as a node's executor thread would run it), which does what the
nodes do, with their code and default parameters:

1. ``fluoro_ingest.ingest_image``: encoding and layout (``msg_adapters.msg_to_image``),
   size against the C-arm, finite values, dynamic range, normalisation;
2. ``MarkerDetector.detect`` (the shipped ONNX model) and the segmentation node's
   ``min_markers`` / ``max_markers`` checks;
3. ``Instantiator.solve`` (noise test, classification, poses, plausibility, shape),
   warm-started from the previous frame's result, as the pose node does.

A frame ends either *published* (``solve`` returned an instantiation) or *rejected* (a
documented error: ``FrameRejectedError`` or a ``StentInstantiationError``, with its
reason); anything else is an *internal error*. *Lost* frames are those sent to the worker
that never ended either way; *thread exceptions* are counted by ``threading.excepthook``.

Frames come from small pools made once (so the run costs only the per-frame path): 8
rendered frames of a simulated stream (fenestrated graft, ``flat_panel_512``, real-anatomy
background, breathing), 4 noise frames (Gaussian, uniform, salt and pepper, smooth
blobs) and the malformed kinds below. Every ``--bad-every``-th frame is bad, cycling
through the bad kinds. RSS (``/proc/self/statm``) is sampled every ``--sample-every``
frames; its slope after ``--warmup`` frames is a least-squares line, reported in MB
(10^6 bytes) per 1,000 frames (the target is <= 1).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import re
import sys
import threading
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np
from sensor_msgs.msg import Image

from msg_adapters import image_to_msg
from stent_instantiation import Instantiator, MarkerDetector, load_carm, load_design
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design
from stent_instantiation.nodes.fluoro_ingest import ingest_image
from stent_instantiation.nodes.pipeline_node import FrameRejectedError
from stent_instantiation.sim.stream import FluoroStream

#: The bad frame kinds, in the order they are interleaved.
BAD_KINDS = (
    "noise",
    "wrong_dtype",
    "wrong_shape",
    "nan",
    "empty",
    "truncated",
    "constant",
)
#: Node defaults (fluoro_ingest, marker_segmentation).
MIN_DYNAMIC_RANGE = 1e-6
MIN_MARKERS = 4
MAX_MARKERS = 200
PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


def _msg(data: bytes, height: int, width: int, encoding: str, step: int) -> Image:
    msg = Image()
    msg.height, msg.width, msg.encoding, msg.step = height, width, encoding, step
    msg.is_bigendian = 0
    msg.header.frame_id = "xray_source"
    msg.data = data
    return msg


def bad_frames(width: int, height: int, rng: np.random.Generator) -> dict[str, list[Image]]:
    """A few malformed (or content-free) frames of each kind."""
    stamp = (0, 0)
    noise = [
        rng.normal(30000, 4000, (height, width)).clip(0, 65535).astype(np.uint16),
        rng.integers(0, 65536, (height, width)).astype(np.uint16),
        np.where(rng.random((height, width)) < 0.02, 65535, 20000).astype(np.uint16),
    ]
    blobs = np.zeros((height, width))
    for _ in range(150):
        v, u = rng.integers(0, height), rng.integers(0, width)
        blobs[max(v - 2, 0) : v + 3, max(u - 2, 0) : u + 3] += rng.uniform(2000, 9000)
    noise.append((blobs + rng.normal(20000, 500, (height, width))).clip(0, 65535).astype(np.uint16))
    good = noise[0]
    nan = good.astype(np.float32)
    nan[rng.integers(0, height, 50), rng.integers(0, width, 50)] = np.nan
    full = good.tobytes()
    return {
        "noise": [image_to_msg(n, "mono16", stamp) for n in noise],
        "wrong_dtype": [
            _msg(good.astype(np.float64).tobytes(), height, width, "64FC1", 8 * width),
            _msg(
                np.repeat(good[..., None], 3, 2).astype(np.uint8).tobytes(),
                height,
                width,
                "rgb8",
                3 * width,
            ),
        ],
        "wrong_shape": [
            image_to_msg(good[: height // 2, : width - 7], "mono16", stamp),
            image_to_msg(good[:1, :], "mono16", stamp),
        ],
        "nan": [image_to_msg(nan, "32FC1", stamp)],
        "empty": [_msg(b"", 0, 0, "mono16", 0), _msg(b"", height, width, "mono16", 2 * width)],
        "truncated": [
            _msg(full[: len(full) // 2], height, width, "mono16", 2 * width),
            _msg(full[:-1], height, width, "mono16", 2 * width),
        ],
        "constant": [image_to_msg(np.zeros((height, width), np.uint16), "mono16", stamp)],
    }


def _reason(exc: BaseException) -> str:
    """The reason with numbers replaced by '#' (so that reasons of one kind group)."""
    text = " ".join(str(exc).split())
    text = re.sub(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e[-+]?\d+)?(?![\w.])", "#", text)
    return f"{type(exc).__name__}: {text[:110]}"


@dataclass
class Tally:
    """What the worker saw, per frame kind."""

    published: Counter = field(default_factory=Counter)
    rejected: Counter = field(default_factory=Counter)
    reasons: dict = field(default_factory=lambda: defaultdict(Counter))
    internal: list = field(default_factory=list)
    done: int = 0
    rss: list = field(default_factory=list)  # (frames done, bytes)
    ms: list = field(default_factory=list)


class Worker:
    """The per-frame path in one thread, fed by a queue (module docstring)."""

    def __init__(self, design, carm, detector, sample_every: int) -> None:
        self.carm = carm
        self.detector = detector
        self.instantiator = Instantiator(design, carm)
        self.previous = None
        self.sample_every = sample_every
        self.tally = Tally()
        self.queue: queue.Queue = queue.Queue(maxsize=4)
        self.thread = threading.Thread(target=self._run, name="soak-worker", daemon=True)

    def _frame(self, msg: Image) -> None:
        image = ingest_image(msg, (self.carm.width, self.carm.height), MIN_DYNAMIC_RANGE)
        det = self.detector.detect(image, self.carm)
        if len(det) < MIN_MARKERS:
            raise FrameRejectedError(f"{len(det)} markers found, fewer than min_markers")
        if len(det) > MAX_MARKERS:
            raise FrameRejectedError(f"{len(det)} markers found, more than max_markers")
        try:
            self.previous = self.instantiator.solve(
                det.uv, scores=det.score, previous=self.previous
            )
        except StentInstantiationError:
            self.previous = None
            raise

    def _run(self) -> None:
        t = self.tally
        while True:
            item = self.queue.get()
            if item is None:
                return
            kind, msg = item
            start = time.perf_counter()
            try:
                self._frame(msg)
                t.published[kind] += 1
            except (FrameRejectedError, StentInstantiationError) as exc:
                t.rejected[kind] += 1
                t.reasons[kind][_reason(exc)] += 1
            except Exception as exc:  # an internal error: what the soak is looking for
                t.internal.append((kind, f"{type(exc).__name__}: {exc}"[:200]))
            t.ms.append(1e3 * (time.perf_counter() - start))
            t.done += 1
            if t.done % self.sample_every == 0:
                t.rss.append((t.done, rss_bytes()))


def _put(worker: Worker, item: object) -> bool:
    """Hand ``item`` to the worker; False if its thread is no longer running."""
    while worker.thread.is_alive():
        try:
            worker.queue.put(item, timeout=1.0)
            return True
        except queue.Full:
            continue
    return False


def rss_slope_mb_per_1000(samples: list[tuple[int, int]], warmup: int) -> float:
    pts = np.array([s for s in samples if s[0] > warmup], dtype=float)
    if len(pts) < 3:
        return float("nan")
    slope = np.polyfit(pts[:, 0], pts[:, 1], 1)[0]
    return float(slope * 1000 / 1e6)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5000)
    parser.add_argument("--bad-every", type=int, default=5, help="every k-th frame is bad")
    parser.add_argument("--warmup", type=int, default=500, help="frames before the RSS fit")
    parser.add_argument("--sample-every", type=int, default=50, help="frames between RSS samples")
    parser.add_argument("--pool", type=int, default=8, help="rendered good frames")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    parser.add_argument("--json", default=None, help="also write the numbers here")
    args = parser.parse_args()

    thread_exceptions: list[str] = []

    def count_exception(a: threading.ExceptHookArgs) -> None:
        thread_exceptions.append(f"{a.exc_type.__name__}: {a.exc_value}")

    threading.excepthook = count_exception
    design = load_design(resolve_design("fenestrated"))
    carm = load_carm(resolve_carm(DEFAULT_CARM))
    t0 = time.perf_counter()
    stream = FluoroStream(design, carm, seed=args.seed)
    good = [image_to_msg(f.frame.image, "mono16", (0, 0)) for f in stream.frames(args.pool)]
    bad = bad_frames(carm.width, carm.height, np.random.default_rng(args.seed))
    detector = MarkerDetector.load(None, intra_op_threads=args.threads, allow_spinning=False)
    print(
        f"pools ready in {time.perf_counter() - t0:.1f} s; RSS {rss_bytes() / 1e6:.0f} MB",
        file=sys.stderr,
    )

    worker = Worker(design, carm, detector, args.sample_every)
    worker.thread.start()
    sent: Counter = Counter()
    use: Counter = Counter()
    t_start = time.perf_counter()
    for k in range(args.frames):
        if args.bad_every and k % args.bad_every == args.bad_every - 1:
            kind = BAD_KINDS[(k // args.bad_every) % len(BAD_KINDS)]
            pool = bad[kind]
        else:
            kind, pool = "good", good
        msg = pool[use[kind] % len(pool)]
        use[kind] += 1
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 66_666_667, 10**9)
        if not _put(worker, (kind, msg)):
            break  # the worker thread died (counted as a thread exception; the rest is lost)
        sent[kind] += 1
        if (k + 1) % 500 == 0:
            print(
                f"  {k + 1} frames, {time.perf_counter() - t_start:.0f} s, "
                f"RSS {rss_bytes() / 1e6:.0f} MB",
                file=sys.stderr,
            )
    _put(worker, None)
    worker.thread.join(timeout=600)
    wall = time.perf_counter() - t_start
    t = worker.tally
    lost = (
        sum(sent.values()) - sum(t.published.values()) - sum(t.rejected.values()) - len(t.internal)
    )
    slope = rss_slope_mb_per_1000(t.rss, args.warmup)
    kinds = ["good", *BAD_KINDS]
    print(
        f"\nsoak: {args.frames} frames in {wall:.0f} s "
        f"({np.median(t.ms):.0f} ms median per frame, core path, one worker thread)"
    )
    print(
        f"RSS: {t.rss[0][1] / 1e6:.0f} MB at frame {t.rss[0][0]}, {t.rss[-1][1] / 1e6:.0f} MB "
        f"at {t.rss[-1][0]}; slope after {args.warmup} frames: {slope:+.2f} MB / 1000 frames"
    )
    print(
        f"lost: {lost}; internal errors: {len(t.internal)}; thread exceptions: "
        f"{len(thread_exceptions)}"
    )
    print("\n| kind | sent | published | rejected | reasons (count) |\n|---|---|---|---|---|")
    for kind in kinds:
        reasons = "; ".join(f"{r} ({n})" for r, n in t.reasons[kind].most_common(3))
        print(f"| {kind} | {sent[kind]} | {t.published[kind]} | {t.rejected[kind]} | {reasons} |")
    for kind, text in t.internal[:10]:
        print(f"internal error on a {kind} frame: {text}")
    for text in thread_exceptions[:10]:
        print(f"thread exception: {text}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "frames": args.frames,
                    "wall_s": wall,
                    "median_ms": float(np.median(t.ms)),
                    "rss_slope_mb_per_1000_frames": slope,
                    "rss_samples": t.rss,
                    "lost": lost,
                    "internal_errors": t.internal,
                    "thread_exceptions": thread_exceptions,
                    "sent": dict(sent),
                    "published": dict(t.published),
                    "rejected": dict(t.rejected),
                    "reasons": {k: dict(v) for k, v in t.reasons.items()},
                },
                f,
                indent=1,
            )
    ok = lost == 0 and not t.internal and not thread_exceptions and slope <= 1.0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
