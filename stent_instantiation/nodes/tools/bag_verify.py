"""Integrity of rosbag2 bags: verified before anything is played, sealed when recorded.

Policy (docs/bags.md, "Integrity"): a bag is **refused whole, up front**. :class:`VerifiedBag`
reads every file of the bag once and checks everything that can be checked
(:mod:`.mcap_check`: structure, lengths, decompression, every CRC, the summary against the
data; :mod:`.bag_messages`: every message against its schema, image and point-cloud sizes)
before a single message is handed out. :meth:`VerifiedBag.messages` then re-reads each
chunk and hands out its messages only if the chunk's bytes are exactly those that were
verified (a CRC-32 of the whole record, kept from the first pass): a file changed during a
play stops it with the same error instead of publishing something unverified.

A file whose CRC fields are all 0 (``rosbags``' writer writes none) passes the structural
and message checks, but a bit flip inside compressed message data can go unseen:
:attr:`BagReport.checksummed` says which case a bag is. ``record-sim`` writes every CRC
(:func:`write_checksums`, after the ``rosbags`` writer has closed the file).

Any failure is a :class:`BagError` (a ``StentInstantiationError``) with a one-line message
naming the bag, what is wrong and the byte offset; no ``struct.error``, ``ZstdError``,
``UnicodeDecodeError``, ``MemoryError`` or ``KeyError`` gets out. SQLite (``.db3``) storage
has no checksums: its messages get the message checks only.
"""

from __future__ import annotations

import heapq
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

from stent_instantiation.nodes.tools.bag_messages import MessageChecker, bytes_per_pixel
from stent_instantiation.nodes.tools.mcap_check import (
    MCAP_MAGIC,
    BagChannel,
    BagError,
    Block,
    McapFile,
    McapReport,
    RawMessage,
    VerifyLimits,
    crc_range,
    one_line,
    unexpected,
)

__all__ = [
    "MCAP_MAGIC",
    "BagChannel",
    "BagError",
    "BagMessage",
    "BagReport",
    "McapReport",
    "VerifiedBag",
    "VerifyLimits",
    "bag_files",
    "bytes_per_pixel",
    "verify_bag",
    "verify_mcap",
    "write_checksums",
]


@dataclass(frozen=True)
class BagMessage:
    """One verified message.

    Attributes:
        topic: its topic.
        msgtype: its ROS type name.
        log_time_ns: the bag's log time (ns since the Unix epoch).
        data: the serialised CDR bytes.
        offset: byte offset of the record (chunk or message) that held it.
        path: the file that held it.
    """

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    offset: int
    path: Path


@dataclass(frozen=True)
class BagReport:
    """What :func:`verify_bag` checked: one report per storage file.

    Attributes:
        path: the bag (a file or a rosbag2 directory).
        storage: ``mcap`` or ``sqlite3``.
        files: per MCAP file, its :class:`McapReport` (empty for ``sqlite3``).
        messages: messages in the bag.
    """

    path: Path
    storage: str
    files: tuple[McapReport, ...]
    messages: int

    @property
    def checksummed(self) -> bool:
        """True when every file's message bytes were covered by CRCs (never for sqlite3)."""
        return self.storage == "mcap" and all(f.checksummed for f in self.files)


def _not_found(path: Path) -> BagError:
    return BagError(
        f"bag not found: {path} (expected an .mcap file or a rosbag2 directory with metadata.yaml)",
        bag=path,
    )


def bag_files(path: str | Path, limits: VerifyLimits | None = None) -> tuple[str, list[Path]]:
    """The storage (``mcap`` or ``sqlite3``) and the files of a bag.

    A bag is an ``.mcap`` (or ``.db3``) file, a rosbag2 directory (its ``metadata.yaml``
    names the files, which must be plain names inside it), or a directory without
    ``metadata.yaml`` that holds exactly one ``.mcap`` file.

    Raises:
        BagError: the path does not exist, or is no bag of these kinds.
    """
    p = Path(path)
    if not p.exists():
        raise _not_found(p)
    if not p.is_dir():
        return ("sqlite3" if p.suffix.lower() == ".db3" else "mcap"), [p]
    meta = p / "metadata.yaml"
    if not meta.is_file():
        files = sorted(p.glob("*.mcap"))
        if len(files) != 1:
            raise BagError(
                f"{p} is a directory without metadata.yaml and with {len(files)} .mcap "
                "files; expected a rosbag2 directory or one .mcap file",
                bag=p,
            )
        return "mcap", files
    return _metadata_files(p, meta, limits or VerifyLimits())


