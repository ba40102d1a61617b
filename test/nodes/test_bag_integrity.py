"""Corrupted bags are refused with one clean error, or play only bytes equal to the original's.

Every copy of the shipped bag (truncated, bit-flipped, zeroed ranges) goes through the
verify pass and the verified reader (``bag_verify.VerifiedBag``, no ROS graph needed) and is
compared with what ``rosbags`` reads from the intact bag; one test goes through the
``play`` entry point for the exit code and the one-line message.
"""

from __future__ import annotations

import random
import shutil
import struct
import tracemalloc
from pathlib import Path

import lz4.frame
import numpy as np
import pytest
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.typesys import Stores, get_typestore

from stent_instantiation.cli import main as cli_main
from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.nodes.tools import bag_play
from stent_instantiation.nodes.tools.bag_messages import MessageChecker, bytes_per_pixel
from stent_instantiation.nodes.tools.bag_play import BagPlayer, unchecked_note
from stent_instantiation.nodes.tools.bag_verify import (
    BagChannel,
    BagError,
    VerifiedBag,
    VerifyLimits,
    verify_bag,
    write_checksums,
)
from stent_instantiation.nodes.tools.mcap_check import McapFile
from stent_instantiation.nodes.tools.mcap_fields import decompress

SHIPPED_BAG = Path(__file__).parents[1] / "data" / "sim_fenestrated.mcap"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

try:
    from compression import zstd  # type: ignore[import-not-found]
except ImportError:
    from backports import zstd


@pytest.fixture(scope="module")
def clean_messages() -> list[tuple[str, int, bytes]]:
    """The intact bag as ``rosbags`` reads it (an independent reader)."""
    with Reader(SHIPPED_BAG) as reader:
        return [(c.topic, ts, bytes(raw)) for c, ts, raw in reader.messages()]


@pytest.fixture(scope="module")
def shipped_bytes() -> bytes:
    return SHIPPED_BAG.read_bytes()


def _play_all(path: Path) -> list[tuple[str, int, bytes]]:
    return [(m.topic, m.log_time_ns, m.data) for m in VerifiedBag(path).messages()]


def _outcome(path: Path, clean: list) -> str:
    """'refused' (a clean BagError), 'same' (plays the original bytes) or 'DIFFERENT'."""
    try:
        played = _play_all(path)
    except BagError as exc:
        text = str(exc)
        assert "\n" not in text and str(path) in text and "unexpected" not in text, text
        assert isinstance(exc, StentInstantiationError)
        return "refused"
    return "same" if played == clean else "DIFFERENT"


def _strip_checksums(src: Path, dst: Path) -> None:
    """``dst``: ``src`` with every CRC field set to 0 (as ``rosbags``' writer leaves them)."""
    shutil.copyfile(src, dst)
    m = McapFile(dst, VerifyLimits(), None)
    m.verify()
    with dst.open("r+b") as f:
        for block in m.blocks:
            f.seek(block.pos + 9 + 24)
            f.write(bytes(4))
        f.seek(m.data_end_pos + 9)
        f.write(bytes(4))
        f.seek(m.footer_pos + 25)
        f.write(bytes(4))


# ---------------------------------------------------------------------- the intact bag


def test_shipped_bag_is_checksummed_and_reads_like_rosbags(clean_messages) -> None:
    report = verify_bag(SHIPPED_BAG)
    (f,) = report.files
    assert report.storage == "mcap" and report.checksummed and unchecked_note(report) == ""
    assert f.chunks == f.chunks_with_crc > 1 and f.data_crc and f.summary_crc and f.has_summary
    assert report.messages == len(clean_messages) == 122
    assert f.messages_per_topic["/fluoro/image_raw"] == 20
    assert _play_all(SHIPPED_BAG) == clean_messages
    bag = VerifiedBag(SHIPPED_BAG)
    images = [m.data for m in bag.messages(["/fluoro/image_raw"])]
    assert images == [raw for topic, _, raw in clean_messages if topic == "/fluoro/image_raw"]
    assert {c.topic: c.msgtype for c in bag.channels}["/fluoro/image_raw"] == (
        "sensor_msgs/msg/Image"
    )


# ---------------------------------------------------------------------- corrupted copies


