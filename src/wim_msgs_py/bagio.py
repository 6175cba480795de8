"""Typed records <-> rosbag2 MCAP bags, at the level of ROS messages (no node, no DDS).

``write_records_bag`` writes a site's records as the pipeline's topics
(``wim_msgs_py.topics``: names, types, offered QoS) through ``wim_msgs_py.bag``,
serialized with ``rclpy.serialization``; ``read_records_bag`` reads any bag
that follows ``docs/interfaces.md`` (ours, ``ros2 bag record``'s, or another
library's) back into records, validated by ``wim_msgs_py.convert``.

Log times are the records' own stamps: a block's is the stamp of its first
sample, a detection's, an RFID read's and a truth's their ``stamp_ns``, a
report's its ``end_ns``; the site (transient-local) and the declared filter
are logged at the first of these. (The live simulator node publishes a block
once its last sample is taken, so a bag recorded live logs blocks one block
later; readers use the stamps, never the log times.)

Topics are matched by their contract name under any namespace, e.g.
``/site_a/wim/load_cells/raw``. A message that does not decode or breaks the
contract is counted per topic and listed in ``problems``, never fatal; a
damaged file raises ``BagCorruptError`` unless read leniently (the default),
which uses every complete chunk and lists the damage.
"""

from __future__ import annotations

import heapq
import importlib
import itertools
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rclpy.serialization import deserialize_message, serialize_message
from rosidl_parser import definition as idl

from wim_msgs_py import convert, topics
from wim_msgs_py.bag import BagInfo, BagReader, BagWriter, qos_profile
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import (
    AxleDetection,
    FilterSpec,
    PassageReport,
    SampleBlock,
    SiteInfo,
    TrainTruth,
    VehicleRead,
)

BLOCK_CHOICES = ("auto", "raw", "conditioned")
# Reasons listed per topic in ``problems``; the rest are only counted.
MAX_REASONS_PER_TOPIC = 5
# Topics this layer reads and writes, in the order they are declared in a bag.
_RECORD_TOPICS = (
    topics.SITE, topics.CONDITIONING, topics.RAW_BLOCKS, topics.CONDITIONED_BLOCKS,
    topics.RAIL_STRAIN, topics.AXLE_COUNTER, topics.TRAIN_INFO, topics.TRUTH, topics.PASSAGES,
)


@dataclass(frozen=True, eq=False)
class BagRecords:
    """What a bag holds for one site, as records.

    Attributes
    ----------
    site : the site description (first valid ``wim/site`` message).
    blocks : sample blocks by stamp, channels in ``site.channels`` order.
    detections, vehicle_reads : axle-counter and RFID records, by stamp.
    truths : ground truth of each train (simulated bags), by stamp.
    reports : passage reports found in the bag, by ``start_ns``.
    filter_spec : the declared conditioning filter (``wim/conditioning``), or None.
    block_topic : the bag topic the blocks come from (raw or conditioned).
    namespace : the namespace of the site's topics (``""`` or e.g. ``/site_a``).
    rejected : bag topic -> messages that did not decode or broke the contract.
    problems : damage skipped and rejected messages, each naming topic and reason.
    strain_blocks : blocks of the impact channels (``wim/rail_strain/raw``, channels in
        ``site.impacts`` order) by stamp; empty when the site declares none.
    """

    site: SiteInfo
    blocks: tuple[SampleBlock, ...]
    detections: tuple[AxleDetection, ...]
    vehicle_reads: tuple[VehicleRead, ...]
    truths: tuple[TrainTruth, ...] = ()
    reports: tuple[PassageReport, ...] = ()
    filter_spec: FilterSpec | None = None
    block_topic: str = "/" + topics.RAW_BLOCKS.name
    namespace: str = ""
    rejected: dict[str, int] = field(default_factory=dict)
    problems: tuple[str, ...] = ()
    strain_blocks: tuple[SampleBlock, ...] = ()

    @property
    def conditioned(self) -> bool:
        """True when the blocks are the conditioned ones (filtered, tared, calibrated)."""
        return self.block_topic.endswith("/" + topics.CONDITIONED_BLOCKS.name)

    @property
    def truth(self) -> TrainTruth | None:
        """The ground truth when the bag holds exactly one train's, else None."""
        return self.truths[0] if len(self.truths) == 1 else None


