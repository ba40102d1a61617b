"""Record a simulated fluoroscopy stream into a rosbag2 MCAP bag (``record-sim``).

:func:`record_sim` renders a :class:`~stent_instantiation.sim.stream.FluoroStream` (one
deployed graft, one C-arm, ``fps`` frames per second, respiratory and cardiac motion) and
writes it with the ``rosbags`` library, messages serialised by rclpy
(:func:`rclpy.serialization.serialize_message`), connection types from the
``Stores.ROS2_JAZZY`` typestore. Topics (docs/bags.md):

========================================  ==========================  ======================
topic                                     type                        when
========================================  ==========================  ======================
``/sim/design``                           std_msgs/String (JSON)      once, at the start
``/tf_static``                            tf2_msgs/TFMessage          at the start (and when
                                                                      the view changes)
``/fluoro/carm``                          std_msgs/String (JSON)      every frame
``/fluoro/camera_info``                   sensor_msgs/CameraInfo      every frame
``/fluoro/image_raw``                     sensor_msgs/Image mono16    every frame
``/sim/ground_truth/segment_poses``       geometry_msgs/PoseArray     every frame
``/sim/ground_truth/markers_2d``          sensor_msgs/PointCloud2     every frame
``/sim/ground_truth/frame``               std_msgs/String (JSON)      every frame
========================================  ==========================  ======================

Every message of frame ``k`` has the header stamp (and the bag log time)
``start_ns + round(1e9 * k / fps)``; ``start_ns`` is a fixed epoch
(:data:`DEFAULT_START_NS`, 2026-01-01T00:00:00Z), never the wall clock, so two recordings
with the same arguments are identical. Within a frame the messages are written in the
order of the table, so the C-arm and the camera info of a frame come before its image.

``/tf_static`` carries one ``geometry_msgs/TransformStamped``: the pose of the source
frame (``xray_source``) in the isocenter frame (``carm_isocenter``) of the view, written
by :func:`msg_adapters.transforms.carm_to_transform` and offered transient-local, as tf2's
static broadcaster does. ``tf2_msgs`` need not import: the message is built with the
``rosbags`` typestore's ``tf2_msgs/msg/TFMessage`` (:func:`tf_static_cdr`). It is written
once, stamped with frame 0, and again before a frame whose view differs from the last one
written (a C-arm sweep, ``MotionParams`` rates; none in the default stream).

An output path ending in ``.mcap`` gives one MCAP file (what ``rosbags``' ``Reader`` and
``ros2 bag`` read directly); any other path gives a rosbag2 directory (``metadata.yaml``
with the generator parameters in ``custom_data``, and ``NAME/NAME.mcap``). Either way
the seed and the generator parameters are also in the ``/sim/design`` message.

Integrity: ``rosbags``' writer leaves every MCAP CRC at 0; once it has closed the file,
:func:`~.bag_verify.write_checksums` fills in each chunk's ``uncompressed_crc``, the Data
End ``data_section_crc`` and the footer's ``summary_crc`` and verifies the file whole, so
``play`` detects any bit flip. The bag is written into a fresh private folder beside the
output (``tempfile.mkdtemp``) and moved into place when complete; only that folder is ever
removed. ``overwrite`` replaces only a bag (an MCAP file, or a folder holding nothing but a
bag) and refuses anything else.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from rclpy.serialization import serialize_message
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import String

from msg_adapters import (
    CARM_ISOCENTER_FRAME,
    XRAY_SOURCE_FRAME,
    MarkerDetections,
    image_to_msg,
    make_header,
    markers_to_cloud,
    poses_to_msg,
)
from msg_adapters.transforms import TF_STATIC_TOPIC, carm_to_transform
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.geometry.carm import CArm, load_carm
from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.io.resources import DEFAULT_CARM, config_dir, resolve_carm, resolve_design
from stent_instantiation.nodes.tools.bag_verify import MCAP_MAGIC, write_checksums
from stent_instantiation.progress import progress as progress_bar
from stent_instantiation.sim.scene import SceneOptions
from stent_instantiation.sim.simulator import RenderOptions
from stent_instantiation.sim.stream import DEFAULT_FPS, FluoroStream, MotionParams, StreamFrame

__all__ = [
    "BAG_FORMAT_VERSION",
    "DEFAULT_START_NS",
    "TOPICS",
    "TOPIC_CAMERA_INFO",
    "TOPIC_CARM",
    "TOPIC_DESIGN",
    "TOPIC_GT_FRAME",
    "TOPIC_GT_MARKERS",
    "TOPIC_GT_POSES",
    "TOPIC_IMAGE",
    "TOPIC_TF_STATIC",
    "BagRecordError",
    "RecordResult",
    "add_record_sim_arguments",
    "camera_info_msg",
    "frame_stamp_ns",
    "record_sim",
    "run_record_sim",
    "tf_static_cdr",
]

#: Version of the layout of the bags this module writes (in ``/sim/design``).
BAG_FORMAT_VERSION = 1
#: Bag start time: 2026-01-01T00:00:00Z in nanoseconds since the Unix epoch (fixed).
DEFAULT_START_NS = 1_767_225_600 * 1_000_000_000

TOPIC_DESIGN = "/sim/design"
TOPIC_TF_STATIC = TF_STATIC_TOPIC
TOPIC_CARM = "/fluoro/carm"
TOPIC_CAMERA_INFO = "/fluoro/camera_info"
TOPIC_IMAGE = "/fluoro/image_raw"
TOPIC_GT_POSES = "/sim/ground_truth/segment_poses"
TOPIC_GT_MARKERS = "/sim/ground_truth/markers_2d"
TOPIC_GT_FRAME = "/sim/ground_truth/frame"

#: Topic -> ROS 2 message type (typestore name), in the order written within a frame.
TOPICS: dict[str, str] = {
    TOPIC_DESIGN: "std_msgs/msg/String",
    TOPIC_TF_STATIC: "tf2_msgs/msg/TFMessage",
    TOPIC_CARM: "std_msgs/msg/String",
    TOPIC_CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    TOPIC_IMAGE: "sensor_msgs/msg/Image",
    TOPIC_GT_POSES: "geometry_msgs/msg/PoseArray",
    TOPIC_GT_MARKERS: "sensor_msgs/msg/PointCloud2",
    TOPIC_GT_FRAME: "std_msgs/msg/String",
}
#: Topics offered transient-local (a late subscriber still gets them).
LATCHED_TOPICS = (TOPIC_DESIGN, TOPIC_TF_STATIC, TOPIC_CARM)
#: Topics written at the start only (``/tf_static`` also when the view changes).
START_TOPICS = (TOPIC_DESIGN, TOPIC_TF_STATIC)
#: History depth of the offered QoS profiles.
QOS_DEPTH = 10


class BagRecordError(StentInstantiationError):
    """The bag cannot be written (output exists, bad arguments)."""


@dataclass(frozen=True)
class RecordResult:
    """What :func:`record_sim` wrote.

    Attributes:
        path: the bag (an ``.mcap`` file or a rosbag2 directory).
        n_frames: frames written.
        message_counts: topic -> number of messages.
        start_ns: stamp of frame 0 (ns since the Unix epoch).
        end_ns: stamp of the last frame (ns).
        size_bytes: size on disk (bytes; all files of a directory bag).
        parameters: the generator parameters (seed, fps, motion, options).
    """

    path: Path
    n_frames: int
    message_counts: dict[str, int]
    start_ns: int
    end_ns: int
    size_bytes: int
    parameters: dict[str, Any]


def frame_stamp_ns(index: int, fps: float, start_ns: int = DEFAULT_START_NS) -> int:
    """Stamp of frame ``index``: ``start_ns + round(1e9 * index / fps)`` nanoseconds."""
    return int(start_ns) + round(1e9 * index / fps)


def _stamp(ns: int) -> tuple[int, int]:
    return ns // 1_000_000_000, ns % 1_000_000_000


def camera_info_msg(carm: CArm, stamp_ns: int, frame_id: str = XRAY_SOURCE_FRAME) -> CameraInfo:
    """``sensor_msgs/CameraInfo`` of a C-arm view: a distortion-free pinhole.

    ``K = [[fx, 0, cu], [0, fy, cv], [0, 0, 1]]`` with ``f = source_to_detector_mm /
    pixel_spacing_mm`` (pixels), ``P = [K | 0]``, ``R = I``, ``plumb_bob`` with ``D = 0``.
    """
    K = carm.K
    msg = CameraInfo()
    msg.header = make_header(_stamp(stamp_ns), frame_id)
    msg.width = carm.width
    msg.height = carm.height
    msg.distortion_model = "plumb_bob"
    msg.d = [0.0] * 5
    msg.k = [float(x) for x in K.reshape(-1)]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [float(x) for x in np.column_stack([K, np.zeros(3)]).reshape(-1)]
    return msg


def tf_static_cdr(
    carm: CArm,
    stamp_ns: int,
    typestore: Any,
    isocenter_frame: str = CARM_ISOCENTER_FRAME,
    source_frame: str = XRAY_SOURCE_FRAME,
) -> bytes:
    """CDR bytes of a ``tf2_msgs/msg/TFMessage`` holding the view of ``carm``.

    The one transform is :func:`msg_adapters.transforms.carm_to_transform`'s (isocenter
    frame -> source frame, metres), carried over into the ``rosbags`` typestore's types, so
    no ``tf2_msgs`` Python package is needed.
    """
    ts_type = "geometry_msgs/msg/TransformStamped"
    msg = carm_to_transform(carm, _stamp(stamp_ns), isocenter_frame, source_frame)
    raw = serialize_message(msg)
    transform = typestore.deserialize_cdr(raw, ts_type)
    msgtype = TOPICS[TOPIC_TF_STATIC]
    tf_message = typestore.types[msgtype](transforms=[transform])
    return bytes(typestore.serialize_cdr(tf_message, msgtype))


def _string(doc: Any) -> String:
    return String(data=json.dumps(doc, separators=(",", ":")))


def _qos(topic: str) -> Qos:
    durability = (
        QosDurability.TRANSIENT_LOCAL if topic in LATCHED_TOPICS else QosDurability.VOLATILE
    )
    zero = QosTime(0, 0)
    return Qos(
        QosHistory.KEEP_LAST,
        QOS_DEPTH,
        QosReliability.RELIABLE,
        durability,
        zero,
        zero,
        QosLiveliness.AUTOMATIC,
        zero,
        False,
    )


def _load_design(design: Design | str | Path) -> tuple[Design, str, str]:
    """The design, its YAML text and its file ("" when it was not read from a file)."""
    if isinstance(design, Design):
        path = Path(design.source)
        text = path.read_text(encoding="utf-8") if path.is_file() else ""
        return design, text, _portable(path) if text else ""
    path = resolve_design(design)
    return load_design(path), path.read_text(encoding="utf-8"), _portable(path)


def _portable(path: Path) -> str:
    """A shipped file as ``config/...`` (the same on every machine), others as given."""
    try:
        return str(Path("config") / path.resolve().relative_to(config_dir().resolve()))
    except (ValueError, FileNotFoundError):
        return str(path)


#: Files a rosbag2 folder may hold for ``--overwrite`` to replace it.
_BAG_FOLDER_FILES = ("metadata.yaml", "*.mcap", "*.db3")


def _is_bag_folder(path: Path) -> bool:
    """A folder holding only a bag: ``metadata.yaml`` and/or ``.mcap`` files, ``.db3``."""
    entries = list(path.iterdir())
    only_bag = all(e.is_file() and any(e.match(p) for p in _BAG_FOLDER_FILES) for e in entries)
    has_bag = any(e.name == "metadata.yaml" or e.suffix == ".mcap" for e in entries)
    return only_bag and has_bag


def _check_output(out: Path, overwrite: bool) -> None:
    """Refuse an output that exists (without ``overwrite``) or that is not a bag.

    ``overwrite`` replaces only what this command would have written: an MCAP file (its
    first bytes are the MCAP magic) for ``NAME.mcap``, a folder holding nothing but a bag
    (``metadata.yaml``, ``.mcap`` and ``.db3`` files) otherwise. Anything else (another
    file, a folder with other content, a symbolic link) is left alone and refused.

    Raises:
        BagRecordError: as above, or the output's folder is a file.
    """
    if out.parent.exists() and not out.parent.is_dir():
        raise BagRecordError(f"--out {out}: {out.parent} is a file, not a folder")
    if not (out.exists() or out.is_symlink()):
        return
    if not overwrite:
        raise BagRecordError(f"{out} exists already (pass overwrite=True / --overwrite)")
    if out.is_symlink():
        raise BagRecordError(f"--out {out} is a symbolic link; not replacing it")
    if out.suffix.lower() == ".mcap":
        if not (out.is_file() and _starts_with_magic(out)):
            raise BagRecordError(
                f"--out {out} exists and is not an MCAP file (no MCAP magic); not replacing it"
            )
    elif not (out.is_dir() and _is_bag_folder(out)):
        raise BagRecordError(
            f"--out {out} exists and is not a folder holding only a bag (metadata.yaml, "
            ".mcap, .db3 files); not replacing it"
        )


def _starts_with_magic(path: Path) -> bool:
    with path.open("rb") as f:
        return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def record_sim(
    out_path: str | Path,
    design: Design | str | Path = "fenestrated",
    carm: CArm | str | Path = DEFAULT_CARM,
    n_frames: int = 30,
    fps: float = DEFAULT_FPS,
    seed: int = 0,
    *,
    scene_options: SceneOptions | None = None,
    render_options: RenderOptions | None = None,
    motion: MotionParams | None = None,
    start_ns: int = DEFAULT_START_NS,
    overwrite: bool = False,
    compress: bool = True,
    progress: TextIO | None = sys.stderr,
) -> RecordResult:
    """Simulate a fluoroscopy stream and write it as a rosbag2 MCAP bag.

    Args:
        out_path: ``NAME.mcap`` for one MCAP file, anything else for a rosbag2 directory.
        design: a :class:`Design`, a design file or a shipped design's name.
        carm: a :class:`CArm`, a C-arm file or a shipped C-arm's name.
        n_frames: frames to write (>= 1).
        fps: frame rate (frames per second, > 0).
        seed: seed of every random choice (recorded in ``/sim/design`` and the metadata).
        scene_options: scene content (default: paper deployment preset).
        render_options: image formation (default :class:`RenderOptions`).
        motion: motion model (default :class:`MotionParams`: respiration and heartbeat).
        start_ns: stamp of frame 0, ns since the Unix epoch (fixed, not the wall clock).
        overwrite: replace an existing bag at ``out_path`` (only a bag: an MCAP file, or a
            folder holding nothing but a bag; anything else is refused).
        compress: zstd-compress the MCAP chunks (storage-level compression).
        progress: the stream of the progress bar (a bar only on a terminal; None: silent).

    Returns:
        A :class:`RecordResult`.

    Raises:
        BagRecordError: ``out_path`` exists (without ``overwrite``, or it is not a bag), bad
            counts or rates, an output folder that cannot be written.
        DesignError, CArmError: invalid design or C-arm files.
    """
    _check_counts(n_frames, fps, start_ns)
    _check_output(Path(out_path), overwrite)  # before the (slow) rendering
    the_design, design_yaml, design_file = _load_design(design)
    the_carm = carm if isinstance(carm, CArm) else load_carm(resolve_carm(carm))
    stream = FluoroStream(
        the_design,
        the_carm,
        scene_options,
        render_options,
        fps=float(fps),
        motion=motion,
        seed=seed,
    )
    params = stream.parameters()
    params["n_frames"] = int(n_frames)
    params["start_ns"] = int(start_ns)

    out = Path(out_path)
    with _bag_directory(out, overwrite) as bag_dir:
        with _open_writer(bag_dir, compress, params) as w:
            bag = _TopicWriter(w)
            design_doc = {
                "format_version": BAG_FORMAT_VERSION,
                "name": the_design.name,
                "design_file": design_file,
                "design_yaml": design_yaml,
                "generator": params,
                "topics": TOPICS,
            }
            bag.write(TOPIC_DESIGN, int(start_ns), _string(design_doc))
            end_ns = _write_frames(bag, stream, n_frames, fps, start_ns, the_design.name, progress)
        for mcap in sorted(bag_dir.glob("*.mcap")):
            write_checksums(mcap)  # rosbags writes no CRCs; then the bag is verified whole
    return RecordResult(
        path=out,
        n_frames=int(n_frames),
        message_counts=bag.counts,
        start_ns=int(start_ns),
        end_ns=end_ns,
        size_bytes=_size(out),
        parameters=params,
    )


@contextmanager
def _bag_directory(out: Path, overwrite: bool) -> Iterator[Path]:
    """The directory ``rosbags`` writes the bag ``out`` into, inside a ``with`` block.

    The bag is written into a fresh private folder beside ``out``
    (:func:`tempfile.mkdtemp`, ``.NAME.<random>.tmp``), ``NAME/NAME.mcap`` for a single
    ``.mcap`` file (the file keeps its name), ``NAME/`` for a directory bag. When the block
    ends without error the result replaces ``out`` (a file atomically; an existing bag
    folder is removed first). That private folder, and nothing else, is removed in any
    case: an existing ``out`` is only touched once the new bag is complete, and only if
    :func:`_check_output` allows it.

    Raises:
        BagRecordError: ``out`` exists and ``overwrite`` is False or it is not a bag; the
            folder cannot be written.
    """
    single_file = out.suffix.lower() == ".mcap"
    _check_output(out, overwrite)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    except OSError as exc:
        raise BagRecordError(f"--out {out}: cannot write there ({exc.strerror or exc})") from exc
    try:
        bag_dir = tmp / (out.stem if single_file else out.name)
        yield bag_dir
        _check_output(out, overwrite)  # again: something may have appeared meanwhile
        if single_file:
            os.replace(bag_dir / f"{bag_dir.name}.mcap", out)
        else:
            if out.is_dir():
                shutil.rmtree(out)
            bag_dir.rename(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _check_counts(n_frames: Any, fps: Any, start_ns: Any) -> None:
    """Refuse a frame count < 1, a rate that is not a finite positive number, a start < 0."""
    if not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise BagRecordError(f"n_frames must be an integer >= 1, got {n_frames!r}")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise BagRecordError(f"fps must be > 0, got {fps!r}")
    if int(start_ns) < 0:
        raise BagRecordError(f"start_ns must be >= 0, got {start_ns!r}")


class _TopicWriter:
    """The bag's connections, one per topic of :data:`TOPICS`, and a counting writer.

    Args:
        writer: an open ``rosbags`` writer.
    """

    def __init__(self, writer: Writer) -> None:
        self._writer = writer
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._tf_view: CArm | None = None
        #: Topic -> messages written.
        self.counts = dict.fromkeys(TOPICS, 0)
        self._conns = {
            topic: writer.add_connection(
                topic, msgtype, typestore=self._typestore, offered_qos_profiles=[_qos(topic)]
            )
            for topic, msgtype in TOPICS.items()
        }

    def write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        """Serialise the rclpy message ``msg`` and write it on ``topic`` at ``stamp_ns``."""
        raw = serialize_message(msg)
        # rclpy (Fast-CDR) leaves alignment padding bytes uninitialised; a round trip
        # through the typestore zeroes them, so that two recordings with the same
        # arguments are byte-identical.
        msgtype = TOPICS[topic]
        raw = self._typestore.serialize_cdr(self._typestore.deserialize_cdr(raw, msgtype), msgtype)
        self._writer.write(self._conns[topic], stamp_ns, raw)
        self.counts[topic] += 1

    def write_view(self, view: CArm, stamp_ns: int) -> None:
        """``/tf_static`` with ``view``, unless it is the view written last."""
        if self._tf_view is not None and self._tf_view == view:
            return
        raw = tf_static_cdr(view, stamp_ns, self._typestore)
        self._writer.write(self._conns[TOPIC_TF_STATIC], stamp_ns, raw)
        self.counts[TOPIC_TF_STATIC] += 1
        self._tf_view = view


def _write_frames(
    bag: _TopicWriter,
    stream: FluoroStream,
    n_frames: int,
    fps: float,
    start_ns: int,
    design_name: str,
    progress_file: TextIO | None,
) -> int:
    """Render and write ``n_frames`` frames; returns the last one's stamp (ns)."""
    end_ns = int(start_ns)
    frames = progress_bar(
        stream.frames(int(n_frames)),
        desc="record-sim",
        total=int(n_frames),
        file=progress_file,
        unit="frame",
    )
    with frames:
        for sf in frames:
            ns = frame_stamp_ns(sf.index, fps, start_ns)
            end_ns = ns
            _write_frame(bag, sf, ns, design_name)
    return end_ns


