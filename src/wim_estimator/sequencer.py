"""The stream sequencer: blocks, axle detections and RFID reads in stream-time order.

The estimator node and ``wim-estimate`` both feed their inputs through one
`StreamSequencer` before the passage buffer, so what a passage holds depends on
the stamps, not on transport timing (the conditioned blocks come one hop later
than the detections; a replay may deliver them in bursts). Every rule that
judges an input by its stamp lives here:

- **The stream clock** is the end of the latest block released (the time of the
  sample after its last one). A block is placed at its end, a detection or a
  read at its stamp (`stream_time_ns`).
- **Held**: a detection or read stamped at or after the clock waits until a
  block reaches past its stamp, then goes out just before that block, by stamp.
  The hold is bounded: ``max_held`` items (beyond, the earliest stamped goes out
  at once, counted ``forced``), and `StreamSequencer.release_until` lets the caller
  release on its own clock when the blocks stop.
- **Late**: a detection or read stamped before the clock goes out at once; more
  than ``max_late_s`` before it, it is refused (``RecordError``, counted
  ``stale``): the buffer no longer holds the samples of its time, and a stale
  message must not be taken for a clock that went back.
- **Early**: a detection or read stamped after the clock is held however far
  ahead (counted ``early`` beyond ``max_jump_s``): after a gap in the stream
  (a simulator skipping the time between trains, an outage) the next train's
  detections come before its blocks. Held in stamp order, a wild stamp (+1 h)
  delays nothing stamped before it.
- **Duplicated**: a detection or read equal to one already seen (among the last
  ``dedup_window``) is dropped (counted ``duplicate``).
- **Blocks** within [clock - ``max_late_s``, clock + ``max_jump_s``] go out at
  once (the buffer fills gaps, drops duplicates and blocks too late to matter).
  A block outside is a *jump*: held until the next block says whether the
  stream really jumped. When the next block continues it (its stamp is the held
  block's end), the jump is confirmed: back in time, a `StreamRestart` goes out
  first (the simulator or a replay restarted; the buffer hands over what is
  pending and forgets its history); forward, the gap is an outage. When the next
  block continues the old stream instead, the held block was an outlier (a bad
  stamp, e.g. +1 h), refused (counted ``block_outliers``).
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque
from dataclasses import asdict, dataclass

from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import AxleDetection, SampleBlock, VehicleRead

__all__ = ["SequencerStats", "StreamInput", "StreamItem", "StreamRestart", "StreamSequencer",
           "stream_time_ns"]


@dataclass(frozen=True)
class StreamRestart:
    """The stream's clock went back to ``stamp_ns`` (ns): what is pending is handed over."""

    stamp_ns: int


StreamInput = SampleBlock | AxleDetection | VehicleRead
StreamItem = SampleBlock | AxleDetection | VehicleRead | StreamRestart


def stream_time_ns(record: StreamInput) -> int:
    """Where an input sits in stream time (ns): a block at its end, the rest at their stamp."""
    return record.end_ns if isinstance(record, SampleBlock) else record.stamp_ns


@dataclass(frozen=True)
class SequencerStats:
    """Counters of the sequencer (for /diagnostics)."""

    held: int = 0
    released: int = 0
    stale: int = 0
    early: int = 0
    duplicate: int = 0
    forced: int = 0
    block_jumps: int = 0
    block_outliers: int = 0
    restarts: int = 0


