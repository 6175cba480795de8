"""Reader of rosbag2 MCAP bags: a bag directory or a bare ``.mcap``, without rclpy.

Gives the topics (name, type, offered QoS, type hash, count) and the messages as
serialized CDR bytes with their log time, in log-time order across split files;
callers deserialize (e.g. ``rclpy.serialization.deserialize_message``).

A damaged file (truncated by a crash, corrupt chunk) raises ``BagCorruptError``
saying what is wrong and how much is readable; with ``lenient=True`` the reader
yields what is readable (complete chunks) and lists the damage in ``problems``.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema

from wim_msgs_py.bag.errors import BagCorruptError, BagFormatError
from wim_msgs_py.bag.metadata import BagInfo, FileInfo, parse_metadata, summarize
from wim_msgs_py.bag.scan import ScanResult, mcap_files, scan_mcap, topics_of


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: serialized CDR ``data``, times in ns since the epoch."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    sequence: int = 0


@dataclass
class _File:
    path: Path
    scan: ScanResult | None  # set when the file is damaged (its readable part)
    channels: dict[int, Channel]
    schemas: dict[int, Schema]
    counts: dict[int, int]
    start_ns: int
    end_ns: int


def _corrupt(path: Path, scan: ScanResult) -> BagCorruptError:
    return BagCorruptError(
        str(path), scan.problem or "damaged",
        readable_bytes=scan.good_end, readable_chunks=scan.chunk_count,
        readable_messages=scan.message_count,
    )


def _open_file(path: Path, lenient: bool) -> _File:
    try:
        with path.open("rb") as stream:
            summary = SeekingReader(stream, validate_crcs=True).get_summary()
        if summary is None or summary.statistics is None:
            raise ValueError("no summary")
        stats = summary.statistics
        return _File(
            path, None, dict(summary.channels), dict(summary.schemas),
            dict(stats.channel_message_counts), stats.message_start_time, stats.message_end_time,
        )
    except OSError:
        raise
    except Exception:  # no valid footer/summary: find out what is readable
        scan = scan_mcap(path)
        if scan.complete:  # valid but without summary: use the scan
            scan.problem = None
        elif not lenient:
            raise _corrupt(path, scan) from None
        start, end = scan.time_range_ns
        return _File(path, scan, scan.channels, scan.schemas, scan.channel_message_counts,
                     start, end)


class BagReader:
    """Open a bag directory (with or without ``metadata.yaml``) or a bare ``.mcap`` file.

    Attributes
    ----------
    path : what was opened.
    files : the ``.mcap`` files, in split order.
    topics : topic name -> ``TopicInfo`` (from the files' channels, counts from
        their statistics).
    metadata : what ``metadata.yaml`` says (None without one).
    problems : descriptions of the damage skipped in lenient mode (empty if none).
    """

    def __init__(self, path: str | Path, *, lenient: bool = False) -> None:
        self.path = Path(path)
        self.lenient = lenient
        self.metadata: BagInfo | None = None
        if self.path.is_dir():
            meta = self.path / "metadata.yaml"
            if meta.exists():
                self.metadata = parse_metadata(meta.read_text(encoding="utf-8"), str(meta))
                self.files = tuple(self.path / Path(f.path).name for f in self.metadata.files)
                missing = [str(f) for f in self.files if not f.exists()]
                if missing:
                    raise BagFormatError(str(meta), f"lists files that do not exist: {missing}")
            else:
                self.files = tuple(mcap_files(self.path))
            if not self.files:
                raise BagFormatError(str(self.path), "holds no .mcap file")
        elif self.path.is_file():
            self.files = (self.path,)
        else:
            raise BagFormatError(str(self.path), "does not exist")
        self._files = [_open_file(f, lenient) for f in self.files]
        self.problems = tuple(
            f"{f.path}: {f.scan.problem}" for f in self._files if f.scan and f.scan.problem
        )
        self.topics = {t.name: t for t in topics_of([self._as_scan(f) for f in self._files])}

    @staticmethod
    def _as_scan(f: _File) -> ScanResult:
        return ScanResult(
            path=str(f.path), size=0, schemas=f.schemas, channels=f.channels,
            channel_message_counts=f.counts,
        )

    @property
    def message_count(self) -> int:
        return sum(sum(f.counts.values()) for f in self._files)

    @property
    def start_time_ns(self) -> int:
        return min((f.start_ns for f in self._files if f.counts), default=0)

    @property
    def end_time_ns(self) -> int:
        return max((f.end_ns for f in self._files if f.counts), default=0)

    def info(self) -> BagInfo:
        """Bag metadata computed from the files (what ``metadata.yaml`` should say)."""
        files = [
            FileInfo(f.path.name, f.start_ns, f.end_ns - f.start_ns, sum(f.counts.values()))
            for f in self._files
        ]
        custom = self.metadata.custom_data if self.metadata else {}
        return summarize(list(self.topics.values()), files, custom_data=custom)

    def messages(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[BagMessage]:
        """Messages in log-time order, optionally only ``topics`` and log times in
        [``start_ns``, ``end_ns``)."""
        wanted = None if topics is None else set(topics)
        streams = [self._file_messages(f, wanted, start_ns, end_ns) for f in self._files]
        yield from heapq.merge(*streams, key=lambda m: m.log_time_ns)

    def _file_messages(
        self, f: _File, wanted: set[str] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[BagMessage]:
        def keep(record: Message) -> bool:
            return (start_ns is None or record.log_time >= start_ns) and (
                end_ns is None or record.log_time < end_ns
            )

        if f.scan is not None:
            records = sorted(
                (m for m in f.scan.messages if keep(m)), key=lambda m: m.log_time
            )
            for m in records:
                topic = f.channels[m.channel_id].topic
                if wanted is None or topic in wanted:
                    yield BagMessage(topic, m.log_time, m.publish_time, bytes(m.data), m.sequence)
            return
        with f.path.open("rb") as stream:
            reader = SeekingReader(stream, validate_crcs=True)
            it = reader.iter_messages(
                topics=None if wanted is None else sorted(wanted),
                starting_at=start_ns, ending_before=end_ns, log_time_order=True,
            )
            count = 0
            try:
                for _schema, channel, m in it:
                    count += 1
                    yield BagMessage(
                        channel.topic, m.log_time, m.publish_time, bytes(m.data), m.sequence
                    )
            except (GeneratorExit, BagCorruptError):
                raise
            except Exception as exc:  # a chunk that does not decode
                scan = scan_mcap(f.path, keep_messages=self.lenient)
                if not self.lenient:
                    raise _corrupt(f.path, scan) from exc
                # Lenient: skip what was yielded already, then the rest of what is readable.
                f.scan = scan
                rest = list(self._file_messages(f, wanted, start_ns, end_ns))[count:]
                self.problems += (f"{f.path}: {scan.problem or exc}",)
                yield from rest


def open_bag(path: str | Path, *, lenient: bool = False) -> BagReader:
    """Open a bag directory or ``.mcap`` file (see ``BagReader``)."""
    return BagReader(path, lenient=lenient)
