"""``fluoro_ingest``: validate and normalise fluoroscopy frames for the graph.

Subscribes ``fluoro/image_raw`` (sensor_msgs/Image mono8, mono16, 16UC1 or 32FC1),
checks encoding, size (against the C-arm file), finite values and a usable dynamic range
(not all black, not constant), normalises the frame exactly as the detector was trained
(:func:`stent_instantiation.detect.normalize_image`) and publishes it as 32FC1 on
``stent/image`` with the input's stamp and frame id: the input's own ``frame_id`` (a
driver's camera frame is the X-ray source frame), or ``source_frame`` when it is empty.
Topic names are relative (they follow the node's namespace).

Intrinsics: the node also subscribes the image's sibling ``CameraInfo`` topic, named as
image_transport names it: ``<image namespace>/camera_info`` of the resolved (remapped)
image topic (``/fluoro/camera_info`` for ``/fluoro/image_raw``, ``/carm/camera_info``
for a remap to ``/carm/image_raw``); an explicit remap of ``fluoro/camera_info`` itself
wins over that sibling. It gives each image the CameraInfo with exactly its stamp
(:mod:`stent_instantiation.nodes.camera_info_sync`): one that came first (the last
``KEPT_CAMERA_INFOS`` are kept), or, as image_transport's ``CameraPublisher`` sends the
image *before* its info, one that comes within ``camera_info_wait_s`` after it: the image
is held (at most ``MAX_HELD_IMAGES``) and processed from the CameraInfo callback, or
when the wait is over (a timer, every ``HOLD_TICK_S``). Nothing is held while the
CameraInfo topic has no publisher (``count_publishers``): such frames go on at once.

``K``, size, binning and ROI make the frame's intrinsics (msg_adapters.camera_info),
**which win over the configured C-arm**; a difference from the configured C-arm beyond
``camera_info_tolerance_px`` is a WARN diagnostic naming both values (once per distinct
difference); a non-zero distortion ``D`` is a WARN too (once per distinct ``D``): it is
not corrected. A frame without a matching CameraInfo uses the configured C-arm
(``carm_file`` / ``fluoro/carm``), or is rejected when ``camera_info_required``; after a
wait that ran out this is a WARN diagnostic (once until a CameraInfo matches again), and
a CameraInfo that comes after its frame went on is counted (``camera_info_late``) and a
WARN (once) suggesting a longer ``camera_info_wait_s``. The intrinsics used go out on
``stent/camera_info`` (same stamp, before ``stent/image``) to the downstream nodes.

Back-pressure: a frame is in flight from its publication here until an output with its
stamp arrives on ``stent/centerline`` (the mesh node's last output of a frame), or
``in_flight_timeout_s`` passes. With ``max_in_flight`` frames in flight, a new frame is
dropped and counted instead of queueing latency. A frame that waited in this node's
reader queue for ``max_in_flight`` frame periods or more (the median interval of the
last arrivals) is dropped and counted too: with
the intra-process hand-off the graph processes one frame at a time in this node's
thread, so a slow frame makes the next ones wait here rather than in flight (DDS's
reception time of each image, rclpy's ``MessageInfo``).
"""

from __future__ import annotations

import time
from collections import OrderedDict, deque
from collections.abc import Mapping
from typing import Any

import numpy as np
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, Image

from msg_adapters import image_to_msg, msg_to_image, stamp_to_seconds
from msg_adapters.camera_info import (
    Intrinsics,
    camera_info_to_intrinsics,
    intrinsics_differences,
    intrinsics_to_camera_info,
    uncorrected_distortion,
)
from stent_instantiation.detect import (
    POLARITIES,
    DetectionError,
    normalize_image,
    validate_image,
)
from stent_instantiation.detect.preprocessing import normalize_with_range, sample_percentiles
from stent_instantiation.nodes.camera_info_sync import CameraInfoSync, HeldImage
from stent_instantiation.nodes.carm_source import (
    GRAPH_CAMERA_INFO_TOPIC,
    CArmSource,
    stamp_key,
)
from stent_instantiation.nodes.intra_process import cdr_stamp
from stent_instantiation.nodes.pipeline_node import (
    RELIABLE_QOS,
    FrameRejectedError,
    Param,
    PipelineNode,
    carm_file_param,
    image_qos,
)

