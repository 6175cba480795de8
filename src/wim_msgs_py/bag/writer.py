"""Writer of rosbag2 bag directories in MCAP, laid out as ``ros2 bag record -s mcap`` (Jazzy).

A bag is a directory ``NAME/`` with ``NAME_0.mcap``, ``NAME_1.mcap``, ... and a
``metadata.yaml``. Each file has header profile ``ros2``, one ``ros2msg`` schema
per type, one ``cdr`` channel per topic with metadata ``offered_qos_profiles``
and ``topic_type_hash``, chunks compressed with zstd or lz4, a ``rosbag2``
metadata record holding the bag metadata so far, and a summary with statistics.

Crash safety: each chunk is written with one ``os.write`` sequence as soon as it
is full (or on ``flush()``) and ``fsync``-ed, so after SIGKILL or power loss
every complete chunk is on disk and ``repair_bag`` recovers it. A failed write
(disk full) cuts the file back to its last complete chunk, closes it with a
summary if there is room, and raises ``BagWriteError`` naming the file.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import mcap
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from wim_msgs_py.bag import typesys
from wim_msgs_py.bag.errors import BagCorruptError, BagFormatError, BagWriteError
from wim_msgs_py.bag.metadata import (
    BagInfo,
    FileInfo,
    TopicInfo,
    normalize_qos_list,
    qos_text,
    summarize,
)

PROFILE = "ros2"
LIBRARY = f"wim_msgs_py.bag (mcap-python {getattr(mcap, '__version__', '?')})"
COMPRESSIONS = {
    "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE,
}
DEFAULT_CHUNK_SIZE_B = 1024 * 1024


class _SyncFile:
    """Unbuffered file for the MCAP writer: counts bytes, writes fully or raises."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self.size = 0

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            self.size += n
            view = view[n:]
        return len(data)

    def tell(self) -> int:
        return self.size

    def flush(self) -> None:
        """Nothing is buffered here; fsync is done by the owner when it wants it."""

    def fsync(self) -> None:
        os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)