def topic_name(t: topics.Topic, namespace: str = "") -> str:
    """The absolute name of contract topic ``t`` under ``namespace`` (``""``, ``site_a``...)."""
    if t.name.startswith("/"):
        return t.name
    ns = namespace.strip("/")
    return f"/{ns}/{t.name}" if ns else f"/{t.name}"


def is_bag(path: str | Path) -> bool:
    """True for a bare ``.mcap`` file or a directory holding ``.mcap`` files."""
    p = Path(path)
    if p.is_file():
        return p.suffix == ".mcap"
    return p.is_dir() and any(p.glob("*.mcap"))


def write_records_bag(
    path: str | Path,
    site: SiteInfo,
    blocks: Iterable[SampleBlock],
    detections: Iterable[AxleDetection],
    vehicle_reads: Iterable[VehicleRead],
    truth: TrainTruth | Sequence[TrainTruth] | None = None,
    reports: Iterable[PassageReport] = (),
    *,
    namespace: str = "",
    conditioned: FilterSpec | None = None,
    compression: str = "zstd",
    strain_blocks: Iterable[SampleBlock] = (),
) -> BagInfo:
    """Write one site's records as a rosbag2 MCAP bag directory.

    Parameters
    ----------
    path : bag directory to create (must not exist or be empty).
    site : published once, transient-local, on ``wim/site``.
    blocks : sample blocks in stamp order (consumed lazily), channels of ``site``.
    detections, vehicle_reads : axle detections and RFID reads (any order).
    truth : one train's ground truth, several, or None (no ``wim/truth`` topic).
    reports : passage reports (a ``wim/passages`` topic only if any).
    namespace : namespace of every relative topic, e.g. ``site_a``.
    conditioned : when given, ``blocks`` are conditioned ones filtered with this
        spec: they go to ``wim/load_cells/conditioned`` and the spec to
        ``wim/conditioning``; else the blocks go to ``wim/load_cells/raw``.
    compression : chunk compression, ``zstd``, ``lz4`` or ``none``.
    strain_blocks : blocks of the site's impact channels in stamp order (consumed
        lazily), to ``wim/rail_strain/raw``; a topic only when the site declares them.

    Returns
    -------
    The bag's metadata (what ``metadata.yaml`` says).

    Raises
    ------
    RecordError
        a block out of stamp order or whose channels are not the site's; any
        record the messages cannot carry (``convert``).
    """
    truths = () if truth is None else (truth,) if isinstance(truth, TrainTruth) else tuple(truth)
    block_topic = topics.RAW_BLOCKS if conditioned is None else topics.CONDITIONED_BLOCKS
    events: list[tuple[int, int, topics.Topic, Any]] = []
    for order, (t, records, stamp) in enumerate((
        (topics.AXLE_COUNTER, detections, lambda r: r.stamp_ns),
        (topics.TRAIN_INFO, vehicle_reads, lambda r: r.stamp_ns),
        (topics.TRUTH, truths, lambda r: r.stamp_ns),
        (topics.PASSAGES, reports, lambda r: r.end_ns),
    )):
        events += [(stamp(r), order + 1, t, r) for r in records]
    events.sort(key=lambda e: (e[0], e[1]))
    strain = () if site.impacts is None else (
        (b.stamp_ns, 0, topics.RAIL_STRAIN, b)
        for b in _checked_blocks(strain_blocks, site.impacts.channel_names))
    stream = heapq.merge(
        ((b.stamp_ns, 0, block_topic, b) for b in _checked_blocks(blocks, site.channel_names)),
        strain, events, key=lambda e: (e[0], e[1]),
    )
    first = next(stream, None)
    latched = [(topics.SITE, site)] + ([] if conditioned is None else
                                       [(topics.CONDITIONING, conditioned)])
    present = {t.name for _, _, t, _ in events} | {t.name for t, _ in latched}
    present.add(block_topic.name)
    if site.impacts is not None:
        present.add(topics.RAIL_STRAIN.name)
    with BagWriter(path, compression=compression) as writer:
        for t in _RECORD_TOPICS:
            if t.name in present:
                writer.add_topic(topic_name(t, namespace), t.type_name,
                                 [qos_profile(**t.qos.as_dict())])

        def write(log_ns: int, t: topics.Topic, record: Any) -> None:
            writer.write(topic_name(t, namespace), serialize_canonical(_to_msg(t, record)), log_ns)

        for t, record in latched:  # at the first stamp of all
            write(0 if first is None else first[0], t, record)
        for log_ns, _, t, record in itertools.chain([first] if first else [], stream):
            write(log_ns, t, record)
    return writer.info()


