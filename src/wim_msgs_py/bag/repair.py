"""Recover a bag after a crash, power loss or a full disk.

``close_in_place`` cuts an unfinished ``.mcap`` after its last complete record
and appends a summary (schemas, channels, statistics, chunk and metadata
indexes) and a footer, so any MCAP reader opens it. ``repair_bag`` does that on
a copy of every damaged file of a bag (the original is kept as
``<file>.broken``) and rebuilds ``metadata.yaml`` from the files themselves.
"""

from __future__ import annotations

import os
import shutil
import zlib
from dataclasses import dataclass
from pathlib import Path

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import DataEnd, Footer, MetadataIndex, Statistics, SummaryOffset

from wim_msgs_py.bag.errors import BagCorruptError, BagFormatError
from wim_msgs_py.bag.metadata import BagInfo, parse_metadata, summarize
from wim_msgs_py.bag.scan import MAGIC, ScanResult, mcap_files, scan_mcap, topics_of

BROKEN_SUFFIX = ".broken"


def _summary_bytes(scan: ScanResult, summary_start: int) -> bytes:
    """Summary section + footer + magic for the data section described by ``scan``."""
    builder = RecordBuilder()
    offsets = []

    def group(opcode: int, records: list) -> None:
        start = builder.count
        for record in records:
            record.write(builder)
        if records:
            offsets.append(SummaryOffset(opcode, summary_start + start, builder.count - start))

    start_ns, end_ns = scan.time_range_ns
    group(Opcode.SCHEMA, list(scan.schemas.values()))
    group(Opcode.CHANNEL, list(scan.channels.values()))
    group(
        Opcode.STATISTICS,
        [
            Statistics(
                attachment_count=0,
                channel_count=len(scan.channels),
                channel_message_counts=dict(scan.channel_message_counts),
                chunk_count=scan.chunk_count,
                message_count=scan.message_count,
                message_end_time=end_ns,
                message_start_time=start_ns,
                metadata_count=len(scan.metadata),
                schema_count=len(scan.schemas),
            )
        ],
    )
    group(Opcode.CHUNK_INDEX, scan.chunk_indexes)
    group(
        Opcode.METADATA_INDEX,
        [MetadataIndex(offset, length, rec.name) for offset, length, rec in scan.metadata],
    )
    summary_offset_start = summary_start + builder.count
    for offset in offsets:
        offset.write(builder)
    summary = builder.end()
    crc = zlib.crc32(summary)
    footer = RecordBuilder()
    Footer(summary_start, summary_offset_start, 0).write(footer)
    footer_bytes = footer.end()
    # The footer CRC covers the summary and the footer up to (not including) the CRC field.
    crc = zlib.crc32(footer_bytes[:-4], crc)
    return summary + footer_bytes[:-4] + crc.to_bytes(4, "little") + MAGIC


def close_in_place(path: str | Path) -> ScanResult:
    """Give an unfinished ``.mcap`` a summary and footer after its last complete record.

    Returns the scan of the readable part; a complete file is left untouched.
    Raises ``BagCorruptError`` when not even the header is readable.
    """
    path = Path(path)
    scan = scan_mcap(path, keep_messages=False)
    if scan.complete:
        return scan
    if scan.header is None:
        raise BagCorruptError(
            str(path), scan.problem or "no MCAP header",
            readable_bytes=0, readable_chunks=0, readable_messages=0,
        )
    data_end = RecordBuilder()
    DataEnd(0).write(data_end)
    tail = data_end.end()
    tail += _summary_bytes(scan, scan.good_end + len(tail))
    fd = os.open(path, os.O_WRONLY)
    try:
        os.ftruncate(fd, scan.good_end)
        os.lseek(fd, scan.good_end, os.SEEK_SET)
        view = memoryview(tail)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    except OSError:
        os.ftruncate(fd, scan.good_end)  # no half summary: leave a clean cut for repair
        raise
    finally:
        os.close(fd)
    return scan


@dataclass(frozen=True)
class FileRepair:
    """What repair did to one file: ``problem`` is None when the file was intact."""

    path: str
    problem: str | None
    kept_original: str | None
    messages: int
    chunks: int


def repair_file(path: str | Path) -> tuple[FileRepair, ScanResult]:
    """Repair one file: a damaged one is copied aside to ``<name>.broken`` and closed."""
    path = Path(path)
    scan = scan_mcap(path, keep_messages=False)
    if scan.complete:
        return FileRepair(str(path), None, None, scan.message_count, scan.chunk_count), scan
    broken = path.with_name(path.name + BROKEN_SUFFIX)
    if broken.exists():
        raise BagFormatError(str(broken), "exists already: move it away before repairing again")
    shutil.copy2(path, broken)
    scan = close_in_place(path)
    return (
        FileRepair(str(path), scan.problem, str(broken), scan.message_count, scan.chunk_count),
        scan,
    )


def repair_bag(path: str | Path) -> tuple[BagInfo | None, list[FileRepair]]:
    """Repair every file of a bag directory (or one ``.mcap``) and rebuild ``metadata.yaml``.

    Returns the new metadata (None for a bare file) and one ``FileRepair`` per file.
    """
    path = Path(path)
    if path.is_file():
        report, _ = repair_file(path)
        return None, [report]
    if not path.is_dir():
        raise BagFormatError(str(path), "is neither a bag directory nor an .mcap file")
    files = mcap_files(path)
    if not files:
        raise BagFormatError(str(path), "holds no .mcap file")
    custom: dict[str, str] = {}
    meta_path = path / "metadata.yaml"
    if meta_path.exists():
        try:
            custom = parse_metadata(meta_path.read_text(encoding="utf-8")).custom_data
        except (BagFormatError, OSError, UnicodeDecodeError):
            custom = {}
    reports, scans = [], []
    for f in files:
        report, scan = repair_file(f)
        reports.append(report)
        scans.append(scan)
    info = summarize(
        topics_of(scans),
        [scan.file_info(f.name) for f, scan in zip(files, scans, strict=True)],
        custom_data=custom,
    )
    tmp = meta_path.with_name("metadata.yaml.tmp")
    tmp.write_text(info.to_yaml(), encoding="utf-8")
    tmp.replace(meta_path)
    return info, reports
