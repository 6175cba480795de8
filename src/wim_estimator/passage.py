"""Passage buffering: sample blocks and axle detections in, one `Passage` out at a time.

A passage is one train over the section. It opens on the train's first entry
detection and its window of samples starts ``pre_roll_s`` before the first
axle can load a channel (samples are kept in a bounded history so that window
exists even when the entry head sits inside the influence zone). It closes
when the last axle is beyond the last sensor plus ``influence_m``, plus
``margin_s``, the last axle being known by either

- the axle counter: the exit head has counted as many axles as the entry head
  (the section between the heads is clear), or
- the RFID reads: the entry head has counted every axle the reads list, so the
  passage can close on the predicted position without waiting for the exit
  head (lower latency when the exit head is far beyond the zone);

the end time is the kinematics' prediction (`passage_kinematics`). A passage
without any detection for ``timeout_s`` closes with flag ``timeout``, unless its
train stands between the heads (the exit head has not numbered every axle the
entry head did; the RFID count closes no passage whose train is predicted to stop
before it leaves): a stop-and-go train is waited for up to ``max_stop_s`` and
weighed when it has gone on; one that stands longer closes with ``timeout``. An
exit count that does not match the entry count adds ``axle_count_mismatch``.
Back-to-back trains never mix: an entry detection opens a new passage once the
previous one is known complete (or the counter restarted its count at 0).
Windows that overlap in time each get their own copy of the samples. RFID
reads are attributed by place, not by arrival: a read belongs to the train
whose entry detections its vehicle explains (see `PassageBuffer.add_vehicle_read`),
so a reader upstream of the entry head does not give the next train's reads to
the train still on the section.

Samples live on a grid of the site rate anchored at the first block; a block
whose stamp does not continue the previous one leaves a gap (flag
``samples_missing``, samples NaN) unless a late block fills it before the
passage is handed over; a block repeating samples already held is a duplicate
(dropped). Whether the stream's clock went back is for the stream sequencer to
judge (`wim_estimator.sequencer`): its `StreamRestart` hands over what is pending
(flag ``clock_jump``) and the history restarts. Memory is bounded: blocks older than
what any open passage or the pre-roll history needs are dropped, and no
passage is longer than ``max_passage_s`` (flag ``max_duration``).

Flags of a `Passage`: ``timeout``, ``axle_count_mismatch`` (exit count differs
from entry count), ``rfid_axle_count_mismatch``, ``rfid_incomplete`` (reads
not 0..n-1), ``samples_missing``, ``max_duration``, ``flushed``,
``no_exit_head``, ``partial_train`` (first axle not seen), ``clock_jump``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from wim_estimator.errors import ConfigError, KinematicsError
from wim_estimator.grid import first_index_at, grid_index, grid_stamp, overlaps, paste
from wim_estimator.kinematics import AxleKinematics, TrainLayout, fit_kinematics, train_layout
from wim_estimator.sequencer import StreamItem, StreamRestart
from wim_estimator.wheels import StrainWindow
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import AxleDetection, SampleBlock, SiteInfo, VehicleRead
from wim_msgs_py.vocabulary import PassageFlag

__all__ = ["BufferStats", "Passage", "PassageBuffer", "passage_kinematics"]

# Passage flags (the contract's vocabulary).
TIMEOUT = PassageFlag.TIMEOUT
AXLE_COUNT_MISMATCH = PassageFlag.AXLE_COUNT_MISMATCH
RFID_AXLE_COUNT_MISMATCH = PassageFlag.RFID_AXLE_COUNT_MISMATCH
RFID_INCOMPLETE = PassageFlag.RFID_INCOMPLETE
SAMPLES_MISSING = PassageFlag.SAMPLES_MISSING
MAX_DURATION = PassageFlag.MAX_DURATION
FLUSHED = PassageFlag.FLUSHED
NO_EXIT_HEAD = PassageFlag.NO_EXIT_HEAD
PARTIAL_TRAIN = PassageFlag.PARTIAL_TRAIN
CLOCK_JUMP = PassageFlag.CLOCK_JUMP


@dataclass(frozen=True, eq=False)
class Passage:
    """One train passage: its samples and everything the counter and RFID said.

    Attributes
    ----------
    passage_id : ``<site_id>-<stamp_ns of the first entry detection>``, the same
        online and offline, unique across restarts.
    start_ns, end_ns : the window the buffer decided (ns), end exclusive.
    t0_ns : time of the first sample (ns), on the sample grid (>= ``start_ns``).
    rate_hz : sample rate (Hz); sample k was taken at ``t0_ns + k / rate_hz``.
    channels : channel names, one per row of ``data``, in the site's order.
    data : array (n_channels, n_samples), float64, NaN where no block arrived.
    covered : bool array (n_samples,), True where a block provided the sample.
    detections : head id -> that head's detections of this train, by time.
    vehicle_reads : RFID reads attributed to this train, by position.
    flags : why the passage may be less trustworthy (see module doc).
    strain : the impact channels over the window (`wim_estimator.wheels.StrainWindow`),
        given by the caller that holds the strain stream; None when none came.
    """

    passage_id: str
    start_ns: int
    end_ns: int
    t0_ns: int
    rate_hz: float
    channels: tuple[str, ...]
    data: np.ndarray
    covered: np.ndarray
    detections: dict[str, tuple[AxleDetection, ...]]
    vehicle_reads: tuple[VehicleRead, ...]
    flags: tuple[str, ...] = ()
    strain: StrainWindow | None = None

    @property
    def n_samples(self) -> int:
        return int(self.data.shape[1])

    @property
    def n_missing_samples(self) -> int:
        return int(self.n_samples - np.count_nonzero(self.covered))

    def t_s(self, origin_ns: int | None = None) -> np.ndarray:
        """Sample times (s), array (n_samples,), from ``origin_ns`` (default ``t0_ns``)."""
        base = (self.t0_ns - (self.t0_ns if origin_ns is None else origin_ns)) * 1e-9
        return base + np.arange(self.n_samples) / self.rate_hz

    def all_detections(self) -> tuple[AxleDetection, ...]:
        """Every detection of every head, by time."""
        dets = [d for ds in self.detections.values() for d in ds]
        return tuple(sorted(dets, key=lambda d: (d.stamp_ns, d.head)))

    def n_axles_counted(self, head: str) -> int:
        """How many distinct axles ``head`` counted."""
        return len({d.axle_index for d in self.detections.get(head, ())})

    def layout(self) -> TrainLayout | None:
        """The train's layout from its RFID reads, or None if they are missing or inconsistent."""
        if not self.vehicle_reads:
            return None
        try:
            return train_layout(self.vehicle_reads)
        except RecordError:
            return None


