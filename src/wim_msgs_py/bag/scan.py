"""Linear scan of one ``.mcap`` file that survives truncation and corruption.

Reads record by record from the start and stops at the first record that is cut
short or does not decode (bad length, CRC mismatch, undecompressable chunk),
keeping everything before it: the schemas, channels and messages of complete
chunks, metadata records, and what a summary section needs (chunk indexes with
their message-index offsets). ``good_end`` is the offset just past the last
complete record, where a repaired file can be cut and closed.
"""

from __future__ import annotations

import io
import mmap
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk

from wim_msgs_py.bag.metadata import FileInfo, TopicInfo, normalize_qos_list

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = 9  # opcode u8 + length u64


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f"opcode 0x{opcode:02x}"


@dataclass
class ScanResult:
    """What a linear scan found in one file (see module doc)."""

    path: str
    size: int
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: list[tuple[int, int, Metadata]] = field(default_factory=list)  # offset, len, rec
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    channel_message_counts: dict[int, int] = field(default_factory=dict)
    chunk_count: int = 0
    good_end: int = 0
    footer_found: bool = False
    problem: str | None = None

    @property
    def message_count(self) -> int:
        return sum(self.channel_message_counts.values())

    @property
    def complete(self) -> bool:
        return self.footer_found and self.problem is None

    @property
    def time_range_ns(self) -> tuple[int, int]:
        """(first, last) log time of the readable messages (0, 0 when there are none)."""
        if not self.chunk_indexes and not self.messages:
            return 0, 0
        starts = [c.message_start_time for c in self.chunk_indexes]
        starts += [m.log_time for m in self.messages]
        ends = [c.message_end_time for c in self.chunk_indexes]
        ends += [m.log_time for m in self.messages]
        return min(starts), max(ends)

    def file_info(self, rel_path: str) -> FileInfo:
        start, end = self.time_range_ns
        return FileInfo(rel_path, start, end - start, self.message_count)


def _take_message(result: ScanResult, record: Message, keep: bool) -> None:
    cid = record.channel_id
    result.channel_message_counts[cid] = result.channel_message_counts.get(cid, 0) + 1
    if keep:
        result.messages.append(record)


def _take_inline(result: ScanResult, record: object, keep: bool) -> None:
    if isinstance(record, Schema):
        result.schemas.setdefault(record.id, record)
    elif isinstance(record, Channel):
        result.channels.setdefault(record.id, record)
    elif isinstance(record, Message):
        _take_message(result, record, keep)


def scan_mcap(path: str | Path, *, keep_messages: bool = True) -> ScanResult:
    """Scan ``path`` from its start; never raises on damage (see ``ScanResult.problem``)."""
    path = Path(path)
    with path.open("rb") as f:
        size = os.fstat(f.fileno()).st_size
        # mmap keeps big bags out of memory; an empty file cannot be mapped.
        data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
    try:
        return _scan(data, ScanResult(path=str(path), size=size), keep_messages)
    finally:
        if isinstance(data, mmap.mmap):
            data.close()


def _scan(data: bytes | mmap.mmap, result: ScanResult, keep_messages: bool) -> ScanResult:
    """Take record after record until the footer, the end of the data or damage."""
    if data[: len(MAGIC)] != MAGIC:
        result.problem = "not an MCAP file (bad magic at offset 0)"
        return result
    pos = len(MAGIC)
    result.good_end = pos
    pending_index: ChunkIndex | None = None  # the last chunk's, while its indexes follow
    in_summary = False
    while True:
        head = _record_at(data, pos)
        if isinstance(head, str):
            result.problem = head
            break
        opcode, length, body = head
        try:
            pending_index = _take_record(result, opcode, body, pos, pending_index,
                                         keep_messages)
        except Exception as exc:  # any decoding failure means the record is damaged
            result.problem = f"corrupt {_opname(opcode)} record at offset {pos}: {exc}"
            break
        in_summary |= opcode == Opcode.DATA_END  # only the summary follows
        pos += _RECORD_HEAD + length
        if result.footer_found:
            if data[pos : pos + len(MAGIC)] != MAGIC:
                result.problem = f"no closing magic after the footer at offset {pos}"
            break
        if not in_summary:
            result.good_end = pos
    return result