class StreamSequencer:
    """Order a site's inputs by stream time; see the module docstring.

    Parameters
    ----------
    max_late_s : how far before the stream clock a detection, read or block is
        still accepted (s); the passage buffer's ``data_wait_s`` or more.
    max_jump_s : a block starting more than this after the clock (or more than
        ``max_late_s`` before it) is a jump, believed only when the next block
        continues it (s).
    max_held : most detections and reads held at once.
    dedup_window : how many recent detections and reads are remembered to drop repeats.
    """

    def __init__(self, *, max_late_s: float = 5.0, max_jump_s: float = 5.0,
                 max_held: int = 10000, dedup_window: int = 4096) -> None:
        self.max_late_ns = round(max_late_s * 1e9)
        self.max_jump_ns = round(max_jump_s * 1e9)
        self.max_held = int(max_held)
        self._heap: list[tuple[int, int, AxleDetection | VehicleRead]] = []
        self._order = itertools.count()
        self._clock_ns: int | None = None
        self._jump: SampleBlock | None = None
        self._seen: deque[AxleDetection | VehicleRead] = deque(maxlen=int(dedup_window))
        self._seen_set: set[AxleDetection | VehicleRead] = set()
        self._stats = asdict(SequencerStats())

    @property
    def stats(self) -> SequencerStats:
        return SequencerStats(**{**self._stats, "held": len(self._heap)})

    @property
    def clock_ns(self) -> int | None:
        """End of the latest block released (ns), None before the first."""
        return self._clock_ns

    def push(self, record: StreamInput) -> list[StreamItem]:
        """Take one input; return what may go on now, in stream-time order.

        Raises
        ------
        RecordError
            (``detection.stamp_ns`` / ``vehicle.stamp_ns``) for a detection or
            read too far before the stream clock; nothing changes.
        """
        if isinstance(record, SampleBlock):
            return self._push_block(record)
        self._judge(record)
        if record in self._seen_set:
            self._stats["duplicate"] += 1
            return []
        self._remember(record)
        out: list[StreamItem] = []
        heapq.heappush(self._heap, (record.stamp_ns, next(self._order), record))
        if len(self._heap) > self.max_held:
            self._stats["forced"] += 1
            out.append(self._pop())
        if self._clock_ns is not None and record.stamp_ns < self._clock_ns:
            out += self._release(self._clock_ns)  # late: the blocks have passed its time
        return out

    def release_until(self, now_ns: int) -> list[StreamItem]:
        """Release the held detections and reads stamped before ``now_ns`` (the caller's
        clock, when the blocks have stopped)."""
        return self._release(now_ns)

    def flush(self) -> list[StreamItem]:
        """End of the data: everything held, by stamp (a jumped block with no successor
        to confirm it is refused)."""
        if self._jump is not None:
            self._jump = None
            self._stats["block_outliers"] += 1
        out: list[StreamItem] = []
        while self._heap:
            out.append(self._pop())
        return out

    # -------------------------------------------------------------- internals
    def _judge(self, record: AxleDetection | VehicleRead) -> None:
        if self._clock_ns is None:
            return
        kind = "detection" if isinstance(record, AxleDetection) else "vehicle"
        lag_ns = self._clock_ns - record.stamp_ns
        if lag_ns > self.max_late_ns:
            self._stats["stale"] += 1
            raise RecordError(f"{kind}.stamp_ns", f"{lag_ns * 1e-9:.3f} s before the stream "
                              f"(more than {self.max_late_ns * 1e-9:g} s late)")
        if -lag_ns > self.max_jump_ns:
            self._stats["early"] += 1

    def _remember(self, record: AxleDetection | VehicleRead) -> None:
        if len(self._seen) == self._seen.maxlen:
            self._seen_set.discard(self._seen[0])
        self._seen.append(record)
        self._seen_set.add(record)

    def _push_block(self, block: SampleBlock) -> list[StreamItem]:
        clock = self._clock_ns
        if self._jump is not None:
            jumped, self._jump = self._jump, None
            if _continues(block, jumped):
                self._stats["block_jumps"] += 1
                out: list[StreamItem] = []
                if clock is not None and jumped.stamp_ns < clock:
                    self._stats["restarts"] += 1
                    out += self.flush()  # what is held belongs to the old stream
                    out.append(StreamRestart(jumped.stamp_ns))
                    self._clock_ns = None
                    self._seen.clear()  # a replay repeats the old stream's inputs
                    self._seen_set.clear()
                out += self._accept(jumped)
                return out + self._accept(block)
            self._stats["block_outliers"] += 1
        if clock is not None and not (
                clock - self.max_late_ns <= block.stamp_ns <= clock + self.max_jump_ns):
            self._jump = block
            return []
        return self._accept(block)

    def _accept(self, block: SampleBlock) -> list[StreamItem]:
        end = block.end_ns
        out = self._release(end)
        out.append(block)
        self._clock_ns = end if self._clock_ns is None else max(self._clock_ns, end)
        self._stats["released"] += 1
        return out

    def _release(self, before_ns: int) -> list[StreamItem]:
        out: list[StreamItem] = []
        while self._heap and self._heap[0][0] < before_ns:
            out.append(self._pop())
        return out

    def _pop(self) -> AxleDetection | VehicleRead:
        self._stats["released"] += 1
        return heapq.heappop(self._heap)[2]


def _continues(block: SampleBlock, previous: SampleBlock) -> bool:
    """Whether ``block`` starts where ``previous`` ends (to half a sample)."""
    return abs(block.stamp_ns - previous.end_ns) * block.rate_hz <= 0.5e9
