"""The stream's time when its inputs stop: the node's clock minus the lag its inputs had.

The estimator node polls its passage buffer on its own clock (``/clock`` under
``use_sim_time``, else the wall) once the blocks have stopped, so that the last
train closes when the data stop. The clock and the data do not travel together:

- the conditioned blocks come one hop later than the detections and the RFID reads;
- ``/clock`` is a keep-last topic, fresh the moment a node that did not run (a
  loaded machine: a relay, the conditioning or the estimator itself starved for a
  few seconds) wakes up, while the blocks and detections queued meanwhile are still
  to be read, seconds of stream behind it.

Read the clock as the stream's time and a slow train whose detections are drained
from such a backlog looks quiet for longer than ``timeout_s``: it closes with
``timeout`` on every poll, axle by axle, one train reported as several pieces
(`wim-bench soak`, 1000 trains at a load of 15, once). So:

- **now** is the clock minus the largest lag the latest inputs showed, the lag of an
  input being the clock at its arrival minus its stream time: a backlog of
  detections holds *now* back as a late block does (`StreamClock.now_ns`);
- the clock may declare a train gone (passage timeouts, the data wait) only when no
  input at all, blocks, detections or reads, has come for ``timeout_s`` of wall time
  (`StreamClock.quiet_s`), and the node acts on the clock only on a poll that comes
  on time (`StreamClock.tick`: a poll much later than its period says the node
  itself did not run, and its queues hold what it has not read yet).

`StreamClock.poll` is the decision the node makes on its timer; it is pure (the
wall time and the clock are arguments), so tests drive it with a synthetic stream.

Example
-------
>>> c = StreamClock(wall_s=0.0)
>>> c.saw(block=True, stream_ns=10_000_000_000, clock_ns=10_300_000_000, wall_s=0.0)
>>> c.now_ns(11_300_000_000)  # 1 s of clock later: the stream is 0.3 s behind it
11000000000
>>> c.saw(block=False, stream_ns=12_000_000_000, clock_ns=40_000_000_000, wall_s=2.0)
>>> c.now_ns(41_000_000_000)  # a detection 28 s behind the clock: so is the stream
13000000000
>>> c.quiet_s(3.0), c.blocks_idle(3.0, idle_s=1.0)
(1.0, True)
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["ClockPoll", "StreamClock"]


class ClockPoll(NamedTuple):
    """What a timer poll may do: release held inputs up to ``now_ns`` (less the node's
    hold) and poll the passage buffer at ``now_ns``, with its timeouts or not."""

    now_ns: int
    timeouts: bool


class StreamClock:
    """What the node knows of its inputs' timing, for polling on its clock.

    Parameters
    ----------
    wall_s : wall time (s, monotonic) at the start: nothing has come yet.
    starved_s : a poll this much later than the previous one (wall s) comes from a
        node that did not run; `tick` says so.
    """

    def __init__(self, *, wall_s: float, starved_s: float = 0.5) -> None:
        self.starved_s = float(starved_s)
        self._lag_block_ns: int | None = None
        self._lag_event_ns: int | None = None
        self._block_wall_s = self._input_wall_s = self._tick_wall_s = float(wall_s)

    @property
    def has_blocks(self) -> bool:
        """Whether any block has come."""
        return self._lag_block_ns is not None

    def saw(self, *, block: bool, stream_ns: int, clock_ns: int, wall_s: float) -> None:
        """An input came: a block (``stream_ns`` its end) or a detection or read (its stamp),
        at node clock ``clock_ns`` and wall time ``wall_s``."""
        lag = int(clock_ns) - int(stream_ns)
        if block:
            self._lag_block_ns, self._block_wall_s = lag, wall_s
        else:
            self._lag_event_ns = lag
        self._input_wall_s = wall_s

    def now_ns(self, clock_ns: int) -> int | None:
        """The stream's time at node clock ``clock_ns``: the clock minus the larger of the
        latest block's and the latest detection's or read's lag (never ahead of the
        clock); None before any input."""
        lags = [lag for lag in (self._lag_block_ns, self._lag_event_ns) if lag is not None]
        if not lags:
            return None
        return int(clock_ns) - max(0, *lags)

    def blocks_idle(self, wall_s: float, *, idle_s: float) -> bool:
        """No block for ``idle_s`` of wall time."""
        return wall_s - self._block_wall_s >= idle_s

    def quiet_s(self, wall_s: float) -> float:
        """Wall time since the latest input of any kind (s)."""
        return wall_s - self._input_wall_s

    def tick(self, wall_s: float) -> bool:
        """A poll at ``wall_s``: True when it comes within ``starved_s`` of the previous."""
        on_time = wall_s - self._tick_wall_s <= self.starved_s
        self._tick_wall_s = wall_s
        return on_time

    def poll(self, clock_ns: int, wall_s: float, *, idle_s: float,
             timeout_s: float) -> ClockPoll | None:
        """The node's timer poll at node clock ``clock_ns`` and wall ``wall_s``: None when
        it must not act (no block yet: the chain is not streaming, and what it holds waits
        for the blocks of its time; blocks came within ``idle_s`` of wall time; or the poll
        itself is late); else the stream's time to poll the buffer at, with its
        timeouts when nothing has come for ``timeout_s`` of wall time."""
        on_time = self.tick(wall_s)
        now = self.now_ns(clock_ns)
        if not (on_time and now is not None and self.has_blocks
                and self.blocks_idle(wall_s, idle_s=idle_s)):
            return None
        return ClockPoll(now, self.quiet_s(wall_s) >= timeout_s)