def _checked_blocks(blocks: Iterable[SampleBlock], channels: tuple[str, ...]
                    ) -> Iterator[SampleBlock]:
    last = None
    for k, b in enumerate(blocks):
        if b.channels != channels:
            raise RecordError(f"blocks[{k}].channels", f"must be the site's {channels}")
        if last is not None and b.stamp_ns < last:
            raise RecordError(f"blocks[{k}].stamp_ns", f"{b.stamp_ns} is before the previous "
                              f"block's {last}: blocks must come in stamp order")
        last = b.stamp_ns
        yield b


def serialize_canonical(msg: Any) -> bytes:
    """CDR bytes of ``msg`` with zero padding, so that the same records give the same bag.

    rmw leaves the alignment padding uninitialised (arbitrary bytes), and its
    buffer may run a few bytes past the message (its size estimate counts the
    worst-case alignment of empty sequences): both are zeroed here.
    """
    buf = bytearray(serialize_message(msg))
    end = _zero_padding(buf, _CDR_HEADER_B, type(msg))
    if end > len(buf):  # the walk must stay inside what rmw wrote
        raise TypeError(f"CDR walk of {type(msg).__name__} ends at {end}, past {len(buf)}")
    buf[end:] = bytes(len(buf) - end)
    return bytes(buf)


_CDR_HEADER_B = 4  # encapsulation header; alignment counts from its end
_BASIC_SIZE_B = {
    "boolean": 1, "octet": 1, "char": 1, "uint8": 1, "int8": 1, "uint16": 2, "int16": 2,
    "uint32": 4, "int32": 4, "float": 4, "uint64": 8, "int64": 8, "double": 8,
}
_COUNT_B = 4  # uint32 length of strings and sequences


def _align(buf: bytearray, pos: int, size: int) -> int:
    """Zero the padding before a ``size``-byte item at ``pos``; the aligned position."""
    rel = pos - _CDR_HEADER_B
    end = pos + (-rel % size)
    buf[pos:end] = bytes(end - pos)
    return end


def _zero_padding(buf: bytearray, pos: int, cls: type) -> int:
    """Walk the CDR of one ``cls`` message from ``pos`` zeroing its padding; its end."""
    for slot in cls.SLOT_TYPES:
        pos = _zero_item(buf, pos, slot)
    return pos


def _zero_item(buf: bytearray, pos: int, slot: Any) -> int:
    if isinstance(slot, idl.BasicType):
        size = _BASIC_SIZE_B[slot.typename]
        return _align(buf, pos, size) + size
    if isinstance(slot, idl.AbstractString) and not isinstance(slot, idl.AbstractWString):
        pos = _align(buf, pos, _COUNT_B)
        return pos + _COUNT_B + int.from_bytes(buf[pos : pos + _COUNT_B], "little")
    if isinstance(slot, idl.NamespacedType):
        module = importlib.import_module(".".join(slot.namespaces))
        return _zero_padding(buf, pos, getattr(module, slot.name))
    if isinstance(slot, idl.AbstractNestedType):
        if isinstance(slot, idl.Array):
            n = slot.size
        else:
            pos = _align(buf, pos, _COUNT_B)
            n = int.from_bytes(buf[pos : pos + _COUNT_B], "little")
            pos += _COUNT_B
        item = slot.value_type
        if isinstance(item, idl.BasicType):  # packed after one alignment
            size = _BASIC_SIZE_B[item.typename]
            return (_align(buf, pos, size) if n else pos) + n * size
        for _ in range(n):
            pos = _zero_item(buf, pos, item)
        return pos
    raise TypeError(f"no CDR layout known for {slot!r}")  # wide strings: not in the contract