PARAMS = (
    carm_file_param("expected image size"),
    Param(
        "check_size",
        True,
        "refuse frames whose size differs from the C-arm file's image_size_px",
    ),
    Param(
        "image_qos",
        "sensor_data",
        "QoS of the fluoro/image_raw subscription",
        choices=("sensor_data", "reliable"),
        read_only=True,
    ),
    Param(
        "queue_depth",
        10,
        "depth of the image subscription queue (keep-last: a full queue overwrites)",
        bounds=(1, 100),
        read_only=True,
    ),
    Param(
        "max_in_flight",
        3,
        "frames in the graph before new ones are dropped; a frame that waited this many frame "
        "periods in the reader queue is dropped too",
        bounds=(1, 64),
    ),
    Param(
        "in_flight_timeout_s",
        0.5,
        "a frame without output after this long no longer counts as in flight (s)",
        bounds=(0.01, 60.0),
    ),
    Param(
        "marker_polarity",
        "bright",
        "bright: more attenuation is brighter (log image, as the simulator writes it); "
        "dark: markers dark on grey (a fluoroscopy display); transmission: linear in the "
        "transmitted intensity (raw detector counts), converted by -log; stent/image is "
        "always bright",
        choices=POLARITIES,
    ),
    Param(
        "camera_info_required",
        False,
        "reject a frame without a CameraInfo of the same stamp (false: use the configured "
        "C-arm's intrinsics)",
    ),
    Param(
        "camera_info_tolerance_px",
        0.5,
        "CameraInfo focal lengths / principal point further than this from the configured "
        "C-arm's give a WARN diagnostic (px; the CameraInfo is used)",
        bounds=(0.0, 1e6),
    ),
    Param(
        "camera_info_wait_s",
        0.1,
        "an image whose CameraInfo has not come yet waits this long for it (s; drivers "
        "publish the image first); 0: never wait. No wait while the CameraInfo topic has "
        "no publisher",
        bounds=(0.0, 5.0),
    ),
    Param(
        "min_dynamic_range",
        1e-6,
        "refuse frames whose p99.5 - p0.5 range (input units) is below this (all black)",
        bounds=(0.0, 1e9),
    ),
)

#: CameraInfos kept by stamp for the images to come.
KEPT_CAMERA_INFOS = 32
#: Images held at once for their CameraInfo (a further one pushes the oldest on).
MAX_HELD_IMAGES = 4
#: Period of the timer that sends on the held images whose wait is over (s).
HOLD_TICK_S = 0.01


def camera_info_topic(image_topic: str) -> str:
    """The CameraInfo topic beside ``image_topic`` (image_transport's rule).

    ``/fluoro/image_raw`` -> ``/fluoro/camera_info``; ``image`` -> ``camera_info``.
    """
    parent, _, _ = image_topic.rstrip("/").rpartition("/")
    if not parent and image_topic.startswith("/"):
        return "/camera_info"
    return f"{parent}/camera_info" if parent else "camera_info"


#: Receptions whose intervals give the frame period of the queue-wait test.
PERIOD_FRAMES = 8