@dataclass(frozen=True)
class BufferStats:
    """Counters of what the buffer accepted, rejected and repaired (for /diagnostics)."""

    blocks_accepted: int = 0
    blocks_rejected: int = 0
    blocks_out_of_order: int = 0
    blocks_dropped_late: int = 0
    blocks_duplicate: int = 0
    gaps: int = 0
    gap_samples: int = 0
    detections_accepted: int = 0
    detections_rejected: int = 0
    detections_duplicate: int = 0
    detections_stray: int = 0
    reads_dropped: int = 0
    passages_emitted: int = 0
    clock_jumps: int = 0
    last_rejection: str = ""


def passage_kinematics(passage: Passage, site: SiteInfo, *, accel: bool | None = None
                       ) -> AxleKinematics:
    """Fit the axle motion of a passage (`fit_kinematics`), RFID offsets when they fit.

    The RFID layout is used when it lists as many axles as the entry head
    counted; otherwise the spacings are inferred from the counter. The time
    origin is ``passage.t0_ns``, the speed is evaluated at the section's middle,
    and the RFID speed is the hint for a single-head passage.

    Raises
    ------
    KinematicsError
        when the detections do not determine the motion.
    """
    dets = passage.all_detections()
    xs = [c.x_m for c in site.channels]
    return fit_kinematics(
        dets, site.counter_heads_x_m, axle_offsets_m=rfid_offsets(passage.layout(), dets),
        t0_ns=passage.t0_ns, section_x_m=0.5 * (min(xs) + max(xs)), accel=accel,
        speed_hint_mps=speed_hint(passage.vehicle_reads),
    )


