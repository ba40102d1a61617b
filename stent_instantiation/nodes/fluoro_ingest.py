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
for a remap to ``/carm/image_raw``). It keeps the last ``KEPT_CAMERA_INFOS`` by stamp and
gives each image the one with exactly its stamp: ``K``, size, binning and ROI make the
frame's intrinsics (msg_adapters.camera_info), **which win over the configured C-arm**;
a difference from the configured C-arm beyond ``camera_info_tolerance_px`` is a WARN
diagnostic naming both values (once per distinct difference). A frame without a
matching CameraInfo uses the configured C-arm (``carm_file`` / ``fluoro/carm``), or is
rejected when ``camera_info_required``. The intrinsics used go out on
``stent/camera_info`` (same stamp, before ``stent/image``) to the downstream nodes.

Back-pressure: a frame is in flight from its publication here until an output with its
stamp arrives on ``stent/centerline`` (the mesh node's last output of a frame), or
``in_flight_timeout_s`` passes. With ``max_in_flight`` frames in flight, a new frame is
dropped and counted instead of queueing latency.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import numpy as np
from nav_msgs.msg import Path
from sensor_msgs.msg import CameraInfo, Image

from msg_adapters import image_to_msg, msg_to_image, stamp_to_seconds
from msg_adapters.camera_info import (
    Intrinsics,
    camera_info_to_intrinsics,
    intrinsics_differences,
    intrinsics_to_camera_info,
)
from stent_instantiation.detect import (
    POLARITIES,
    DetectionError,
    normalize_image,
    validate_image,
)
from stent_instantiation.nodes.carm_source import (
    GRAPH_CAMERA_INFO_TOPIC,
    CArmSource,
    stamp_key,
)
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
    Param("max_in_flight", 3, "frames in the graph before new ones are dropped", bounds=(1, 64)),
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
        "min_dynamic_range",
        1e-6,
        "refuse frames whose p99.5 - p0.5 range (input units) is below this (all black)",
        bounds=(0.0, 1e9),
    ),
)

#: CameraInfos kept by stamp for the images to come.
KEPT_CAMERA_INFOS = 32


def camera_info_topic(image_topic: str) -> str:
    """The CameraInfo topic beside ``image_topic`` (image_transport's rule).

    ``/fluoro/image_raw`` -> ``/fluoro/camera_info``; ``image`` -> ``camera_info``.
    """
    parent, _, _ = image_topic.rstrip("/").rpartition("/")
    if not parent and image_topic.startswith("/"):
        return "/camera_info"
    return f"{parent}/camera_info" if parent else "camera_info"


class FluoroIngestNode(PipelineNode):
    """The ingest node (module docstring)."""

    DIAGNOSTIC_TASK = "image ingest"

    def __init__(self, **kwargs: Any) -> None:
        self._in_flight: OrderedDict[tuple[int, int], float] = OrderedDict()
        self._infos: OrderedDict[tuple[int, int], Intrinsics] = OrderedDict()
        self._warned: set[str] = set()
        self.camera_info_used = 0
        self.camera_info_missing = 0
        self.camera_info_mismatch = ""
        super().__init__("fluoro_ingest", PARAMS, **kwargs)

    def configure(self) -> None:
        """Load the C-arm; create ``stent/image`` and the image subscription."""
        self.carm_source = CArmSource(self, intrinsics_topic=None)
        self._pub_info = self.output(CameraInfo, GRAPH_CAMERA_INFO_TOPIC, RELIABLE_QOS)
        self._pub = self.output(Image, "stent/image", RELIABLE_QOS)
        qos = image_qos(self.param("image_qos"), self.param("queue_depth"))
        # The CameraInfo subscription first: a frame's info is taken before its image.
        self.camera_info_sub = self.subscribe(
            CameraInfo, "fluoro/camera_info", self._on_camera_info, qos, frames=False
        )
        image_sub = self.subscribe(Image, "fluoro/image_raw", self._on_image, qos)
        derived = camera_info_topic(image_sub.topic_name)
        if derived != self.camera_info_sub.topic_name:  # the image topic was remapped
            self.destroy_subscription(self.camera_info_sub)
            self._entities.remove(self.camera_info_sub)
            self.camera_info_sub = self.subscribe(
                CameraInfo, derived, self._on_camera_info, qos, frames=False
            )
        self.subscribe(Path, "stent/centerline", self._on_done, RELIABLE_QOS, frames=False)

    def release(self) -> None:
        """Forget the frames in flight and the CameraInfos."""
        self._in_flight.clear()
        self._infos.clear()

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
            "camera_info_mismatch": self.camera_info_mismatch,
        }

    # ------------------------------------------------------------------ callbacks
    def _on_done(self, msg: Path) -> None:
        self._in_flight.pop((msg.header.stamp.sec, msg.header.stamp.nanosec), None)

    def _behind(self) -> bool:
        now = time.monotonic()
        timeout = self.param("in_flight_timeout_s")
        while self._in_flight and now - next(iter(self._in_flight.values())) > timeout:
            self._in_flight.popitem(last=False)
        return len(self._in_flight) >= self.param("max_in_flight")

    def _on_image(self, msg: Image) -> None:
        if self._behind():
            self.drop()
            return
        self.run_frame(msg.header.stamp, lambda: self._process(msg))

    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            intrinsics = camera_info_to_intrinsics(msg)
        except Exception as exc:  # the adapter names the field and the value
            self.warn(f"bad {self.camera_info_sub.topic_name} message ignored: {exc}")
            return
        self._infos[stamp_key(msg.header.stamp)] = intrinsics
        while len(self._infos) > KEPT_CAMERA_INFOS:
            self._infos.popitem(last=False)

    def frame_intrinsics(self, stamp: Any) -> Intrinsics:
        """The intrinsics of the frame stamped ``stamp`` (module docstring).

        Raises:
            FrameRejectedError: no CameraInfo of that stamp and ``camera_info_required``.
        """
        carm = self.carm_source.carm
        intrinsics = self._infos.get(stamp_key(stamp))
        if intrinsics is None:
            self.camera_info_missing += 1
            if self.param("camera_info_required"):
                raise FrameRejectedError(
                    f"no {self.camera_info_sub.topic_name} with the image's stamp "
                    f"{stamp_to_seconds(stamp):.6f} (camera_info_required)"
                )
            return Intrinsics.of_carm(carm)
        self.camera_info_used += 1
        name = f"C-arm {carm.name or carm.source}"
        diffs = intrinsics_differences(
            carm, intrinsics, self.param("camera_info_tolerance_px"), name
        )
        self.camera_info_mismatch = "; ".join(diffs)
        if diffs and self.camera_info_mismatch not in self._warned:
            self._warned.add(self.camera_info_mismatch)
            self.warn(
                f"camera_info differs from the configured C-arm, using camera_info: "
                f"{self.camera_info_mismatch}",
                stamp,
            )
        return intrinsics

    def _process(self, msg: Image) -> bool:
        intrinsics = self.frame_intrinsics(msg.header.stamp)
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
    except DetectionError as exc:
        raise FrameRejectedError(str(exc)) from exc
    sample = image[::4, ::4].astype(np.float32)
    lo, hi = np.percentile(sample, [0.5, 99.5])
    if not hi - lo > min_dynamic_range:
        raise FrameRejectedError(
            f"no usable contrast: p0.5..p99.5 = {lo:g}..{hi:g} (all black or constant frame, "
            f"t = {stamp_to_seconds(msg.header.stamp):.6f} s)"
        )
    return normalize_image(image, polarity).astype(np.float32, copy=False)