def _metadata_files(bag: Path, meta: Path, limits: VerifyLimits) -> tuple[str, list[Path]]:
    import yaml

    def bad(what: str) -> BagError:
        return BagError(f"cannot read bag {bag}: {meta.name}: {one_line(what)}", bag=meta)

    try:
        if meta.stat().st_size > limits.max_metadata_yaml_bytes:
            raise bad(f"larger than {limits.max_metadata_yaml_bytes} bytes")
        doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError, RecursionError) as exc:
        raise bad(f"{type(exc).__name__}: {exc}") from exc
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise bad("rosbag2_bagfile_information: missing or not a mapping")
    storage = info.get("storage_identifier")
    if storage not in ("mcap", "sqlite3"):
        raise bad(f"storage_identifier: {storage!r} is not 'mcap' or 'sqlite3'")
    names = info.get("relative_file_paths")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise bad(f"relative_file_paths: {names!r} is not a list of file names")
    files = []
    for name in names:
        if Path(name).name != name or name in (".", ".."):
            raise bad(f"relative_file_paths: {name!r} is not a file name inside the bag")
        if not (bag / name).is_file():
            raise bad(f"relative_file_paths: {name!r} does not exist")
        files.append(bag / name)
    return storage, files


class _SqliteFile:
    """A ``.db3`` file read by ``rosbags``: the message checks only (no checksums)."""

    def __init__(self, path: Path, checker: MessageChecker | None, bag: Path) -> None:
        self.path, self.checker, self.bag = path, checker, bag
        self.channels: dict[int, BagChannel] = {}

    def _fail(self, what: str) -> NoReturn:
        raise BagError(f"cannot read bag {self.bag}: {one_line(what, 300)}", bag=self.bag)

    def iterate(self, topics: frozenset[str] | None, verify: bool) -> Iterator[BagMessage]:
        """The messages (on ``topics``; None: all), each checked if ``verify``."""
        from rosbags.rosbag2 import Reader

        try:
            with Reader(self.path) as reader:
                for c in reader.connections:
                    ext = getattr(c, "ext", None)
                    enc = getattr(ext, "serialization_format", "cdr")
                    self.channels[c.id] = BagChannel(c.id, c.topic, c.msgtype, enc)
                conns = [c for c in reader.connections if topics is None or c.topic in topics]
                for n, (c, ts, raw) in enumerate(reader.messages(connections=conns)):
                    channel = self.channels[c.id]
                    issue = self.checker.problem(channel, raw) if verify and self.checker else None
                    if issue:
                        self._fail(f"{issue} (message {n})")
                    yield BagMessage(c.topic, c.msgtype, int(ts), bytes(raw), -1, self.path)
        except BagError:
            raise
        except Exception as exc:  # rosbags, sqlite3: no common base
            self._fail(f"{type(exc).__name__}: {exc}")


class VerifiedBag:
    """A bag that passed :func:`verify_mcap` (every file) and hands out verified messages.

    Args:
        path: the bag (:func:`bag_files`).
        limits: sizes refused up front (default :class:`VerifyLimits`).
        check_messages: deserialise and check every message in the verify pass.

    Raises:
        BagError: the bag is missing, unreadable or corrupt (nothing was handed out).
    """

    def __init__(
        self, path: str | Path, limits: VerifyLimits | None = None, *, check_messages: bool = True
    ) -> None:
        self.path = Path(path)
        limits = limits or VerifyLimits()
        checker = MessageChecker() if check_messages else None
        storage, files = bag_files(self.path, limits)
        self._mcap = [McapFile(p, limits, checker, self.path) for p in files]
        self._sqlite = [_SqliteFile(p, checker, self.path) for p in files]
        reports: tuple[McapReport, ...] = ()
        if storage == "mcap":
            self._sqlite = []
            reports = tuple(m.verify() for m in self._mcap)
            n_messages = sum(r.messages for r in reports)
            channel_lists = [m.channels.values() for m in self._mcap]
        else:
            self._mcap = []
            n_messages = sum(sum(1 for _ in s.iterate(None, True)) for s in self._sqlite)
            channel_lists = [s.channels.values() for s in self._sqlite]
        #: What the verify pass checked.
        self.report = BagReport(self.path, storage, reports, n_messages)
        #: One channel per topic (the first file's), in the order of the files.
        self.channels: list[BagChannel] = _merge_channels(self.path, channel_lists)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """The messages on ``topics`` (None: all), in log-time order within each file.

        Each chunk is read again and its messages are handed out only if the chunk's bytes
        are those that were verified (else :class:`BagError`, before any of them).
        """
        wanted = None if topics is None else frozenset(topics)
        for m in self._mcap:
            yield from _file_messages(m, wanted)
        for s in self._sqlite:
            yield from s.iterate(wanted, True)


