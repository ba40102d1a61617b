"""One MCAP file, checked record by record (the core of :mod:`.bag_verify`).

:class:`McapFile` walks a file once (:meth:`McapFile.verify`) and checks:

- the leading and trailing magic, the header record (profile ``ros2``), the footer;
- every record's declared length against the bytes that are left (refused before anything
  is read or allocated) and against :class:`VerifyLimits`; only the records the MCAP spec
  allows in each section (unknown or private opcodes are refused, so a flipped opcode
  cannot make a chunk disappear);
- every chunk: its compressed size against its record, its decompression (zstd, lz4 or
  none; bounded by the declared size, which must be met exactly), its ``uncompressed_crc``
  when it is not 0, its records (schemas, channels, messages: known channel, log time inside
  the chunk's range);
- the Data End record's ``data_section_crc`` (every byte from the file's start to it) and
  the footer's ``summary_crc`` when they are not 0;
- the message indexes against the messages of their chunk, and the summary (schemas,
  channels, chunk indexes, statistics, metadata and attachment indexes, summary offsets)
  against the data section: other readers (``rosbags``) locate chunks through it;
- every message, through a checker (:class:`.bag_messages.MessageChecker`).

It keeps, per chunk (or unchunked message), the CRC-32 of the whole record, so that
:meth:`McapFile.read_block` hands out messages only from bytes identical to those verified.
Every failure is a :class:`BagError` naming the bag, what is wrong and the byte offset.

Why our own reader and not the ``mcap`` package (PyPI, which can validate CRCs): a
corrupted or hostile bag must end in one clean error without a large allocation, and
``mcap``'s reader reads a record's declared length and decompresses a chunk to its
declared size before it can check anything; it also trusts the summary section, which
``rosbags`` (the reader behind the rest of the tools) uses to locate chunks. The checks
here bound every length by the bytes left and by :class:`VerifyLimits` first, and compare
the summary with the data section, which is what the integrity guarantee rests on.
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, NoReturn

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.nodes.tools.mcap_fields import Fields, decompress, one_line

__all__ = [
    "MCAP_MAGIC",
    "BagChannel",
    "BagError",
    "Block",
    "McapFile",
    "McapReport",
    "MessageProblem",
    "RawMessage",
    "VerifyLimits",
    "crc_range",
    "one_line",
    "unexpected",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_BYTES = 1 + 8 + 20 + 8  # the footer record and the trailing magic
_MIN_FILE_BYTES = 8 + 9 + 8 + 9 + 4 + _FOOTER_BYTES
_OP_NAMES = {
    0x01: "header",
    0x02: "footer",
    0x03: "schema",
    0x04: "channel",
    0x05: "message",
    0x06: "chunk",
    0x07: "message index",
    0x08: "chunk index",
    0x09: "attachment",
    0x0A: "attachment index",
    0x0B: "statistics",
    0x0C: "metadata",
    0x0D: "metadata index",
    0x0E: "summary offset",
    0x0F: "data end",
}
_SUMMARY_OPS = {0x03, 0x04, 0x08, 0x0A, 0x0B, 0x0D}


class BagError(StentInstantiationError):
    """A bag cannot be read, is corrupt, or cannot be played.

    Args:
        message: one line naming the bag, what is wrong and (for corruption) the byte.
        bag: the bag file, where there is one.
        offset: the byte offset in ``bag`` of the record that is wrong, where known.
    """

    def __init__(self, message: str, *, bag: str | Path | None = None, offset: int | None = None):
        super().__init__(message)
        self.bag = None if bag is None else str(bag)
        self.offset = offset


@dataclass(frozen=True)
class VerifyLimits:
    """Sizes above which a bag is refused before anything is allocated.

    Attributes:
        max_record_bytes: declared length of one record in the file (bytes).
        max_chunk_bytes: declared uncompressed size of one chunk (bytes).
        max_metadata_yaml_bytes: a rosbag2 directory's ``metadata.yaml`` (bytes).
    """

    max_record_bytes: int = 1 << 30
    max_chunk_bytes: int = 1 << 30
    max_metadata_yaml_bytes: int = 1 << 20


@dataclass(frozen=True)
class BagChannel:
    """One connection of a bag: an MCAP channel and its schema.

    Attributes:
        id: the channel id in its file.
        topic: the topic name.
        msgtype: the ROS type name, ``pkg/msg/Name``.
        message_encoding: ``cdr`` for ROS 2.
        schema_encoding: ``ros2msg`` or ``ros2idl`` ("" where there is no schema).
        schema_data: the message definition text.
    """

    id: int
    topic: str
    msgtype: str
    message_encoding: str
    schema_encoding: str = ""
    schema_data: str = ""


@dataclass(frozen=True)
class McapReport:
    """What :func:`verify_mcap` checked in one file.

    Attributes:
        path: the file.
        size_bytes: its size.
        profile: the header's profile (``ros2``).
        library: the writer named in the header.
        chunks: chunk records.
        chunks_with_crc: chunks whose ``uncompressed_crc`` was set (and matched).
        unchunked_messages: message records outside chunks.
        data_crc: True if the Data End CRC was set (and matched).
        summary_crc: True if the footer's summary CRC was set (and matched).
        has_summary: True if the file has a summary section (checked against the data).
        messages_per_topic: topic -> messages.
        start_ns: the earliest log time (None without messages).
        end_ns: the latest log time (None without messages).
    """

    path: Path
    size_bytes: int
    profile: str
    library: str
    chunks: int
    chunks_with_crc: int
    unchunked_messages: int
    data_crc: bool
    summary_crc: bool
    has_summary: bool
    messages_per_topic: dict[str, int]
    start_ns: int | None
    end_ns: int | None

    @property
    def messages(self) -> int:
        """Messages in the file."""
        return sum(self.messages_per_topic.values())

    @property
    def checksummed(self) -> bool:
        """True when every message byte is covered by a CRC that was checked."""
        chunk_crcs = self.chunks_with_crc == self.chunks and self.unchunked_messages == 0
        return self.data_crc or chunk_crcs


#: What is wrong with one message of a channel (None: nothing).
MessageProblem = Callable[[BagChannel, bytes], "str | None"]


# ---------------------------------------------------------------------- one file


@dataclass
class Block:
    """A chunk or an unchunked message record, as the verify pass saw it."""

    seq: int
    pos: int
    length: int  # the whole record, opcode and length included
    record_crc: int
    start_ns: int
    end_ns: int
    channel_counts: Counter[int]
    chunk: tuple[int, int, int, str, int] | None = None  # start, end, usize, compression, csize
    crc_set: bool = False
    index_offsets: dict[int, int] = field(default_factory=dict)
    index_end: int = 0


@dataclass(frozen=True)
class RawMessage:
    """One message record: its channel id, log time (ns) and CDR bytes."""

    channel_id: int
    log_time: int
    data: bytes


class McapFile:
    """The verify pass over one MCAP file and the re-checked reading of its messages.

    Args:
        path: the file.
        limits: sizes refused up front.
        checker: what is wrong with one message (None: skip the message checks).
        bag: the name used in messages (the bag the user named).
    """

    def __init__(
        self,
        path: Path,
        limits: VerifyLimits,
        checker: MessageProblem | None,
        bag: Path | None = None,
    ) -> None:
        self.path = path
        self.bag = bag or path
        self.limits = limits
        self.checker = checker
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.channels: dict[int, BagChannel] = {}
        self.blocks: list[Block] = []
        self._attachments: dict[int, tuple[int, int, str]] = {}
        self._metadata: dict[int, tuple[int, str]] = {}
        self._last_chunk: dict[int, tuple[int, int]] = {}  # inner offset -> channel, time
        self.size = 0
        #: Byte offsets of the Data End record, the summary (0: none) and the footer.
        self.data_end_pos = self.summary_start = self.footer_pos = 0

    def fail(self, offset: int, what: str) -> NoReturn:
        """Raise the :class:`BagError` for ``what`` at ``offset``."""
        name = self.bag if self.bag == self.path else f"{self.bag} ({self.path.name})"
        raise BagError(
            f"cannot read bag {name}: {one_line(what, 300)} at byte {offset}",
            bag=self.bag,
            offset=offset,
        )

    # ------------------------------------------------------------ records
    def _read_record(self, f: BinaryIO, pos: int, limit: int) -> tuple[int, bytes, bytes]:
        """Opcode, the 9 header bytes and the body of the record at ``pos``."""
        if limit - pos < 9:
            self.fail(pos, f"a record needs 9 bytes, {max(limit - pos, 0)} left (truncated?)")
        f.seek(pos)
        head = f.read(9)
        if len(head) != 9:
            self.fail(pos, "the file is shorter than when it was opened")
        op, n = head[0], int.from_bytes(head[1:], "little")
        what = _OP_NAMES.get(op, f"opcode 0x{op:02x}")
        if n > limit - pos - 9:
            self.fail(pos, f"{what} record declares {n} bytes, only {limit - pos - 9} left")
        if n > self.limits.max_record_bytes:
            self.fail(pos, f"{what} record of {n} bytes exceeds the limit")
        body = f.read(n)
        if len(body) != n:
            self.fail(pos, "the file is shorter than when it was opened")
        return op, head, body

    def _fields(self, body: bytes | memoryview, pos: int, op: int) -> Fields:
        return Fields(body, pos + 9, self.fail, f"{_OP_NAMES.get(op, 'record')} record")

    def _schema(self, f: Fields, pos: int) -> tuple[int, tuple[str, str, str]]:
        sid = f.uint(2, "id")
        value = (f.text("name"), f.text("encoding"), f.text("data"))
        f.end()
        if sid == 0:
            self.fail(pos, "schema record with id 0")
        return sid, value

    def _channel(self, f: Fields, pos: int) -> BagChannel:
        cid, sid = f.uint(2, "id"), f.uint(2, "schema_id")
        topic, encoding = f.text("topic"), f.text("message_encoding")
        f.string_map("metadata")
        f.end()
        if sid and sid not in self.schemas:
            self.fail(pos, f"channel {topic!r} names schema {sid}, which is not defined before it")
        name, s_enc, s_data = self.schemas.get(sid, ("", "", ""))
        if not name:
            self.fail(pos, f"channel {topic!r} has no schema (ROS 2 bags need the type)")
        return BagChannel(cid, topic, name, encoding, s_enc, s_data)

    def _define(self, op: int, f: Fields, pos: int) -> None:
        """A schema or channel record in the data section (a redefinition must be equal)."""
        if op == 0x03:
            sid, value = self._schema(f, pos)
            if self.schemas.setdefault(sid, value) != value:
                self.fail(pos, f"schema {sid} is redefined differently")
            return
        channel = self._channel(f, pos)
        if self.channels.setdefault(channel.id, channel) != channel:
            self.fail(pos, f"channel {channel.id} is redefined differently")

    def _message(
        self, f: Fields, pos: int, span: tuple[int, int] | None, verify: bool = True
    ) -> RawMessage:
        cid = f.uint(2, "channel_id")
        f.uint(4, "sequence")
        log_time = f.uint(8, "log_time")
        f.uint(8, "publish_time")
        data = bytes(f.rest())
        channel = self.channels.get(cid)
        if channel is None:
            self.fail(pos, f"message on channel {cid}, which is not defined before it")
        if span is not None and not span[0] <= log_time <= span[1]:
            self.fail(pos, f"message log time {log_time} outside its chunk's {span[0]}..{span[1]}")
        if verify and self.checker is not None:
            issue = self.checker(channel, data)
            if issue:
                self.fail(pos, issue)
        return RawMessage(cid, log_time, data)

    # ------------------------------------------------------------ chunks
    def unpack_chunk(
        self, body: bytes, pos: int
    ) -> tuple[tuple[int, int, int, str, int], int, bytes]:
        """A chunk record's header, its stored CRC and its decompressed records.

        The header is (start, end, uncompressed size, compression, compressed size); the
        size is checked here, the CRC is not.
        """
        f = self._fields(body, pos, 0x06)
        start, end, usize = f.uint(8, "start"), f.uint(8, "end"), f.uint(8, "size")
        crc = f.uint(4, "uncompressed_crc")
        compression = f.text("compression")
        csize = f.uint(8, "compressed_size")
        if csize != f.left:
            self.fail(pos, f"chunk declares {csize} compressed bytes, its record holds {f.left}")
        if usize > self.limits.max_chunk_bytes:
            self.fail(pos, f"chunk declares {usize} uncompressed bytes, over the limit")
        data, issue = decompress(compression, bytes(f.rest()), usize)
        if issue is None and len(data) != usize:
            issue = f"chunk decompresses to {len(data)} bytes, it declares {usize}"
        if issue:
            self.fail(pos, issue)
        return (start, end, usize, compression, csize), crc, data

    def _chunk_records(
        self, body: bytes, pos: int, verify: bool
    ) -> tuple[tuple[int, int, int, str, int], int, list[tuple[int, RawMessage]]]:
        """A chunk's header, its CRC and its messages (inner offset, message).

        ``verify``: check the CRC and the messages (False: the bytes are known to be good).
        """
        header, crc, data = self.unpack_chunk(body, pos)
        start, end, usize = header[:3]
        if verify and crc and zlib.crc32(data) != crc:
            self.fail(
                pos, f"chunk CRC mismatch (stored {crc:#010x}, data {zlib.crc32(data):#010x})"
            )
        messages: list[tuple[int, RawMessage]] = []
        view = memoryview(data)
        inner = 0
        while inner < usize:
            if usize - inner < 9:
                self.fail(pos, f"chunk record at chunk offset {inner} is truncated")
            op, n = data[inner], int.from_bytes(data[inner + 1 : inner + 9], "little")
            if n > usize - inner - 9:
                self.fail(pos, f"chunk record at chunk offset {inner} declares {n} bytes")
            what = f"{_OP_NAMES.get(op, 'record')} record at chunk offset {inner}"
            rec = Fields(view[inner + 9 : inner + 9 + n], pos, self.fail, what, exact=False)
            if op in (0x03, 0x04):
                self._define(op, rec, pos)
            elif op == 0x05:
                messages.append((inner, self._message(rec, pos, (start, end), verify)))
            else:
                self.fail(pos, f"{_OP_NAMES.get(op, f'opcode 0x{op:02x}')} record inside a chunk")
            inner += 9 + n
        return header, crc, messages

    def _add_chunk(self, pos: int, head: bytes, body: bytes) -> Block:
        header, crc, messages = self._chunk_records(body, pos, verify=True)
        counts = Counter(m.channel_id for _, m in messages)
        self._last_chunk = {inner: (m.channel_id, m.log_time) for inner, m in messages}
        block = Block(
            len(self.blocks),
            pos,
            len(head) + len(body),
            zlib.crc32(body, zlib.crc32(head)),
            header[0],
            header[1],
            counts,
            header,
            crc_set=bool(crc),
        )
        block.index_end = pos + block.length
        self.blocks.append(block)
        return block

    def _message_index(self, f: Fields, pos: int) -> None:
        cid = f.uint(2, "channel_id")
        raw = f.take(f.uint(4, "records length"), "records")
        f.end()
        block = self.blocks[-1] if self.blocks else None
        if block is None or block.chunk is None or block.index_end != pos:
            self.fail(pos, "message index record that does not follow a chunk")
        if len(raw) % 16 or cid in block.index_offsets:
            self.fail(pos, f"message index for channel {cid}: bad length or repeated")
        entries = list(struct.iter_unpack("<QQ", raw))
        for ts, inner in entries:
            if self._last_chunk.get(inner) != (cid, ts):
                self.fail(pos, f"message index entry (time {ts}, chunk offset {inner}) is wrong")
        if len(entries) != block.channel_counts.get(cid, 0):
            self.fail(pos, f"message index for channel {cid} lists {len(entries)} messages")
        block.index_offsets[cid] = pos
        block.index_end = pos + 9 + f.size

    def _attachment(self, f: Fields, pos: int) -> None:
        f.uint(8, "log_time")
        f.uint(8, "create_time")
        name = f.text("name")
        f.text("media_type")
        size = f.uint(8, "data length")
        f.take(size, "data")
        covered = f.size - f.left
        crc = f.uint(4, "crc")
        f.end()
        if crc and zlib.crc32(bytes(f.head(covered))) != crc:
            self.fail(pos, f"attachment {name!r} CRC mismatch")
        self._attachments[pos] = (9 + f.size, size, name)

    def _data_record(self, op: int, pos: int, head: bytes, body: bytes) -> None:
        f = self._fields(body, pos, op)
        if op in (0x03, 0x04):
            self._define(op, f, pos)
        elif op == 0x05:
            msg = self._message(f, pos, None)
            self.blocks.append(
                Block(
                    len(self.blocks),
                    pos,
                    len(head) + len(body),
                    zlib.crc32(body, zlib.crc32(head)),
                    msg.log_time,
                    msg.log_time,
                    Counter([msg.channel_id]),
                )
            )
        elif op == 0x06:
            self._add_chunk(pos, head, body)
        elif op == 0x07:
            self._message_index(f, pos)
        elif op == 0x09:
            self._attachment(f, pos)
        elif op == 0x0C:
            name = f.text("name")
            f.string_map("metadata")
            f.end()
            self._metadata[pos] = (9 + len(body), name)
        else:
            what = _OP_NAMES.get(op, f"unknown opcode 0x{op:02x}")
            self.fail(pos, f"{what} record in the data section")

    # ------------------------------------------------------------ whole file
    def _data_section(self, f: BinaryIO, footer_pos: int) -> tuple[int, bool, str, str]:
        """Walk the data section: (end of Data End, data CRC set, profile, library)."""
        op, head, body = self._read_record(f, 8, footer_pos)
        if op != 0x01:
            self.fail(8, f"the first record is {_OP_NAMES.get(op, hex(op))}, not the header")
        h = self._fields(body, 8, op)
        profile, library = h.text("profile"), h.text("library")
        h.end()
        if profile != "ros2":
            self.fail(8, f"header profile is {profile!r}, not 'ros2'")
        crc = zlib.crc32(body, zlib.crc32(head, zlib.crc32(MCAP_MAGIC)))
        pos = 8 + 9 + len(body)
        while True:
            op, head, body = self._read_record(f, pos, footer_pos)
            if op == 0x0F:
                self.data_end_pos = pos
                stored = self._fields(body, pos, op).uint(4, "data_section_crc")
                if stored and stored != crc:
                    self.fail(pos, f"data section CRC mismatch ({stored:#010x} != {crc:#010x})")
                return pos + 9 + len(body), bool(stored), profile, library
            if op in (0x01, 0x02):
                self.fail(pos, f"{_OP_NAMES[op]} record inside the data section")
            self._data_record(op, pos, head, body)
            crc = zlib.crc32(body, zlib.crc32(head, crc))
            pos += 9 + len(body)

    def _footer(self, f: BinaryIO) -> tuple[int, int, int, bytes]:
        f.seek(self.size - _FOOTER_BYTES)
        tail = f.read(_FOOTER_BYTES)
        footer_pos = self.size - _FOOTER_BYTES
        if len(tail) != _FOOTER_BYTES or tail[-8:] != MCAP_MAGIC:
            self.fail(self.size - 8, "trailing magic missing (truncated or not an MCAP file)")
        if tail[:9] != b"\x02" + (20).to_bytes(8, "little"):
            self.fail(footer_pos, "no footer record before the trailing magic")
        summary_start, offset_start, crc = struct.unpack_from("<QQI", tail, 9)
        return summary_start, offset_start, crc, tail[:25]

    def verify(self) -> McapReport:
        """Check the whole file (module docstring); return its report."""
        try:
            self.size = self.path.stat().st_size
            with self.path.open("rb") as f:
                return self._verify(f)
        except OSError as exc:
            raise BagError(
                f"cannot read bag {self.bag}: {one_line(exc.strerror or exc)}", bag=self.bag
            ) from exc
        except BagError:
            raise
        except Exception as exc:  # MemoryError, or a case this checker missed: still clean
            raise unexpected(self.bag, exc) from exc

    def _verify(self, f: BinaryIO) -> McapReport:
        if self.size < _MIN_FILE_BYTES:
            self.fail(0, f"{self.size} bytes is too short for an MCAP file")
        if f.read(8) != MCAP_MAGIC:
            self.fail(0, "not an MCAP file (magic bytes missing)")
        summary_start, offset_start, summary_crc, footer_head = self._footer(f)
        footer_pos = self.footer_pos = self.size - _FOOTER_BYTES
        self.summary_start = summary_start
        data_end, data_crc, profile, library = self._data_section(f, footer_pos)
        if summary_start == 0 and data_end != footer_pos:
            self.fail(data_end, "bytes between the Data End record and the footer, no summary")
        if summary_start not in (0, data_end):
            self.fail(footer_pos, f"footer summary_start {summary_start} != {data_end}")
        if summary_start:
            _SummaryCheck(self, f, summary_start, offset_start, footer_pos).run()
        if summary_crc:
            computed = crc_range(f, summary_start or footer_pos, footer_pos)
            computed = zlib.crc32(footer_head, computed)
            if computed != summary_crc:
                self.fail(footer_pos, f"summary CRC mismatch ({summary_crc:#010x})")
        per_topic: Counter[str] = Counter()
        for block in self.blocks:
            for cid, n in block.channel_counts.items():
                per_topic[self.channels[cid].topic] += n
        timed = [b for b in self.blocks if b.channel_counts]
        return McapReport(
            path=self.path,
            size_bytes=self.size,
            profile=profile,
            library=library,
            chunks=sum(b.chunk is not None for b in self.blocks),
            chunks_with_crc=sum(_chunk_crc_set(b) for b in self.blocks),
            unchunked_messages=sum(b.chunk is None for b in self.blocks),
            data_crc=data_crc,
            summary_crc=bool(summary_crc),
            has_summary=bool(summary_start),
            messages_per_topic=dict(per_topic),
            start_ns=min((b.start_ns for b in timed), default=None),
            end_ns=max((b.end_ns for b in timed), default=None),
        )

    # ------------------------------------------------------------ reading
    def read_block(self, f: BinaryIO, block: Block) -> list[RawMessage]:
        """The messages of ``block`` in log-time order, if its bytes are the verified ones."""
        f.seek(block.pos)
        record = f.read(block.length)
        if len(record) != block.length or zlib.crc32(record) != block.record_crc:
            self.fail(block.pos, "the record changed after the bag was verified")
        op, body = record[0], record[9:]
        if op == 0x05:
            f_ = self._fields(body, block.pos, op)
            return [self._message(f_, block.pos, None, verify=False)]
        _, _, messages = self._chunk_records(body, block.pos, verify=False)
        return sorted((m for _, m in messages), key=lambda m: m.log_time)


def unexpected(bag: Path, exc: BaseException) -> BagError:
    """The :class:`BagError` for an exception the checks did not foresee (say so)."""
    return BagError(
        f"cannot read bag {bag}: unexpected {type(exc).__name__} while checking it "
        f"({one_line(exc, 120)}); please report",
        bag=bag,
    )


def _channel_pairs(f: Fields, name: str) -> list[tuple[int, int]]:
    """A ``uint32``-byte-length-prefixed array of (uint16 channel, uint64) pairs."""
    raw = f.take(f.uint(4, name), name)
    if len(raw) % 10:
        f.fail_here(f"{name}: {len(raw)} bytes is not a whole number of 10-byte entries")
    return list(struct.iter_unpack("<HQ", raw))


def _chunk_crc_set(block: Block) -> bool:
    return block.chunk is not None and block.crc_set


def crc_range(f: BinaryIO, start: int, end: int, crc: int = 0) -> int:
    """CRC-32 of the bytes ``start..end`` of ``f``, continuing ``crc``."""
    f.seek(start)
    left = end - start
    while left > 0:
        piece = f.read(min(left, 1 << 22))
        if not piece:
            break
        crc = zlib.crc32(piece, crc)
        left -= len(piece)
    return crc


class _SummaryCheck:
    """The summary section against the data section (one :class:`McapFile`)."""

    def __init__(self, mcap: McapFile, f: BinaryIO, start: int, offset_start: int, end: int):
        self.m, self.f, self.start, self.end = mcap, f, start, end
        self.offset_start = offset_start
        if offset_start and not start <= offset_start <= end:
            mcap.fail(end, f"footer summary_offset_start {offset_start} outside the summary")
        self.groups: dict[int, list[int]] = {}
        self.indexed: set[int] = set()
        self.stats: bytes | None = None

    def run(self) -> None:
        """Walk the summary; refuse anything that disagrees with the data section."""
        pos, m = self.start, self.m
        while pos < self.end:
            op, _, body = m._read_record(self.f, pos, self.end)
            in_offsets = bool(self.offset_start) and pos >= self.offset_start
            if (op == 0x0E) != in_offsets or (op != 0x0E and op not in _SUMMARY_OPS):
                self.m.fail(pos, f"{_OP_NAMES.get(op, hex(op))} record misplaced in the summary")
            self.groups.setdefault(op, []).append(pos)
            self._record(op, pos, m._fields(body, pos, op))
            pos += 9 + len(body)
        chunks = {b.pos for b in m.blocks if b.chunk is not None}
        if 0x08 in self.groups and self.indexed != chunks:
            m.fail(self.start, f"the chunk index lists {len(self.indexed)} of {len(chunks)} chunks")
        if self.stats is not None:
            self._statistics(self.stats)

    def _record(self, op: int, pos: int, f: Fields) -> None:
        m = self.m
        if op == 0x03:
            sid, value = m._schema(f, pos)
            if m.schemas.get(sid) != value:
                m.fail(pos, f"summary schema {sid} differs from the data section's")
        elif op == 0x04:
            channel = m._channel(f, pos)
            if m.channels.get(channel.id) != channel:
                m.fail(pos, f"summary channel {channel.id} differs from the data section's")
        elif op == 0x08:
            self._chunk_index(f, pos)
        elif op == 0x0A:
            self._offset_entry(f, pos, m._attachments, "attachment", attachment=True)
        elif op == 0x0B:
            self.stats = bytes(f.rest())
        elif op == 0x0D:
            self._offset_entry(f, pos, m._metadata, "metadata")
        else:
            self._summary_offset(f, pos)

    def _chunk_index(self, f: Fields, pos: int) -> None:
        m = self.m
        start, end, offset, length = (f.uint(8, n) for n in ("start", "end", "offset", "length"))
        offsets = dict(_channel_pairs(f, "message_index_offsets"))
        index_length = f.uint(8, "message_index_length")
        compression, csize, usize = f.text("compression"), f.uint(8, "csize"), f.uint(8, "usize")
        f.end()
        block = next((b for b in m.blocks if b.pos == offset and b.chunk is not None), None)
        if block is None or offset in self.indexed:
            m.fail(pos, f"chunk index names offset {offset}: no chunk there, or named twice")
        c_start, c_end, c_usize, c_comp, c_csize = block.chunk
        expected = (c_start, c_end, block.length, block.index_offsets, c_comp, c_csize, c_usize)
        got = (start, end, length, offsets, compression, csize, usize)
        if got != expected or index_length != block.index_end - offset - block.length:
            m.fail(pos, f"chunk index of the chunk at byte {offset} disagrees with the chunk")
        self.indexed.add(offset)

    def _offset_entry(
        self, f: Fields, pos: int, known: dict, what: str, attachment: bool = False
    ) -> None:
        offset, length = f.uint(8, "offset"), f.uint(8, "length")
        if attachment:
            f.uint(8, "log_time")
            f.uint(8, "create_time")
            size = f.uint(8, "data_size")
        name = f.text("name")
        if attachment:
            f.text("media_type")
        f.end()
        entry = known.get(offset)
        ok = entry is not None and entry[0] == length and entry[-1] == name
        if not ok or (attachment and entry[1] != size):
            self.m.fail(pos, f"{what} index entry {name!r} disagrees with the data section")

    def _summary_offset(self, f: Fields, pos: int) -> None:
        op = f.uint(1, "group_opcode")
        start, length = f.uint(8, "group_start"), f.uint(8, "group_length")
        f.end()
        group = self.groups.get(op, [])
        if not group or group[0] != start or not start + length <= (self.offset_start or self.end):
            self.m.fail(pos, f"summary offset for opcode 0x{op:02x} points to the wrong bytes")

    def _statistics(self, raw: bytes) -> None:
        m = self.m
        pos = self.groups[0x0B][0]
        f = m._fields(raw, pos, 0x0B)
        values = [f.uint(n, "count") for n in (8, 2, 4, 4, 4, 4, 8, 8)]
        counts = dict(_channel_pairs(f, "channel_message_counts"))
        f.end()
        per_channel: Counter[int] = Counter()
        for b in m.blocks:
            per_channel.update(b.channel_counts)
        timed = [b for b in m.blocks if b.channel_counts]
        expected = [
            sum(per_channel.values()),
            len(m.schemas),
            len(m.channels),
            len(m._attachments),
            len(m._metadata),
            sum(b.chunk is not None for b in m.blocks),
        ]
        if values[:6] != expected or any(per_channel[c] != n for c, n in counts.items()):
            m.fail(pos, f"statistics {values[:6]} disagree with the data section {expected}")
        if timed and values[6:] != [min(b.start_ns for b in timed), max(b.end_ns for b in timed)]:
            m.fail(pos, f"statistics time range {values[6:]} disagrees with the messages")