def _write_frame(bag: _TopicWriter, sf: StreamFrame, ns: int, design_name: str) -> None:
    """One frame's messages, stamped ``ns``, in the order of :data:`TOPICS`."""
    stamp = _stamp(ns)
    frame = sf.frame
    bag.write_view(sf.view, ns)
    bag.write(TOPIC_CARM, ns, _string(sf.view.to_dict()))
    bag.write(TOPIC_CAMERA_INFO, ns, camera_info_msg(sf.view, ns))
    bag.write(TOPIC_IMAGE, ns, image_to_msg(frame.image, "mono16", stamp))
    bag.write(TOPIC_GT_POSES, ns, poses_to_msg(frame.segment_R, frame.segment_t, stamp))
    detections = MarkerDetections(frame.marker_uv, frame.marker_segment, frame.marker_type)
    bag.write(TOPIC_GT_MARKERS, ns, markers_to_cloud(detections, stamp))
    doc = sf.ground_truth(design_name=design_name)
    doc["stamp"] = {"sec": stamp[0], "nanosec": stamp[1]}
    bag.write(TOPIC_GT_FRAME, ns, _string(doc))


def _open_writer(bag_dir: Path, compress: bool, params: dict[str, Any]) -> Writer:
    writer = Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP)
    if compress:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.set_custom_data("stent_instantiation.seed", str(params["seed"]))
    writer.set_custom_data("stent_instantiation.generator", json.dumps(params))
    return writer