class FluoroIngestNode(PipelineNode):
    """The ingest node (module docstring)."""

    DIAGNOSTIC_TASK = "image ingest"

    def __init__(self, **kwargs: Any) -> None:
        self._in_flight: OrderedDict[tuple[int, int], float] = OrderedDict()
        self._arrivals: deque[int] = deque(maxlen=PERIOD_FRAMES + 1)  # DDS reception, ns
        self._sync = CameraInfoSync(KEPT_CAMERA_INFOS, MAX_HELD_IMAGES)
        self._hold_timer: Any = None
        self._warned: set[str] = set()
        self._warned_timeout = False
        self._told_no_publisher = False
        self.camera_info_used = 0
        self.camera_info_missing = 0
        self.camera_info_timeouts = 0
        self.camera_info_late = 0
        self.camera_info_mismatch = ""
        self.camera_info_distortion = ""
        super().__init__("fluoro_ingest", PARAMS, **kwargs)

    def configure(self) -> None:
        """Load the C-arm; create the outputs, the subscriptions and the hold timer."""
        self.carm_source = CArmSource(self, intrinsics_topic=None)
        self._pub_info = self.output(CameraInfo, GRAPH_CAMERA_INFO_TOPIC, RELIABLE_QOS)
        self._pub = self.output(Image, "stent/image", RELIABLE_QOS)
        qos = image_qos(self.param("image_qos"), self.param("queue_depth"))
        info_topic = self.camera_info_topic_name()
        # The CameraInfo subscription first: of an info and its image both waiting, the
        # executor takes the info first.
        self.camera_info_sub = self.subscribe(
            CameraInfo, info_topic, self._on_camera_info, qos, frames=False
        )
        self.subscribe(Image, "fluoro/image_raw", self._on_image, qos, with_info=True)
        self.get_logger().info(f"intrinsics from {self.camera_info_sub.topic_name}")
        # Only the stamp is read: taken as CDR bytes, not deserialised (a long Path).
        self.subscribe(
            Path, "stent/centerline", self._on_done, RELIABLE_QOS, frames=False, raw=True
        )
        self._hold_timer = self.create_timer(
            HOLD_TICK_S, self.serialised(self._on_hold_timer), autostart=False
        )

    def camera_info_topic_name(self) -> str:
        """The CameraInfo topic: an explicit remap of ``fluoro/camera_info``, else the sibling.

        The sibling is image_transport's ``<image namespace>/camera_info`` of the resolved
        (remapped) ``fluoro/image_raw``.
        """
        remapped = self.resolve_topic_name("fluoro/camera_info")
        if remapped != self.resolve_topic_name("fluoro/camera_info", only_expand=True):
            return remapped  # -r fluoro/camera_info:=X names it
        return camera_info_topic(self.resolve_topic_name("fluoro/image_raw"))

    def release(self) -> None:
        """Forget the frames in flight, the held images and the CameraInfos."""
        if self._hold_timer is not None:
            self.destroy_timer(self._hold_timer)
            self._hold_timer = None
        self._in_flight.clear()
        self._arrivals.clear()
        self._sync.clear()

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        """A new ``carm_file`` is loaded at once (a bad file refuses the change)."""
        if "carm_file" in values:
            self.carm_source.set_file(values["carm_file"])

    def diagnostic_values(self) -> dict[str, Any]:
        """``in_flight`` (frames awaiting their centreline) and the ``carm`` in use."""
        carm = self.carm_source.carm if self.carm_source is not None else None
        return {
            "in_flight": len(self._in_flight),
            "carm": "" if carm is None else carm.name or carm.source,
            "camera_info_used": self.camera_info_used,
            "camera_info_missing": self.camera_info_missing,
            "camera_info_timeouts": self.camera_info_timeouts,
            "camera_info_late": self.camera_info_late,
            "camera_info_waiting": self._sync.pending,
            "camera_info_mismatch": self.camera_info_mismatch,
            "camera_info_distortion": self.camera_info_distortion,
        }

    # ------------------------------------------------------------------ callbacks
    def _on_done(self, data: bytes) -> None:
        """A frame's centreline came out (serialised ``nav_msgs/Path``): it left the graph."""
        key = cdr_stamp(data)
        if key is None:  # not little-endian CDR: read it the slow way
            msg = deserialize_message(data, Path)
            key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        self._in_flight.pop(key, None)

    def _behind(self) -> bool:
        now = time.monotonic()
        timeout = self.param("in_flight_timeout_s")
        while self._in_flight and now - next(iter(self._in_flight.values())) > timeout:
            self._in_flight.popitem(last=False)
        # a held image is in the graph too
        return len(self._in_flight) + self._sync.pending >= self.param("max_in_flight")

    def waited_too_long(self, info: Any, now_ns: int | None = None) -> bool:
        """Whether a frame received at ``info["received_timestamp"]`` waited too long.

        Records the reception (the frame period comes from the last ones).

        Too long: ``max_in_flight`` frame periods (the median interval of the last
        :data:`PERIOD_FRAMES` receptions) or more; not judged before four receptions.
        False without a reception time (0: the middleware gives none).
        """
        received = int((info or {}).get("received_timestamp", 0) or 0)
        if received <= 0:
            return False
        arrivals = self._arrivals
        if not arrivals or received > arrivals[-1]:
            arrivals.append(received)
        waited_s = ((time.time_ns() if now_ns is None else now_ns) - received) * 1e-9
        if len(arrivals) < 4:
            return False
        period_s = float(np.median(np.diff(np.asarray(arrivals, dtype=np.int64)))) * 1e-9
        return period_s > 0.0 and waited_s >= self.param("max_in_flight") * period_s

    def _on_image(self, msg: Image, info: Any = None) -> None:
        if self._behind() or self.waited_too_long(info):
            self.drop()
            return
        key = stamp_key(msg.header.stamp)
        if self._sync.info(key) is None and self._should_wait():
            now = time.monotonic()
            for held in self._sync.hold(key, msg, self.param("camera_info_wait_s"), now):
                self._go(held, waited=True)  # pushed on: more images held than allowed
            if self._hold_timer is not None and self._hold_timer.is_canceled():
                self._hold_timer.reset()
            return
        self._run(msg, time.monotonic(), waited=False)

    def _should_wait(self) -> bool:
        """Whether an image without its CameraInfo waits for it (module docstring)."""
        if self.param("camera_info_wait_s") <= 0.0:
            return False
        if self.count_publishers(self.camera_info_sub.topic_name) > 0:
            return True
        if not self._told_no_publisher:
            self._told_no_publisher = True
            self.get_logger().info(
                f"no publisher of {self.camera_info_sub.topic_name}: frames use the "
                f"configured C-arm's intrinsics"
            )
        return False

    def _run(self, msg: Image, image_at: float, waited: bool) -> None:
        self.run_frame(msg.header.stamp, lambda: self._process(msg, image_at, waited))

    def _go(self, held: HeldImage, waited: bool) -> None:
        """Process a held image now (counted as inactive while the node is not active)."""
        if not self.active:
            self.stats.inactive += 1
            return
        self._run(held.msg, held.held_at, waited)

    def _on_hold_timer(self) -> None:
        for held in self._sync.expired(time.monotonic()):
            self._go(held, waited=True)
        if self._sync.pending == 0 and self._hold_timer is not None:
            self._hold_timer.cancel()

    def _on_camera_info(self, msg: CameraInfo) -> None:
        topic = self.camera_info_sub.topic_name
        try:
            intrinsics = camera_info_to_intrinsics(msg)
        except Exception as exc:  # the adapter names the field and the value
            self.warn(f"bad {topic} message ignored: {exc}")
            return
        distortion = uncorrected_distortion(msg)
        self.camera_info_distortion = distortion
        if distortion and f"d:{distortion}" not in self._warned:
            self._remember_warned(f"d:{distortion}")
            self.warn(
                f"{topic} has {distortion}: not corrected, the poses assume an undistorted image",
                msg.header.stamp,
            )
        arrival = self._sync.add_info(stamp_key(msg.header.stamp), intrinsics, time.monotonic())
        if arrival.late_by_s is not None:
            self.camera_info_late += 1
            if "late" not in self._warned:
                self._remember_warned("late")
                self.warn(
                    f"{topic} of frame {stamp_to_seconds(msg.header.stamp):.6f} came "
                    f"{arrival.late_by_s * 1000.0:.0f} ms after its image, which went on "
                    f"without it (camera_info_wait_s = {self.param('camera_info_wait_s'):g} "
                    f"s: raise it)",
                    msg.header.stamp,
                )
        if arrival.released is not None:
            self._go(arrival.released, waited=False)

    def _remember_warned(self, key: str) -> None:
        """Remember a WARN said once (bounded: a drifting value does not grow it forever)."""
        if len(self._warned) >= KEPT_CAMERA_INFOS:
            self._warned.clear()
        self._warned.add(key)

    def frame_intrinsics(self, stamp: Any, waited: bool = False) -> Intrinsics:
        """The intrinsics of the frame stamped ``stamp`` (module docstring).

        Args:
            stamp: the image's stamp.
            waited: the image waited ``camera_info_wait_s`` for its CameraInfo in vain.

        Raises:
            FrameRejectedError: no CameraInfo of that stamp and ``camera_info_required``.
        """
        carm = self.carm_source.carm
        name = f"C-arm {carm.name or carm.source}"
        intrinsics = self._sync.info(stamp_key(stamp))
        if intrinsics is None:
            return self._without_camera_info(stamp, waited, name)
        self.camera_info_used += 1
        self._warned_timeout = False
        diffs = intrinsics_differences(
            carm, intrinsics, self.param("camera_info_tolerance_px"), name
        )
        self.camera_info_mismatch = "; ".join(diffs)
        if diffs and self.camera_info_mismatch not in self._warned:
            self._remember_warned(self.camera_info_mismatch)
            self.warn(
                f"camera_info differs from the configured C-arm, using camera_info: "
                f"{self.camera_info_mismatch}",
                stamp,
            )
        return intrinsics

    def _without_camera_info(self, stamp: Any, waited: bool, name: str) -> Intrinsics:
        """The configured C-arm's intrinsics for a frame without CameraInfo, or a rejection."""
        self.camera_info_missing += 1
        topic = self.camera_info_sub.topic_name
        within = ""
        if waited:
            self.camera_info_timeouts += 1
            within = f" within camera_info_wait_s = {self.param('camera_info_wait_s'):g} s"
        if self.param("camera_info_required"):
            raise FrameRejectedError(
                f"no {topic} with the image's stamp {stamp_to_seconds(stamp):.6f}{within} "
                f"(camera_info_required)"
            )
        if waited and not self._warned_timeout:  # once until a CameraInfo matches again
            self._warned_timeout = True
            self.warn(
                f"no {topic} with the image's stamp {stamp_to_seconds(stamp):.6f}{within}: "
                f"using the intrinsics of the configured {name}",
                stamp,
            )
        return Intrinsics.of_carm(self.carm_source.carm)

    def _process(self, msg: Image, image_at: float, waited: bool) -> bool:
        if self._sync.info(stamp_key(msg.header.stamp)) is None:  # a late info is recognised
            self._sync.went_without(stamp_key(msg.header.stamp), image_at)
        intrinsics = self.frame_intrinsics(msg.header.stamp, waited)
        normalized = ingest_image(
            msg,
            (intrinsics.width, intrinsics.height) if self.param("check_size") else None,
            self.param("min_dynamic_range"),
            self.param("marker_polarity"),
        )
        frame = self.source_frame_of(msg.header.frame_id)
        out = image_to_msg(normalized, "32FC1", msg.header.stamp, frame)
        key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        self._in_flight[key] = time.monotonic()
        self._pub_info.publish(intrinsics_to_camera_info(intrinsics, msg.header.stamp, frame))
        self._pub.publish(out)
        return True