def _to_msg(t: topics.Topic, record: Any) -> Any:
    if t in (topics.RAW_BLOCKS, topics.CONDITIONED_BLOCKS, topics.RAIL_STRAIN):
        return convert.block_to_msg(record)
    if t is topics.AXLE_COUNTER:
        return convert.detection_to_msg(record)
    return convert.document_to_msg(record)


# ------------------------------------------------------------------------------ reading


class _Rejects:
    """Counts and the first reasons of the messages rejected, per bag topic."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self.reasons: list[str] = []

    def add(self, topic: str, log_ns: int, reason: str) -> None:
        n = self.counts[topic] = self.counts.get(topic, 0) + 1
        if n <= MAX_REASONS_PER_TOPIC:
            self.reasons.append(f"{topic}: message at log time {log_ns} ns rejected: {reason}")

    def summary(self) -> list[str]:
        more = [f"{t}: {n - MAX_REASONS_PER_TOPIC} more messages rejected"
                for t, n in self.counts.items() if n > MAX_REASONS_PER_TOPIC]
        return self.reasons + more


def _decoded(reader: BagReader, name: str, t: topics.Topic, rejects: _Rejects,
             from_msg: Any) -> Iterator[Any]:
    """The records of bag topic ``name`` (contract topic ``t``); bad messages counted."""
    cls = t.msg_class()
    for m in reader.messages(topics=[name]):
        try:
            msg = deserialize_message(m.data, cls)
        except Exception as exc:  # rclpy raises RMWError (not exported) on bad CDR
            rejects.add(name, m.log_time_ns, f"CDR does not decode as {t.type_name}: {exc}")
            continue
        try:
            yield from_msg(msg)
        except RecordError as exc:
            rejects.add(name, m.log_time_ns, str(exc))


def _site_topics(reader: BagReader, problems: list[str]) -> dict[str, dict[str, str]]:
    """namespace -> {contract topic name: bag topic name}, for the topics of the right type."""
    out: dict[str, dict[str, str]] = {}
    for name, info in reader.topics.items():
        for t in _RECORD_TOPICS:
            suffix = "/" + t.name
            if not name.endswith(suffix):
                continue
            if info.type != t.type_name:
                problems.append(f"{name}: skipped: type {info.type}, the contract's is "
                                f"{t.type_name}")
                continue
            out.setdefault(name[: -len(suffix)], {})[t.name] = name
    return out


def _choose_namespace(found: dict[str, dict[str, str]], namespace: str | None,
                      reader: BagReader) -> str:
    path = reader.path
    sites = sorted(ns for ns, names in found.items() if topics.SITE.name in names)
    if namespace is not None:
        ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        if ns not in sites:
            raise RecordError("namespace", f"{path} has no {topic_name(topics.SITE, ns)} "
                              f"(sites under: {sites or 'none'})")
        return ns
    if not sites:
        raise RecordError(f"{path}", f"holds no {topics.SITE.name} topic under any namespace "
                          "(the site description is needed to read the blocks)"
                          + "".join(f"; {p}" for p in reader.problems))
    if len(sites) > 1:
        raise RecordError("namespace", f"{path} holds several sites, under {sites}: choose one")
    return sites[0]


def read_records_bag(
    path: str | Path,
    *,
    lenient: bool = True,
    namespace: str | None = None,
    blocks: str = "auto",
) -> BagRecords:
    """Read one site's records from a bag directory or a bare ``.mcap``.

    Parameters
    ----------
    path : bag directory (with or without ``metadata.yaml``) or ``.mcap`` file.
    lenient : use every readable chunk of a damaged file and list the damage in
        ``problems``; False raises ``BagCorruptError`` instead.
    namespace : the site's namespace (``""``, ``site_a``, ``/site_a``); None: the
        only one the bag holds a ``wim/site`` under.
    blocks : ``raw``, ``conditioned``, or ``auto`` (raw when the bag has raw
        blocks, else conditioned).

    Raises
    ------
    BagCorruptError
        a damaged file when not ``lenient`` (says what is wrong and how much
        is readable).
    BagFormatError
        not a bag (no ``.mcap``, bad ``metadata.yaml``).
    RecordError
        no valid site description, several sites and no ``namespace``, or the
        chosen block topic is missing.
    """
    if blocks not in BLOCK_CHOICES:
        raise RecordError("blocks", f"must be one of {BLOCK_CHOICES}, got {blocks!r}")
    path = Path(path)
    reader = BagReader(path, lenient=lenient)
    problems: list[str] = []
    found = _site_topics(reader, problems)
    ns = _choose_namespace(found, namespace, reader)
    names = found[ns]
    rejects = _Rejects()

    def read(t: topics.Topic, from_msg: Any) -> list[Any]:
        if t.name not in names:
            return []
        return list(_decoded(reader, names[t.name], t, rejects, from_msg))

    sites = read(topics.SITE, convert.site_from_msg)
    if not sites:
        why = rejects.summary() or ["no readable message"]
        raise RecordError(names[topics.SITE.name], "holds no valid site description: "
                          + "; ".join([*why, *reader.problems]))
    site = sites[0]
    if any(s != site for s in sites[1:]):
        problems.append(f"{names[topics.SITE.name]}: the site description changes; "
                        "the first one is used")
    block_t = _block_topic(names, blocks, path)
    filters = read(topics.CONDITIONING, convert.filter_from_msg)
    heads = set(site.counter_heads_x_m) or None
    chans = site.channel_names
    rate = site.sample_rate_hz
    block_records = [] if block_t is None else read(
        block_t, lambda m: convert.block_from_msg(m, channels=chans, rate_hz=rate))
    imp = site.impacts
    strain = [] if imp is None else read(topics.RAIL_STRAIN, lambda m: convert.block_from_msg(
        m, channels=imp.channel_names, rate_hz=imp.sample_rate_hz))
    return BagRecords(
        site=site,
        blocks=tuple(sorted(block_records, key=lambda b: b.stamp_ns)),
        detections=_by_stamp(read(topics.AXLE_COUNTER,
                                  lambda m: convert.detection_from_msg(m, heads=heads))),
        vehicle_reads=_by_stamp(read(topics.TRAIN_INFO, convert.vehicle_from_msg)),
        truths=_by_stamp(read(topics.TRUTH, convert.truth_from_msg)),
        reports=tuple(sorted(read(topics.PASSAGES, convert.report_from_msg),
                             key=lambda r: r.start_ns)),
        filter_spec=filters[0] if filters else None,
        block_topic=topic_name(block_t or topics.RAW_BLOCKS, ns),
        namespace=ns,
        rejected=dict(rejects.counts),
        problems=(*reader.problems, *problems, *rejects.summary()),
        strain_blocks=tuple(sorted(strain, key=lambda b: b.stamp_ns)),
    )


def _block_topic(names: dict[str, str], choice: str, path: Path) -> topics.Topic | None:
    raw, cond = topics.RAW_BLOCKS, topics.CONDITIONED_BLOCKS
    if choice == "auto":
        return raw if raw.name in names else cond if cond.name in names else None
    wanted = raw if choice == "raw" else cond
    if wanted.name not in names:
        raise RecordError("blocks", f"{path} has no {wanted.name} topic next to its site")
    return wanted


def _by_stamp(records: list[Any]) -> tuple[Any, ...]:
    return tuple(sorted(records, key=lambda r: r.stamp_ns))