def _merge_channels(bag: Path, lists: Iterable[Iterable[BagChannel]]) -> list[BagChannel]:
    out: dict[str, BagChannel] = {}
    for channels in lists:
        for c in channels:
            first = out.setdefault(c.topic, c)
            if first.msgtype != c.msgtype:
                raise BagError(
                    f"cannot read bag {bag}: topic {c.topic!r} has two types, "
                    f"{first.msgtype} and {c.msgtype}",
                    bag=bag,
                )
    return list(out.values())


def _file_messages(m: McapFile, topics: frozenset[str] | None) -> Iterator[BagMessage]:
    wanted = {cid for cid, c in m.channels.items() if topics is None or c.topic in topics}
    blocks = [b for b in m.blocks if any(cid in wanted for cid in b.channel_counts)]
    try:
        f = m.path.open("rb")
    except OSError as exc:
        m.fail(0, f"cannot open it again: {exc.strerror or exc}")

    def one(block: Block) -> Iterator[tuple[int, int, int, RawMessage | None]]:
        yield block.start_ns, block.seq, -1, None  # heapq.merge reads a chunk only when due
        try:
            messages = m.read_block(f, block)
        except BagError:
            raise
        except OSError as exc:
            m.fail(block.pos, f"cannot read it again: {exc.strerror or exc}")
        except Exception as exc:  # MemoryError, or a case the checks missed: still clean
            raise unexpected(m.bag, exc) from exc
        for i, raw in enumerate(messages):
            if raw.channel_id in wanted:
                yield raw.log_time, block.seq, i, raw

    by_seq = {b.seq: b.pos for b in blocks}
    with f:
        for _, seq, _, raw in heapq.merge(*(one(b) for b in blocks)):
            if raw is not None:
                c = m.channels[raw.channel_id]
                yield BagMessage(c.topic, c.msgtype, raw.log_time, raw.data, by_seq[seq], m.path)


def verify_bag(
    path: str | Path, limits: VerifyLimits | None = None, *, check_messages: bool = True
) -> BagReport:
    """Verify every file of a bag (:class:`VerifiedBag`); return the report.

    Raises:
        BagError: the bag is missing, unreadable or corrupt (the message names the bag, what
            is wrong and the byte offset).
    """
    return VerifiedBag(path, limits, check_messages=check_messages).report


def verify_mcap(
    path: str | Path, limits: VerifyLimits | None = None, *, check_messages: bool = True
) -> McapReport:
    """Verify one MCAP file (module docstring) and return its report.

    Args:
        path: the ``.mcap`` file.
        limits: sizes refused up front (default :class:`VerifyLimits`).
        check_messages: also deserialise and check every message.

    Raises:
        BagError: anything wrong, with the byte offset.
    """
    checker = MessageChecker() if check_messages else None
    return McapFile(Path(path), limits or VerifyLimits(), checker).verify()


def write_checksums(path: str | Path) -> McapReport:
    """Set every CRC of an MCAP file in place, then verify it whole.

    ``rosbags``' writer leaves the chunks' ``uncompressed_crc``, the Data End
    ``data_section_crc`` and the footer's ``summary_crc`` at 0 (not computed). This fills
    them in (same length, so nothing moves; the file stays deterministic): chunk CRCs
    first, then the data section's (which covers them), then the summary's.

    Raises:
        BagError: the file is not a well-formed MCAP file (it is left as it was).
    """
    p = Path(path)
    m = McapFile(p, VerifyLimits(), None)
    m.verify()
    try:
        with p.open("r+b") as f:
            for block in m.blocks:
                if block.chunk is None:
                    continue
                f.seek(block.pos)
                record = f.read(block.length)
                _, _, data = m.unpack_chunk(record[9:], block.pos)
                f.seek(block.pos + 9 + 24)  # start, end, uncompressed size: 3 x uint64
                f.write(zlib.crc32(data).to_bytes(4, "little"))
            f.flush()
            data_crc = crc_range(f, 0, m.data_end_pos)
            f.seek(m.data_end_pos + 9)
            f.write(data_crc.to_bytes(4, "little"))
            if m.summary_start:
                f.flush()
                crc = crc_range(f, m.summary_start, m.footer_pos)
                f.seek(m.footer_pos)
                crc = zlib.crc32(f.read(25), crc)  # opcode, length, the two offsets
                f.seek(m.footer_pos + 25)
                f.write(crc.to_bytes(4, "little"))
    except OSError as exc:
        raise BagError(f"cannot write the checksums of {p}: {exc.strerror or exc}", bag=p) from exc
    return verify_mcap(p)