@dataclass
class _OpenFile:
    """The file being written and what has gone into it."""

    rel_path: str
    sink: _SyncFile
    mcap: McapWriter
    channel_ids: dict[str, int] = field(default_factory=dict)
    schema_ids: dict[str, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    messages_in_chunks: int = 0  # messages in chunks already on disk
    messages: int = 0
    good_size: int = 0  # file size after the last complete chunk

    def info(self) -> FileInfo:
        start = self.start_ns or 0
        return FileInfo(self.rel_path, start, (self.end_ns or start) - start, self.messages)


class BagWriter:
    """Write a rosbag2 MCAP bag directory.

    Parameters
    ----------
    path : the bag directory to create (must not exist or be empty); its name
        names the files ``<name>_<i>.mcap``.
    compression : ``zstd``, ``lz4`` or ``none`` (chunk compression).
    chunk_size_b : uncompressed size (bytes) at which a chunk is closed and written.
    split_size_b : start a new file once one reaches this size (bytes); None: never.
    split_duration_s : start a new file when a message's log time is this far
        (s) from the file's first one; None: never.
    fsync : fsync each chunk once written (power-loss safety).
    reserve_b : disk space (bytes) held in ``<path>/.reserve`` while recording and
        freed to close the files when the disk is full.
    custom_data : ``custom_data`` of ``metadata.yaml`` (str -> str).

    Use ``add_topic`` then ``write``; ``close`` (or the context manager) finalises
    the files and writes ``metadata.yaml``.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        compression: str = "zstd",
        chunk_size_b: int = DEFAULT_CHUNK_SIZE_B,
        split_size_b: int | None = None,
        split_duration_s: float | None = None,
        fsync: bool = True,
        custom_data: Mapping[str, str] | None = None,
        reserve_b: int = 256 * 1024,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise BagFormatError("compression", f"must be one of {sorted(COMPRESSIONS)}")
        if chunk_size_b <= 0:
            raise BagFormatError("chunk_size_b", f"must be > 0, got {chunk_size_b}")
        if split_size_b is not None and split_size_b < 1024:
            raise BagFormatError("split_size_b", f"must be >= 1024 bytes, got {split_size_b}")
        if split_duration_s is not None and not split_duration_s > 0:
            raise BagFormatError("split_duration_s", f"must be > 0, got {split_duration_s}")
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagFormatError(str(self.path), "exists and is not an empty directory")
        self.path.mkdir(parents=True, exist_ok=True)
        self.name = self.path.name
        self._compression = COMPRESSIONS[compression]
        self._chunk_size_b = chunk_size_b
        self._split_size_b = split_size_b
        self._split_ns = None if split_duration_s is None else round(split_duration_s * 1e9)
        self._fsync = fsync
        self._custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._topics: dict[str, TopicInfo] = {}
        self._schema_text: dict[str, str] = {}
        self._done: list[FileInfo] = []
        self._totals: dict[str, int] = {}
        self._file: _OpenFile | None = None
        self._closed = False
        self._failed: BagWriteError | None = None
        self._reserve = self.path / ".reserve"
        try:
            _hold_space(self._reserve, reserve_b)
        except OSError as exc:
            self._reserve.unlink(missing_ok=True)
            raise BagWriteError(str(self._reserve), f"cannot reserve space: {exc}",
                                kept_messages=0, kept_bytes=0) from exc

    # ------------------------------------------------------------ public
    @property
    def topics(self) -> dict[str, TopicInfo]:
        return {
            n: replace(t, message_count=self._totals.get(n, 0)) for n, t in self._topics.items()
        }

    @property
    def message_count(self) -> int:
        return sum(self._totals.values())

    def add_topic(
        self,
        name: str,
        msg_type: str,
        offered_qos_profiles: Sequence[Mapping[str, Any]] | str = (),
        *,
        type_description_hash: str | None = None,
        schema_text: str | None = None,
    ) -> None:
        """Declare a topic; the schema text and hash default to those installed for the type."""
        self._check_open()
        if not name.startswith("/"):
            raise BagFormatError(f"topic {name!r}", "must be an absolute name starting with '/'")
        if name in self._topics:
            raise BagFormatError(f"topic {name}", "was already added")
        msg_type = typesys.full_type_name(msg_type)
        qos = tuple(normalize_qos_list(offered_qos_profiles, f"topic {name}.offered_qos_profiles"))
        if msg_type not in self._schema_text:
            self._schema_text[msg_type] = (
                schema_text if schema_text is not None else typesys.message_definition(msg_type)
            )
        if type_description_hash is None:
            type_description_hash = typesys.type_hash(msg_type)
        topic = TopicInfo(name, msg_type, qos, type_description_hash)
        self._topics[name] = topic
        if self._file is not None:
            self._register(self._file, topic)

    def write(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one serialized (CDR) message; times in ns."""
        self._check_open()
        if topic not in self._topics:
            raise BagFormatError(f"topic {topic}", "was not added (add_topic first)")
        if log_time_ns < 0:
            raise BagFormatError(f"topic {topic}.log_time_ns", f"must be >= 0, got {log_time_ns}")
        f = self._file
        if (
            f is not None
            and self._split_ns is not None
            and f.start_ns is not None
            and log_time_ns - f.start_ns >= self._split_ns
        ):
            self._split()
        f = self._file if self._file is not None else self._open_next()
        before = f.sink.size
        try:
            f.mcap.add_message(
                f.channel_ids[topic], log_time_ns, data,
                log_time_ns if publish_time_ns is None else publish_time_ns, sequence,
            )
        except OSError as exc:
            self._fail(exc)
        f.messages += 1
        self._totals[topic] = self._totals.get(topic, 0) + 1
        f.start_ns = log_time_ns if f.start_ns is None else min(f.start_ns, log_time_ns)
        f.end_ns = log_time_ns if f.end_ns is None else max(f.end_ns, log_time_ns)
        if f.sink.size != before:  # a chunk was closed and written
            self._chunk_written(f, f.messages)
            if self._split_size_b is not None and f.sink.size >= self._split_size_b:
                self._split()

    def flush(self) -> None:
        """Close the chunk in progress and put it on disk (a crash loses nothing written)."""
        self._check_open()
        f = self._file
        if f is None or f.messages == f.messages_in_chunks:
            return
        try:
            f.mcap.flush()
        except OSError as exc:
            self._fail(exc)
        self._chunk_written(f, f.messages)

    def close(self) -> BagInfo:
        """Finalise the open file and write ``metadata.yaml``; returns what it says."""
        if self._closed:
            return self.info()
        self._closed = True
        self._reserve.unlink(missing_ok=True)
        if self._file is None and not self._done:
            self._open_next()  # an empty bag still gets one valid file
        if self._file is not None:
            try:
                self._finish_file()
            except OSError as exc:
                self._fail(exc)
        info = self.info()
        _write_atomic(self.path / "metadata.yaml", info.to_yaml())
        return info

    def info(self) -> BagInfo:
        """The bag metadata as it stands (files closed so far plus the open one)."""
        files = list(self._done) + ([self._file.info()] if self._file else [])
        return summarize(list(self.topics.values()), files, custom_data=self._custom_data)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        if not self._closed:
            self.close()

    # ------------------------------------------------------------ internals
    def _check_open(self) -> None:
        if self._failed is not None:
            raise self._failed
        if self._closed:
            raise BagFormatError(str(self.path), "the writer is closed")

    def _open_next(self) -> _OpenFile:
        rel = f"{self.name}_{len(self._done)}.mcap"
        sink = _SyncFile(self.path / rel)
        writer = McapWriter(
            sink, chunk_size=self._chunk_size_b, compression=self._compression,
            enable_crcs=True,
        )
        f = _OpenFile(rel, sink, writer)
        self._file = f
        try:
            writer.start(profile=PROFILE, library=LIBRARY)
            for topic in self._topics.values():
                self._register(f, topic)
        except OSError as exc:
            self._fail(exc)
        f.good_size = sink.size
        if self._fsync:  # the new directory entry must survive a power cut too
            _fsync_dir(self.path)
        return f

    def _register(self, f: _OpenFile, topic: TopicInfo) -> None:
        if topic.type not in f.schema_ids:
            f.schema_ids[topic.type] = f.mcap.register_schema(
                topic.type, "ros2msg", self._schema_text[topic.type].encode()
            )
        f.channel_ids[topic.name] = f.mcap.register_channel(
            topic.name, "cdr", f.schema_ids[topic.type],
            {
                "offered_qos_profiles": qos_text(topic.offered_qos_profiles),
                "topic_type_hash": topic.type_description_hash,
            },
        )

    def _chunk_written(self, f: _OpenFile, messages: int) -> None:
        if self._fsync:
            try:
                f.sink.fsync()
            except OSError as exc:
                self._fail(exc)
        f.good_size = f.sink.size
        f.messages_in_chunks = messages

    def _split(self) -> None:
        try:
            self._finish_file()
        except OSError as exc:
            self._fail(exc)
        self._open_next()

    def _finish_file(self) -> None:
        f = self._file
        assert f is not None
        # The metadata record holds the bag metadata up to and including this file.
        f.mcap.flush()
        self._chunk_written(f, f.messages)
        f.mcap.add_metadata("rosbag2", {"serialized_metadata": self.info().to_yaml()})
        f.mcap.finish()
        if self._fsync:
            f.sink.fsync()
        f.sink.close()
        self._done.append(f.info())
        self._file = None

    def _fail(self, exc: OSError) -> None:
        """Keep the complete chunks of the open file, close it as far as possible, raise."""
        from wim_msgs_py.bag.repair import close_in_place

        f = self._file
        assert f is not None
        reason = "disk full (ENOSPC)" if exc.errno == errno.ENOSPC else f"write failed: {exc}"
        kept_messages = sum(d.message_count for d in self._done) + f.messages_in_chunks
        path = self.path / f.rel_path
        with contextlib.suppress(OSError):
            os.ftruncate(f.sink.fd, f.good_size)
        f.sink.close()
        self._file = None
        self._closed = True
        self._reserve.unlink(missing_ok=True)  # room for the summary and metadata.yaml
        try:
            scan = close_in_place(path)
            kept_messages = sum(d.message_count for d in self._done) + scan.message_count
            self._done.append(scan.file_info(f.rel_path))
            _write_atomic(self.path / "metadata.yaml", self.info().to_yaml())
        except (OSError, BagCorruptError):
            pass  # no room even for a summary: `wim-record repair` recovers the chunks
        self._failed = BagWriteError(
            str(path), reason, kept_messages=kept_messages, kept_bytes=f.good_size
        )
        raise self._failed from exc


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _hold_space(path: Path, size_b: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        if size_b > 0:
            os.posix_fallocate(fd, 0, size_b)
    finally:
        os.close(fd)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", encoding="utf-8") as out:
        out.write(text)
        out.flush()
        os.fsync(out.fileno())
    tmp.replace(path)