def test_bit_flipped_copies_are_all_refused(tmp_path, shipped_bytes, clean_messages) -> None:
    rng = random.Random(19)
    n = len(shipped_bytes)
    # Anywhere (almost all of it is compressed image data), the summary and footer, the
    # header, and the middle of the first chunk's compressed data.
    positions = [rng.randrange(n) for _ in range(30)]
    positions += [rng.randrange(n - 2000, n) for _ in range(8)]
    positions += [rng.randrange(0, 120) for _ in range(4)] + [500_000, 978_800]
    outcomes = []
    for k, pos in enumerate(positions):
        data = bytearray(shipped_bytes)
        data[pos] ^= 1 << rng.randrange(8)
        copy = tmp_path / f"flip_{k}.mcap"
        copy.write_bytes(data)
        outcomes.append(_outcome(copy, clean_messages))
        copy.unlink()
    assert len(outcomes) >= 30
    assert outcomes.count("refused") == len(outcomes), list(zip(positions, outcomes, strict=True))


def test_truncated_copies_are_refused(tmp_path, shipped_bytes, clean_messages) -> None:
    n = len(shipped_bytes)
    for length in (0, 7, 8, 60, 500, n // 3, n // 2, n - 5000, n - 38, n - 37, n - 8, n - 1):
        copy = tmp_path / f"trunc_{length}.mcap"
        copy.write_bytes(shipped_bytes[:length])
        assert _outcome(copy, clean_messages) == "refused", length


def test_zeroed_ranges_are_refused_or_harmless(tmp_path, shipped_bytes, clean_messages) -> None:
    rng = random.Random(7)
    n = len(shipped_bytes)
    ranges = [(rng.randrange(n), rng.choice([1, 16, 700, 65_536])) for _ in range(14)]
    ranges += [(0, 8), (8, 40), (n - 37, 37), (n - 3000, 3000), (43, 1_000_000)]
    outcomes = []
    for k, (start, length) in enumerate(ranges):
        data = bytearray(shipped_bytes)
        data[start : start + length] = bytes(len(data[start : start + length]))
        copy = tmp_path / f"zero_{k}.mcap"
        copy.write_bytes(data)
        outcomes.append(_outcome(copy, clean_messages))
        copy.unlink()
    assert "DIFFERENT" not in outcomes
    assert outcomes.count("refused") >= len(ranges) - 2  # zeroing zeros changes nothing


def test_a_bag_without_crcs_never_ends_in_a_traceback(tmp_path, clean_messages) -> None:
    bare = tmp_path / "bare.mcap"
    _strip_checksums(SHIPPED_BAG, bare)
    report = verify_bag(bare)
    assert not report.checksummed and "no checksums" in unchecked_note(report)
    assert _play_all(bare) == clean_messages
    with pytest.raises(BagError, match="require-checksums"):
        BagPlayer(bare, bag_play.PlayOptions(require_checksums=True))
    source = bare.read_bytes()
    rng = random.Random(3)
    outcomes = []
    for k in range(32):
        data = bytearray(source)
        if k % 4 == 3:
            data = data[: rng.randrange(len(data))]
        else:
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        copy = tmp_path / f"bare_{k}.mcap"
        copy.write_bytes(data)
        outcomes.append(_outcome(copy, clean_messages))  # any other exception fails here
        copy.unlink()
    # Flips inside compressed image data go unseen without CRCs (why record-sim writes
    # them: see test_bit_flipped_copies_are_all_refused); truncation is still refused.
    assert all(o == "refused" for o in outcomes[3::4]), outcomes
    assert "DIFFERENT" in outcomes[::4]


def test_declared_sizes_are_refused_before_allocating(tmp_path, shipped_bytes) -> None:
    first_chunk = 43  # header record: 8 magic + 9 + 26
    assert shipped_bytes[first_chunk] == 0x06
    cases = {
        "length": (first_chunk + 1, struct.pack("<Q", 2**63), "declares"),
        "uncompressed": (first_chunk + 9 + 16, struct.pack("<Q", 2**40), "over the limit"),
        "compressed": (first_chunk + 9 + 28 + 4 + 4, struct.pack("<Q", 2**62), "compressed"),
        "string": (first_chunk + 9 + 28, struct.pack("<I", 2**31), "declares"),
    }
    for name, (pos, value, text) in cases.items():
        data = bytearray(shipped_bytes)
        data[pos : pos + len(value)] = value
        copy = tmp_path / f"{name}.mcap"
        copy.write_bytes(data)
        tracemalloc.start()
        with pytest.raises(BagError, match=text) as info:
            verify_bag(copy)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        offset = info.value.offset  # the record's, or the field's inside it
        assert first_chunk <= offset < first_chunk + 60 and info.value.bag == str(copy)
        assert str(info.value).endswith(f"at byte {offset}")
        assert peak < 64 * 2**20, (name, peak)


def test_a_chunk_changed_after_verification_is_not_handed_out(
    tmp_path, shipped_bytes, clean_messages
) -> None:
    copy = tmp_path / "changing.mcap"
    copy.write_bytes(shipped_bytes)
    bag = VerifiedBag(copy)
    handed_out = []
    with pytest.raises(BagError, match="changed after the bag was verified"):
        for k, m in enumerate(bag.messages()):
            handed_out.append((m.topic, m.log_time_ns, m.data))
            if k == 0:  # flip a byte deep in the 5th chunk while playing
                with copy.open("r+b") as f:
                    f.seek(4_000_000)
                    byte = f.read(1)[0]
                    f.seek(4_000_000)
                    f.write(bytes([byte ^ 0x10]))
    assert 1 < len(handed_out) < len(clean_messages)
    assert handed_out == clean_messages[: len(handed_out)]


# ---------------------------------------------------------------------- message checks


def _image(height: int, width: int, step: int, n: int, encoding: str = "mono16"):
    img = TYPESTORE.types["sensor_msgs/msg/Image"]
    header = TYPESTORE.types["std_msgs/msg/Header"](
        TYPESTORE.types["builtin_interfaces/msg/Time"](1, 2), "xray_source"
    )
    return img(header, height, width, encoding, 0, step, np.zeros(n, np.uint8))


def test_image_sizes_are_checked_against_the_data() -> None:
    checker = MessageChecker()
    channel = BagChannel(1, "/fluoro/image_raw", "sensor_msgs/msg/Image", "cdr")

    def problem(msg) -> str | None:
        return checker(channel, TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/Image"))

    assert problem(_image(4, 3, 6, 24)) is None
    assert problem(_image(4, 3, 8, 32)) is None  # padded rows
    assert "step * height" in problem(_image(4, 3, 6, 23))
    assert "bytes per pixel" in problem(_image(4, 3, 5, 20))
    assert "bytes per pixel" in problem(_image(2, 2, 4, 8, "rgb8"))
    assert problem(_image(2, 2, 4, 8, "exotic_encoding")) is None  # size only
    raw = bytes(TYPESTORE.serialize_cdr(_image(4, 3, 6, 24), "sensor_msgs/msg/Image"))
    assert "does not deserialise" in checker(channel, raw[:-5])
    assert "does not deserialise" in checker(channel, raw + bytes(16))
    assert "message encoding" in checker(BagChannel(1, "/x", "sensor_msgs/msg/Image", "json"), raw)
    unknown = BagChannel(2, "/y", "nope_msgs/msg/Thing", "cdr", "ros2msg", "int32 ]]] x")
    assert "cannot be parsed" in checker(unknown, raw)
    assert [bytes_per_pixel(e) for e in ("mono16", "32FC1", "16UC3", "bayer_rggb16")] == [
        2,
        4,
        6,
        2,
    ]
    assert bytes_per_pixel("unknown") is None


def test_point_cloud_sizes_are_checked() -> None:
    checker = MessageChecker()
    t = TYPESTORE.types
    field = t["sensor_msgs/msg/PointField"]
    header = t["std_msgs/msg/Header"](t["builtin_interfaces/msg/Time"](0, 0), "f")
    channel = BagChannel(1, "/c", "sensor_msgs/msg/PointCloud2", "cdr")

    def cloud(row_step: int, n: int, offset: int = 4):
        fields = [field("u", 0, 7, 1), field("v", offset, 7, 1)]
        msg = t["sensor_msgs/msg/PointCloud2"](
            header, 1, 3, fields, False, 8, row_step, np.zeros(n, np.uint8), True
        )
        return checker(channel, TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))

    assert cloud(24, 24) is None
    assert "row_step * height" in cloud(24, 20)
    assert "point_step * width" in cloud(16, 16)
    assert "beyond point_step" in cloud(24, 24, offset=6)


def test_an_image_of_the_wrong_size_in_a_sealed_bag_is_refused(tmp_path) -> None:
    path = tmp_path / "bad_image"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/fluoro/image_raw", "sensor_msgs/msg/Image", typestore=TYPESTORE)
        for k, n in enumerate((24, 23)):
            raw = TYPESTORE.serialize_cdr(_image(4, 3, 6, n), "sensor_msgs/msg/Image")
            w.write(conn, 1000 + k, raw)
    mcap = path / "bad_image.mcap"
    with pytest.raises(BagError, match="step"):
        write_checksums(mcap)  # sealed, then verified whole
    report = verify_bag(mcap, check_messages=False)
    assert report.checksummed and report.messages == 2
    with pytest.raises(BagError, match=r"Image step \* height = 6 \* 4 = 24 != len\(data\) 23"):
        verify_bag(path)  # the rosbag2 directory
    with pytest.raises(BagError, match="step"):
        bag_play.open_bag(path)


def test_decompression_is_bounded_and_clean() -> None:
    raw = bytes(range(256)) * 40
    z, l4 = zstd.compress(raw), lz4.frame.compress(raw)
    assert decompress("zstd", z, len(raw)) == (raw, None)
    assert decompress("lz4", l4, len(raw)) == (raw, None)
    assert decompress("", raw, len(raw)) == (raw, None)
    assert "more than the declared" in decompress("zstd", z, 100)[1]
    assert "more than the declared" in decompress("lz4", l4, 100)[1]
    assert "truncated" in decompress("zstd", z[:-6], len(raw))[1]
    assert "decompression failed" in decompress("zstd", b"\x28\xb5\x2f\xfdgarbage", 10)[1]
    assert "decompression failed" in decompress("lz4", b"\x04\x22\x4d\x18garbage", 10)[1]
    assert "unknown chunk compression" in decompress("bz2", raw, len(raw))[1]


# ---------------------------------------------------------------------- bag folders


def test_rosbag2_folder_metadata_is_checked(tmp_path) -> None:
    folder = tmp_path / "bag"
    folder.mkdir()
    shutil.copyfile(SHIPPED_BAG, folder / "bag_0.mcap")
    meta = folder / "metadata.yaml"
    head = "rosbag2_bagfile_information:\n  storage_identifier: mcap\n"
    meta.write_text(head + "  relative_file_paths: [bag_0.mcap]\n")
    assert verify_bag(folder).messages == 122
    for files, text in (
        ("[../outside.mcap]", "not a file name"),
        ("[missing.mcap]", "does not exist"),
        ("7", "not a list"),
    ):
        meta.write_text(head + f"  relative_file_paths: {files}\n")
        with pytest.raises(BagError, match=text):
            verify_bag(folder)
    meta.write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(BagError, match=r"metadata\.yaml"):
        verify_bag(folder)
    meta.write_bytes(b"\xff\xfe not utf-8")
    with pytest.raises(BagError, match=r"metadata\.yaml"):
        verify_bag(folder)


# ---------------------------------------------------------------------- the play command


def test_play_refuses_a_corrupt_bag_with_exit_2_and_one_line(tmp_path, shipped_bytes, capsys):
    bad = tmp_path / "flipped.mcap"
    data = bytearray(shipped_bytes)
    data[3_000_000] ^= 0x04
    bad.write_bytes(data)
    with pytest.raises(BagError, match="at byte") as info:
        BagPlayer(bad)  # before any node exists (no rclpy context needed)
    # The chunk record holding the flipped byte: at most a chunk's length before it.
    assert 3_000_000 - 2**20 < info.value.offset <= 3_000_000
    assert bag_play.main([str(bad), "--fast"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("play: error: cannot read bag "), err
    assert str(bad) in err[0] and "CRC mismatch" in err[0]
    assert f"at byte {info.value.offset}" in err[0]
    assert cli_main.main(["play", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "at byte" in err[0], err
    bare = tmp_path / "bare.mcap"
    _strip_checksums(SHIPPED_BAG, bare)
    assert bag_play.main([str(bare), "--require-checksums"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no checksums" in err[0], err


def test_sqlite_bags_get_the_message_checks(tmp_path) -> None:
    path = tmp_path / "sq"
    string = TYPESTORE.types["std_msgs/msg/String"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection("/s", "std_msgs/msg/String", typestore=TYPESTORE)
        w.write(conn, 5, TYPESTORE.serialize_cdr(string("hi"), "std_msgs/msg/String"))
        w.write(conn, 6, b"\x00\x01\x00\x00\xff\xff\xff\x7f")  # a string longer than the data
    with pytest.raises(BagError, match=r"does not deserialise.*\(message 1\)"):
        VerifiedBag(path)
    report = verify_bag(path, check_messages=False)
    assert report.storage == "sqlite3" and report.messages == 2 and not report.checksummed
    assert "SQLite" in unchecked_note(report)
    db = path / "sq.db3"
    db.write_bytes(db.read_bytes()[:100])
    with pytest.raises(BagError, match="cannot read bag"):
        verify_bag(path)