def rfid_offsets(layout: TrainLayout | None, dets: Sequence[AxleDetection], *,
                 so_far: bool = False) -> tuple[float, ...] | None:
    """The RFID axle offsets (m) when the reads list exactly the axles the counter
    numbered (the one rule of "the RFID layout is this train's"), else None;
    ``so_far``: of a train still coming, at least the axles numbered."""
    n_counted = max((d.axle_index for d in dets), default=-1) + 1
    if layout is None or not (layout.n_axles == n_counted or sound_head(layout, dets)
                              or (so_far and 0 < n_counted < layout.n_axles)):
        return None
    return layout.offsets_m


def sound_head(layout: TrainLayout | None, dets: Sequence[AxleDetection]) -> str | None:
    """A head that numbered exactly the axles the RFID lists (0..n-1, once each), if
    any: with the RFID it places the train when another head missed or doubled axles."""
    if layout is None:
        return None
    by_head: dict[str, list[int]] = {}
    for d in dets:
        by_head.setdefault(d.head, []).append(d.axle_index)
    return next((h for h, idx in sorted(by_head.items())
                 if sorted(idx) == list(range(layout.n_axles))), None)


def speed_hint(reads: Sequence[VehicleRead]) -> float | None:
    """The RFID speed (m/s, median of the reads), the hint of a single-head fit."""
    return float(np.median([r.speed_mps for r in reads])) if reads else None


@dataclass
class _Open:
    """A passage being collected (mutable, internal)."""

    first_entry_ns: int
    start_ns: int
    dets: dict[str, dict[int, AxleDetection]]
    flags: set[str] = field(default_factory=set)
    last_det_ns: int = 0
    end_ns: int | None = None  # set once the end is decided
    closed_by_rfid: bool = False

    def count(self, head: str) -> int:
        return len(self.dets.get(head, {}))

    def last_index(self, head: str) -> int:
        """The highest axle index ``head`` numbered in this passage (-1: none)."""
        return max(self.dets.get(head, {}), default=-1)