def ingest_image(
    msg: Image,
    expected_size: tuple[int, int] | None,
    min_dynamic_range: float,
    polarity: str = "bright",
) -> np.ndarray:
    """The normalised ``(H, W)`` float32 frame of an image message, markers bright.

    Args:
        msg: the ``sensor_msgs/Image`` (mono8, mono16, 16UC1 or 32FC1).
        expected_size: ``(width, height)`` in pixels the frame must have; None: any.
        min_dynamic_range: least ``p99.5 - p0.5`` of the frame (input units).
        polarity: how the input shows the markers (``detect.POLARITIES``).

    Raises:
        FrameRejectedError: an unsupported encoding or bad layout, a size other than
            ``expected_size`` (width, height), non-finite values, or a dynamic range
            below ``min_dynamic_range`` (an all-black or constant frame).
    """
    try:
        image = msg_to_image(msg)
    except Exception as exc:  # the adapters name the field and the value
        raise FrameRejectedError(str(exc)) from exc
    if expected_size is not None and (image.shape[1], image.shape[0]) != tuple(expected_size):
        raise FrameRejectedError(
            f"image size {image.shape[1]}x{image.shape[0]} px differs from the C-arm's "
            f"{expected_size[0]}x{expected_size[1]} px"
        )
    try:
        image = validate_image(image)
        if polarity != "transmission":
            # one percentile pass: the range checked is the normalisation's own
            normalized, (lo, hi) = normalize_with_range(image, polarity)
        else:
            normalized = None
            lo, hi = sample_percentiles(image[::4, ::4].astype(np.float32), (0.5, 99.5))
    except DetectionError as exc:
        raise FrameRejectedError(str(exc)) from exc
    if not hi - lo > min_dynamic_range:
        raise FrameRejectedError(
            f"no usable contrast: p0.5..p99.5 = {lo:g}..{hi:g} (all black or constant frame, "
            f"t = {stamp_to_seconds(msg.header.stamp):.6f} s)"
        )
    if normalized is None:
        normalized = normalize_image(image, polarity)
    return normalized