def _record_at(data: bytes | mmap.mmap, pos: int) -> tuple[int, int, bytes] | str:
    """(opcode, body length, body) of the record at ``pos``, or why it is cut short."""
    if pos == len(data):
        return f"truncated after {pos} bytes: no footer"
    if pos + _RECORD_HEAD > len(data):
        return f"truncated at offset {pos}: record header cut short"
    opcode, length = struct.unpack_from("<BQ", data, pos)
    body_start = pos + _RECORD_HEAD
    if body_start + length > len(data):
        return (f"truncated at offset {pos}: {_opname(opcode)} record of {length} bytes "
                f"has only {len(data) - body_start} left")
    return opcode, length, data[body_start : body_start + length]


def _take_record(result: ScanResult, opcode: int, body: bytes, pos: int,
                 pending_index: ChunkIndex | None, keep_messages: bool) -> ChunkIndex | None:
    """Put one record into ``result``; returns the chunk index that message indexes
    after this record belong to (a chunk's own, kept while its indexes follow)."""
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.CHUNK:
        return _take_chunk(result, Chunk.read(stream), pos, len(body), keep_messages)
    if opcode == Opcode.MESSAGE_INDEX:
        if pending_index is not None:
            index = MessageIndex.read(stream)
            pending_index.message_index_offsets[index.channel_id] = pos
            pending_index.message_index_length += _RECORD_HEAD + len(body)
        return pending_index
    if opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
        _take_inline(result, (Schema if opcode == Opcode.SCHEMA else Channel).read(stream), False)
    elif opcode == Opcode.MESSAGE:
        _take_message(result, Message.read(stream, len(body)), keep_messages)
    elif opcode == Opcode.METADATA:
        result.metadata.append((pos, _RECORD_HEAD + len(body), Metadata.read(stream)))
    elif opcode == Opcode.HEADER:
        result.header = Header.read(stream)
    elif opcode == Opcode.FOOTER:
        Footer.read(stream)
        result.footer_found = True
    return None


def _take_chunk(result: ScanResult, chunk: Chunk, pos: int, length: int,
                keep_messages: bool) -> ChunkIndex:
    """The records of a chunk (CRC checked) and the chunk index a summary needs."""
    inner = breakup_chunk(chunk, validate_crc=True)
    index = ChunkIndex(
        message_start_time=chunk.message_start_time,
        message_end_time=chunk.message_end_time,
        chunk_start_offset=pos,
        chunk_length=_RECORD_HEAD + length,
        message_index_offsets={},
        message_index_length=0,
        compression=chunk.compression,
        compressed_size=len(chunk.data),
        uncompressed_size=chunk.uncompressed_size,
    )
    result.chunk_indexes.append(index)
    result.chunk_count += 1
    for record in inner:
        _take_inline(result, record, keep_messages)
    return index


def topics_of(scans: list[ScanResult]) -> list[TopicInfo]:
    """Topics of the channels of ``scans`` (first definition wins), counts summed."""
    topics: dict[str, TopicInfo] = {}
    counts: dict[str, int] = {}
    for scan in scans:
        for cid, channel in scan.channels.items():
            schema = scan.schemas.get(channel.schema_id)
            counts[channel.topic] = counts.get(channel.topic, 0) + scan.channel_message_counts.get(
                cid, 0
            )
            if channel.topic in topics:
                continue
            qos = channel.metadata.get("offered_qos_profiles", "")
            topics[channel.topic] = TopicInfo(
                name=channel.topic,
                type=schema.name if schema else "",
                offered_qos_profiles=tuple(normalize_qos_list(qos, f"{scan.path}:{channel.topic}")),
                type_description_hash=channel.metadata.get("topic_type_hash", ""),
                serialization_format=channel.message_encoding,
            )
    return [
        TopicInfo(t.name, t.type, t.offered_qos_profiles, t.type_description_hash,
                  t.serialization_format, counts[t.name])
        for t in topics.values()
    ]


def mcap_files(bag_dir: Path) -> list[Path]:
    """The ``.mcap`` files of a bag directory in split order (``NAME_0``, ``NAME_1``, ...)."""

    def key(p: Path) -> tuple[int, str]:
        tail = p.stem.rsplit("_", 1)[-1]
        return (int(tail) if tail.isdigit() else -1, p.name)

    return sorted(bag_dir.glob("*.mcap"), key=key)