class PassageBuffer:
    """Cut a stream of sample blocks and axle detections into train passages.

    Parameters
    ----------
    site : the site; its channel names and order, sample rate, channel
        positions and counter heads (the head with the smallest x is the entry,
        the largest the exit) define what is accepted.
    influence_m : how far beyond the first/last sensor an axle still loads a
        channel (m); 4 m is where the rail-seat influence line of the benchmark
        track has decayed below 1% (beta ~ 1.36 1/m).
    margin_s : extra time after the last axle leaves the zone (s), for the
        sensor and filter tails.
    pre_roll_s : samples kept before the first axle enters the zone (s), for
        the solver's offset estimate.
    timeout_s : an open passage without any new detection for this long is
        closed with flag ``timeout`` (s).
    max_stop_s : the same for a train standing between the heads (s): how long a
        stop-and-go train is waited for. Memory: the samples since the train came
        (at 1 kHz x 10 channels, 80 kB/s: 24 MB for the default 300 s).
    max_passage_s : upper bound of a passage window (s), bounds memory.
    min_speed_mps : slowest train considered when the entry head lies inside
        the zone (how far back the history must reach).
    data_wait_s : after the decided end, how long to wait for blocks still
        missing before handing the passage over anyway (s); also how late a
        detection may arrive after the samples of its time.
    """

    def __init__(
        self,
        site: SiteInfo,
        *,
        influence_m: float = 4.0,
        margin_s: float = 0.25,
        pre_roll_s: float = 0.5,
        timeout_s: float = 10.0,
        max_stop_s: float = 300.0,
        max_passage_s: float = 600.0,
        min_speed_mps: float = 1.0,
        data_wait_s: float = 2.0,
    ) -> None:
        for name, value in (("influence_m", influence_m), ("margin_s", margin_s),
                            ("pre_roll_s", pre_roll_s)):
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"passage.{name}", f"must be finite and >= 0, got {value}")
        for name, value in (("timeout_s", timeout_s), ("max_stop_s", max_stop_s),
                            ("max_passage_s", max_passage_s),
                            ("min_speed_mps", min_speed_mps), ("data_wait_s", data_wait_s)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"passage.{name}", f"must be finite and > 0, got {value}")
        if not site.counter_heads_x_m:
            raise ConfigError("site.counter_heads_x_m", "needs at least one counter head")
        if not site.channels:
            raise ConfigError("site.channels", "needs at least one channel")
        self.site = site
        self.influence_m = float(influence_m)
        self.margin_s = float(margin_s)
        self.pre_roll_s = float(pre_roll_s)
        self.timeout_s = float(timeout_s)
        self.max_stop_s = max(float(max_stop_s), self.timeout_s)
        self.max_passage_s = float(max_passage_s)
        self.data_wait_s = float(data_wait_s)
        heads = sorted(site.counter_heads_x_m.items(), key=lambda kv: kv[1])
        self.entry_head, self.exit_head = heads[0][0], heads[-1][0]
        xs = [c.x_m for c in site.channels]
        self.zone_start_m = min(xs) - self.influence_m
        self.zone_end_m = max(xs) + self.influence_m
        entry_x = heads[0][1]
        # How long before its entry detection an axle may already load a channel.
        self._lookback_s = self.pre_roll_s + max(0.0, entry_x - self.zone_start_m) / min_speed_mps
        self.rate_hz = float(site.sample_rate_hz)
        self._names = site.channel_names
        self._grid0_ns: int | None = None
        self._blocks: list[tuple[int, np.ndarray]] = []  # (first grid index, data), by index
        self._next_k: int | None = None
        self._latest_ns: int | None = None
        self._open: _Open | None = None
        self._finishing: list[_Open] = []
        self._ready: list[Passage] = []  # handed over at the next poll
        self._reads: deque[VehicleRead] = deque(maxlen=1000)
        self._entry_x_m = entry_x
        span_m = heads[-1][1] - entry_x
        # Two trains pass the entry head at least (exit - entry) / v apart (the
        # counter must see the section clear in between): half that separates them.
        self._read_sep_m = 0.5 * (span_m if span_m > 0 else 10.0)
        self._stats: dict[str, int | str] = dict(BufferStats().__dict__)

    # ----------------------------------------------------------------- inputs
    @property
    def stats(self) -> BufferStats:
        """A snapshot of the counters."""
        return BufferStats(**self._stats)

    @property
    def n_buffered_samples(self) -> int:
        """Samples per channel held in the history (memory use, for diagnostics)."""
        return sum(b[1].shape[1] for b in self._blocks)

    def add(self, item: StreamItem) -> None:
        """Take one item of the sequenced stream (`wim_estimator.sequencer`)."""
        match item:
            case SampleBlock():
                self.add_block(item)
            case AxleDetection():
                self.add_detection(item)
            case VehicleRead():
                self.add_vehicle_read(item)
            case StreamRestart():
                self.restart()

    def add_block(self, block: SampleBlock) -> None:
        """Store a block of samples.

        Channels in another order than the site's are reordered.

        Raises
        ------
        RecordError
            (``block.channels`` or ``block.rate_hz``) when the block does not
            fit the site; the block is counted as rejected and nothing changes.
        """
        try:
            data = block.data_for(self._names, self.rate_hz)
        except RecordError as exc:
            self._stats["blocks_rejected"] += 1
            self._stats["last_rejection"] = str(exc)
            raise
        n = data.shape[1]
        if self._grid0_ns is not None and self._repeats_held(self._index(block.stamp_ns), n):
            self._stats["blocks_duplicate"] += 1
            return
        if self._grid0_ns is None:
            self._grid0_ns = block.stamp_ns
        k0 = self._index(block.stamp_ns)
        if self._next_k is not None and k0 > self._next_k:
            self._stats["gaps"] += 1
            self._stats["gap_samples"] += k0 - self._next_k
        elif self._next_k is not None and k0 < self._next_k:
            self._stats["blocks_out_of_order"] += 1
            if k0 + n <= self._horizon_k():
                self._stats["blocks_dropped_late"] += 1
                return
        self._stats["blocks_accepted"] += 1
        self._next_k = k0 + n if self._next_k is None else max(self._next_k, k0 + n)
        self._blocks.append((k0, data))
        if len(self._blocks) > 1 and self._blocks[-2][0] > k0:
            self._blocks.sort(key=lambda b: b[0])
        self._see(self._stamp(self._next_k))
        self._trim()

    def add_detection(self, det: AxleDetection) -> None:
        """Attribute one axle detection to its passage (opening one on a train's first axle).

        Raises
        ------
        RecordError
            (``detection.head``) for a head the site does not have.
        """
        if det.head not in self.site.counter_heads_x_m:
            self._stats["detections_rejected"] += 1
            self._stats["last_rejection"] = f"detection.head: unknown head {det.head!r}"
            raise RecordError("detection.head", f"unknown head {det.head!r}, site has "
                              f"{sorted(self.site.counter_heads_x_m)}")
        self._see(det.stamp_ns)
        if det.head == self.entry_head:
            target = self._entry_target(det)
        else:
            # the passage whose entry head (or RFID) numbered this axle and whose exit head
            # has not (by index, not count: after a restart mid-train the heads' counts
            # differ)
            target = next((p for p in (*self._finishing, self._open)
                           if p is not None and det.axle_index <= self._last_axle(p)
                           and det.axle_index not in p.dets.get(det.head, {})), None)
        if target is None:
            self._stats["detections_stray"] += 1
            return
        seen = target.dets.setdefault(det.head, {})
        if det.axle_index in seen:
            self._stats["detections_duplicate"] += 1
            return
        seen[det.axle_index] = det
        target.last_det_ns = max(target.last_det_ns, det.stamp_ns)
        self._stats["detections_accepted"] += 1

    def add_vehicle_read(self, read: VehicleRead) -> None:
        """Keep an RFID read until it can be attributed to a train.

        A read belongs to the passage whose entry detections its vehicle
        explains: the read's first axle, carried at the read speed from the
        reader (``site.rfid_x_m``) to the entry head, falls within the train's
        entry detections, to half the head spacing. Reads that no train
        claims within ``timeout_s`` are dropped (counted).
        """
        self._see(read.stamp_ns)
        if len(self._reads) == self._reads.maxlen:
            self._stats["reads_dropped"] += 1
        self._reads.append(read)

    # ---------------------------------------------------------------- outputs
    def poll(self, now_ns: int | None = None, *, timeouts: bool = True) -> list[Passage]:
        """Decide ends and hand over every passage that is complete, oldest first.

        ``now_ns`` is the current time of the stream's clock; default the latest
        stamp seen in any input (offline replay). ``timeouts=False``: ``now_ns`` is
        an extrapolation (a clock while the data stall): it declares neither a train
        stopped nor a passage's samples missing (a fast ``/clock`` runs seconds ahead
        of a stalled stream whose blocks are still to come).
        """
        out, self._ready = self._ready, []
        now = self._latest_ns if now_ns is None else int(now_ns)
        if now is None:
            return out
        if self._open is not None:
            self._decide_end(self._open, now if timeouts else min(now, self._latest_ns or now))
        data_end = self._data_end_ns()
        while self._finishing:
            p = self._finishing[0]
            assert p.end_ns is not None
            have_data = data_end is not None and data_end >= p.end_ns
            waited = timeouts and now >= p.end_ns + round(self.data_wait_s * 1e9)
            if not (have_data or waited):
                break
            out.append(self._emit(self._finishing.pop(0)))
        self._trim()
        return out

    def pending(self) -> list[tuple[str, int, int, bool]]:
        """The passages not handed over yet: (passage_id, start_ns, latest ns known of the
        train, still open), for a journal that survives the process."""
        out = []
        for p in (*self._finishing, self._open):
            if p is not None:
                last = p.end_ns if p.end_ns is not None else p.last_det_ns
                out.append((self._passage_id(p), p.start_ns, last, p is self._open))
        return out

    def _passage_id(self, p: _Open) -> str:
        return f"{self.site.site_id}-{p.first_entry_ns}"

    def flush(self) -> list[Passage]:
        """Close and hand over everything still open (end of the data)."""
        if self._open is not None:
            p, self._open = self._open, None
            self._finish(p, self._data_end_ns(), {FLUSHED})
        out, self._ready = self._ready, []
        out += [self._emit(p) for p in self._finishing]
        self._finishing.clear()
        self._trim()
        return out

    # -------------------------------------------------------------- internals
    def _data_end_ns(self) -> int | None:
        """End of the latest samples received (ns)."""
        return self._stamp(self._next_k) if self._next_k is not None else None

    def _repeats_held(self, k0: int, n: int) -> bool:
        """Whether grid samples [k0, k0 + n) overlap samples already held."""
        return self._next_k is not None and k0 < self._next_k and overlaps(self._blocks, k0, n)

    def restart(self) -> None:
        """The clock went back: hand over what is pending (at the next poll, flag
        ``clock_jump``), forget the history."""
        if self._open is not None:
            p, self._open = self._open, None
            self._finish(p, self._latest_ns, {CLOCK_JUMP})
        self._ready += [self._emit(p) for p in self._finishing]
        self._finishing.clear()
        self._stats["reads_dropped"] += len(self._reads)
        self._reads.clear()
        self._blocks.clear()
        self._grid0_ns = self._next_k = self._latest_ns = None
        self._stats["clock_jumps"] += 1

    def _index(self, stamp_ns: int) -> int:
        assert self._grid0_ns is not None
        return grid_index(stamp_ns, self._grid0_ns, self.rate_hz)

    def _stamp(self, k: int) -> int:
        assert self._grid0_ns is not None
        return grid_stamp(k, self._grid0_ns, self.rate_hz)

    def _see(self, stamp_ns: int) -> None:
        self._latest_ns = stamp_ns if self._latest_ns is None else max(self._latest_ns, stamp_ns)

    def _horizon_k(self) -> int:
        """Grid index before which no sample is needed any more."""
        if self._grid0_ns is None or self._latest_ns is None:
            return 0
        # A detection may arrive up to data_wait_s after the samples of its time.
        keep_ns = self._latest_ns - round((self._lookback_s + self.data_wait_s) * 1e9)
        for p in (*self._finishing, self._open):
            if p is not None:
                keep_ns = min(keep_ns, p.start_ns)
        return math.floor((keep_ns - self._grid0_ns) * self.rate_hz * 1e-9)

    def _trim(self) -> None:
        horizon = self._horizon_k()
        # blocks are sorted by start: drop from the front (amortised O(1) per block)
        n_old = 0
        while (n_old < len(self._blocks)
               and self._blocks[n_old][0] + self._blocks[n_old][1].shape[1] <= horizon):
            n_old += 1
        del self._blocks[:n_old]
        if self._latest_ns is None:
            return
        # a read no train can claim any more: its window ended before every
        # pending passage began and longer than timeout_s ago
        oldest = min((p.first_entry_ns for p in (*self._finishing, self._open) if p is not None),
                     default=self._latest_ns)
        limit = min(oldest, self._latest_ns - round(self.timeout_s * 1e9))
        stale = [r for r in self._reads if self._read_window_ns(r)[1] < limit]
        for r in stale:
            self._reads.remove(r)
        self._stats["reads_dropped"] += len(stale)

    def _entry_target(self, det: AxleDetection) -> _Open | None:
        p = self._open
        entry = p.dets.get(self.entry_head, {}) if p is not None else {}
        if p is not None and det.axle_index == 0 and entry and det.stamp_ns > max(
                d.stamp_ns for d in entry.values()):
            # The counter restarted its count: it saw the section clear. (An axle 0
            # stamped before axles this train already has is its own, delivered late.)
            self._open = None
            self._finish(p, det.stamp_ns, set())
            p = None
        if p is None and det.axle_index > 0 and self._finishing:
            last = self._finishing[-1]
            entry = last.dets.get(self.entry_head, {})
            if last.closed_by_rfid and entry and det.axle_index == max(entry) + 1:
                # More axles than the RFID listed: the train was not complete.
                self._finishing.pop()
                last.end_ns, last.closed_by_rfid = None, False
                self._open = p = last
                return p
        if p is None:
            start = det.stamp_ns - round(self._lookback_s * 1e9)
            p = _Open(first_entry_ns=det.stamp_ns, start_ns=start, dets={},
                      last_det_ns=det.stamp_ns)
            self._open = p
        return p

    def _decide_end(self, p: _Open, now: int) -> None:
        n_in = p.count(self.entry_head)
        layout = self._layout(p)
        # clear when the exit head has numbered the train's last axle: the RFID's (an
        # entry head may miss or double axles; the estimate judges its detections), else
        # the last the entry head numbered
        last = layout.n_axles - 1 if layout is not None else p.last_index(self.entry_head)
        counter_done = self.exit_head != self.entry_head and n_in > 0 and (
            p.last_index(self.exit_head) >= last)
        # the RFID count closes a passage only when the train is seen to leave
        rfid_done = (not counter_done and layout is not None and n_in == layout.n_axles >= 2
                     and self._predicted_end_ns(p) is not None)
        quiet_ns = now - p.last_det_ns
        if counter_done or rfid_done:
            self._open = None
            p.closed_by_rfid = not counter_done
            self._finish(p, None, set())
        elif quiet_ns >= round(self.timeout_s * 1e9) and (
                quiet_ns >= round(self.max_stop_s * 1e9) or not self._stands(p)):
            self._open = None
            self._finish(p, now, {TIMEOUT})
        elif now - p.start_ns >= round(self.max_passage_s * 1e9):
            self._open = None
            self._finish(p, now, {MAX_DURATION})

    def _last_axle(self, p: _Open) -> int:
        """The index of the train's last axle as known: the entry head's last, or the
        RFID's when it lists more (an entry head that missed an axle)."""
        layout = self._layout(p) if self._reads else None
        return max(p.last_index(self.entry_head),
                   layout.n_axles - 1 if layout is not None else -1)

    def _stands(self, p: _Open) -> bool:
        """Whether the train of ``p`` stands between the heads: axles the entry head
        numbered and the exit head not, and either the RFID lists axles still to come
        or its motion predicts no exit (it braked to a stand; a train that went on and
        lost an exit detection is predicted gone)."""
        if not (self.exit_head != self.entry_head
                and p.last_index(self.exit_head) < p.last_index(self.entry_head)):
            return False
        layout = self._layout(p)
        if layout is not None and p.last_index(self.entry_head) + 1 < layout.n_axles:
            return True
        return self._exit_s(p, so_far=True) == math.inf

    def _finish(self, p: _Open, cap_ns: int | None, flags: set[str]) -> None:
        """Fix the end of ``p`` and queue it: the predicted end, not after ``cap_ns``
        (timeout, flush, restart) nor ``max_passage_s``, nor before its first axle."""
        p.flags |= flags
        predicted = self._predicted_end_ns(p)
        end_ns = p.last_det_ns + round(self.margin_s * 1e9) if predicted is None else predicted
        if cap_ns is not None:
            end_ns = min(end_ns, cap_ns)
        end_ns = min(end_ns, p.start_ns + round(self.max_passage_s * 1e9))
        p.end_ns = max(end_ns, p.first_entry_ns)
        self._finishing.append(p)

    def _read_window_ns(self, read: VehicleRead) -> tuple[int, int]:
        """When the read vehicle's first axle should pass the entry head, +- the tolerance."""
        v = max(read.speed_mps, 0.1)
        at_ns = read.stamp_ns + round(
            (self._entry_x_m - self.site.rfid_x_m + read.axle_offsets_m[0]) / v * 1e9)
        tol_ns = round(self._read_sep_m / v * 1e9)
        return at_ns - tol_ns, at_ns + tol_ns

    def _reads_for(self, p: _Open) -> list[VehicleRead]:
        entry = p.dets.get(self.entry_head, {})
        if not entry:
            return []
        lo = min(d.stamp_ns for d in entry.values())
        hi = max(d.stamp_ns for d in entry.values())
        out = []
        for r in self._reads:
            a, b = self._read_window_ns(r)
            if b >= lo and a <= hi:
                out.append(r)
        return out

    def _layout(self, p: _Open) -> TrainLayout | None:
        reads = self._reads_for(p)
        if not reads:
            return None
        try:
            return train_layout(reads)
        except RecordError:
            return None

    def _exit_s(self, p: _Open, *, so_far: bool = False) -> float | None:
        """When the last axle leaves the zone (s from the first entry detection; inf when
        the train is predicted to stop before it leaves); None when the motion cannot be
        fitted. ``so_far``: the train may still be coming (`rfid_offsets`)."""
        dets = [d for ds in p.dets.values() for d in ds.values()]
        try:
            kin = fit_kinematics(dets, self.site.counter_heads_x_m,
                                 axle_offsets_m=rfid_offsets(self._layout(p), dets,
                                                             so_far=so_far),
                                 t0_ns=p.first_entry_ns,
                                 speed_hint_mps=speed_hint(self._reads_for(p)))
        except KinematicsError:
            return None
        t_out = float(np.max(kin.time_at_s(self.zone_end_m)))
        return t_out if math.isfinite(t_out) else math.inf

    def _predicted_end_ns(self, p: _Open) -> int | None:
        """When the last axle leaves the zone plus the margin; None when the motion
        cannot be fitted or the train is predicted to stop before it leaves."""
        t_out = self._exit_s(p)
        if t_out is None or not math.isfinite(t_out):
            return None
        return p.first_entry_ns + round(t_out * 1e9) + round(self.margin_s * 1e9)

    def _emit(self, p: _Open) -> Passage:
        assert p.end_ns is not None
        flags = set(p.flags)
        n_in = p.count(self.entry_head)
        if 0 not in p.dets.get(self.entry_head, {}):
            flags.add(PARTIAL_TRAIN)
        if self.exit_head == self.entry_head:
            flags.add(NO_EXIT_HEAD)
        elif p.count(self.exit_head) > n_in or (
                p.count(self.exit_head) < n_in and not p.closed_by_rfid):
            # closed on the RFID count, the exit head has not seen every axle yet
            flags.add(AXLE_COUNT_MISMATCH)
        reads = self._reads_for(p)
        if reads:
            layout = self._layout(p)
            if layout is None:
                flags.add(RFID_INCOMPLETE)
            elif layout.n_axles != n_in:
                flags.add(RFID_AXLE_COUNT_MISMATCH)
        for r in reads:
            self._reads.remove(r)
        t0_ns, data, covered = self._window(p.start_ns, p.end_ns)
        if not covered.all():
            flags.add(SAMPLES_MISSING)
        self._stats["passages_emitted"] += 1
        return Passage(
            passage_id=self._passage_id(p),
            start_ns=p.start_ns,
            end_ns=p.end_ns,
            t0_ns=t0_ns,
            rate_hz=self.rate_hz,
            channels=self._names,
            data=data,
            covered=covered,
            detections={h: tuple(sorted(ds.values(), key=lambda d: d.stamp_ns))
                        for h, ds in p.dets.items()},
            vehicle_reads=tuple(sorted(reads, key=lambda r: (r.position, r.stamp_ns))),
            flags=tuple(sorted(flags)),
        )

    def _window(self, start_ns: int, end_ns: int) -> tuple[int, np.ndarray, np.ndarray]:
        """Samples of [start_ns, end_ns) on the grid: (t0_ns, data, covered)."""
        n_ch = len(self._names)
        if self._grid0_ns is None:
            return start_ns, np.full((n_ch, 0), np.nan), np.zeros(0, dtype=bool)
        k_a = first_index_at(start_ns, self._grid0_ns, self.rate_hz)
        k_b = max(k_a, first_index_at(end_ns, self._grid0_ns, self.rate_hz))
        data = np.full((n_ch, k_b - k_a), np.nan)
        covered = paste(self._blocks, k_a, data)
        return self._stamp(k_a), data, covered