# ---------------------------------------------------------------------- command line


def add_record_sim_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``record-sim`` options to ``parser`` (``--design`` defaults to fenestrated)."""
    from stent_instantiation.cli import main as cli

    cli.add_design_and_carm(parser, design_default="fenestrated")
    parser.add_argument(
        "--out", required=True, type=Path, help="output bag: NAME.mcap (one file) or a folder"
    )
    parser.add_argument("--frames", type=int, default=30, help="frames to record (default 30)")
    parser.add_argument(
        "--fps", type=float, default=DEFAULT_FPS, help=f"frame rate (default {DEFAULT_FPS:g})"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (recorded in the bag)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing bag")
    cli.add_scene_arguments(parser)
    parser.add_argument(
        "--respiration-mm",
        type=float,
        default=MotionParams.respiratory_amplitude_mm,
        help="peak respiratory displacement, mm (default %(default)s)",
    )
    parser.add_argument(
        "--cardiac-mm",
        type=float,
        default=MotionParams.cardiac_amplitude_mm,
        help="peak cardiac displacement, mm (default %(default)s)",
    )
    parser.add_argument(
        "--primary-rate",
        type=float,
        default=0.0,
        help="C-arm primary angle change, deg/s (default 0)",
    )
    parser.add_argument(
        "--secondary-rate",
        type=float,
        default=0.0,
        help="C-arm secondary angle change, deg/s (default 0)",
    )
    parser.add_argument("--no-compression", action="store_true", help="do not zstd the chunks")


def run_record_sim(args: argparse.Namespace) -> int:
    """Run ``record-sim`` with parsed arguments; prints a summary on stderr; returns 0."""
    if args.frames < 1:
        raise BagRecordError(f"--frames must be >= 1, got {args.frames}")
    result = record_sim(
        args.out,
        args.design,
        args.carm,
        args.frames,
        args.fps,
        args.seed,
        scene_options=SceneOptions(
            deployment_preset=args.preset, distractors=args.distractors, catheter=args.catheter
        ),
        render_options=RenderOptions(background=args.background),
        motion=MotionParams(
            respiratory_amplitude_mm=args.respiration_mm,
            cardiac_amplitude_mm=args.cardiac_mm,
            primary_rate_deg_per_s=args.primary_rate,
            secondary_rate_deg_per_s=args.secondary_rate,
        ),
        overwrite=args.overwrite,
        compress=not args.no_compression,
    )
    print(
        f"wrote {result.path}: {result.n_frames} frames at {args.fps:g} fps, "
        f"{sum(result.message_counts.values())} messages, {result.size_bytes / 1e6:.1f} MB, "
        f"seed {args.seed}",
        file=sys.stderr,
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m stent_instantiation.nodes.tools.bag_record`` (the same as ``record-sim``)."""
    parser = argparse.ArgumentParser(
        prog="record-sim", description="Record a simulated fluoroscopy stream as an MCAP bag."
    )
    add_record_sim_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_record_sim(args)
    except (StentInstantiationError, FileNotFoundError) as exc:
        print(f"record-sim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
