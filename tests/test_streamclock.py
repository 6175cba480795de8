"""The stream's time on the node's clock: a backlog behind a running ``/clock`` splits
no train. The node's timer poll and input handling are replayed here with the pure
parts it is made of (sequencer, passage buffer, `StreamClock`) on a synthetic wall
and clock, in the pattern that split one train in four in a 1000-train soak."""

from test_passage import Train, check_ramp, make_site, ramp_block
from wim_estimator.passage import PassageBuffer
from wim_estimator.sequencer import StreamSequencer, stream_time_ns
from wim_estimator.streamclock import StreamClock
from wim_msgs_py.records import SampleBlock

S = 10**9
SPEEDUP = 10.0  # the simulator's /clock runs at 10x the wall
POLL_S, IDLE_S, HOLD_S = 0.05, 1.0, 0.5


def test_now_is_the_clock_less_the_larger_lag_and_never_ahead_of_it():
    c = StreamClock(wall_s=0.0)
    assert c.now_ns(5 * S) is None and not c.has_blocks
    c.saw(block=True, stream_ns=10 * S, clock_ns=10 * S + 300_000_000, wall_s=0.1)
    assert c.now_ns(20 * S) == 20 * S - 300_000_000
    c.saw(block=False, stream_ns=11 * S, clock_ns=41 * S, wall_s=0.2)  # a backlog
    assert c.now_ns(42 * S) == 12 * S
    c.saw(block=False, stream_ns=50 * S, clock_ns=45 * S, wall_s=0.3)  # stamped ahead
    assert c.now_ns(46 * S) == 46 * S - 300_000_000  # the block's lag rules again
    c.saw(block=True, stream_ns=47 * S, clock_ns=46 * S, wall_s=0.4)
    assert c.now_ns(48 * S) == 48 * S  # both ahead: the clock, not beyond it


def test_blocks_idle_counts_blocks_and_quiet_counts_every_input():
    c = StreamClock(wall_s=0.0)
    c.saw(block=True, stream_ns=0, clock_ns=0, wall_s=1.0)
    c.saw(block=False, stream_ns=0, clock_ns=0, wall_s=3.0)
    assert c.blocks_idle(2.5, idle_s=1.0) and not c.blocks_idle(1.5, idle_s=1.0)
    assert c.quiet_s(4.0) == 1.0


def test_a_late_poll_does_not_act_and_the_next_on_time_one_does():
    c = StreamClock(wall_s=0.0, starved_s=0.5)
    c.saw(block=True, stream_ns=0, clock_ns=0, wall_s=0.0)
    assert c.poll(100 * S, 12.0, idle_s=IDLE_S, timeout_s=10.0) is None  # 12 s late
    poll = c.poll(101 * S, 12.05, idle_s=IDLE_S, timeout_s=10.0)
    assert poll is not None and poll.timeouts and poll.now_ns == 101 * S


def test_no_poll_before_the_first_block_nor_while_blocks_flow():
    c = StreamClock(wall_s=0.0)
    c.saw(block=False, stream_ns=1 * S, clock_ns=1 * S, wall_s=0.01)
    assert c.poll(2 * S, 0.05, idle_s=IDLE_S, timeout_s=10.0) is None  # no block yet
    c.saw(block=True, stream_ns=2 * S, clock_ns=2 * S, wall_s=0.06)
    assert c.poll(3 * S, 0.1, idle_s=IDLE_S, timeout_s=10.0) is None  # blocks flowing
    assert c.poll(13 * S, 1.1, idle_s=IDLE_S, timeout_s=10.0) is None  # late poll
    assert c.poll(14 * S, 1.15, idle_s=IDLE_S, timeout_s=10.0) == (14 * S, False)


class Node:
    """The estimator node's input and timer paths, on a synthetic wall and clock."""

    def __init__(self, site) -> None:
        self.seq, self.buf = StreamSequencer(), PassageBuffer(site)
        self.clock = StreamClock(wall_s=0.0)
        self.out: list = []

    def feed(self, items) -> None:
        for item in items:
            self.buf.add(item)
        self.out += self.buf.poll()

    def input(self, record, clock_ns: int, wall_s: float) -> None:
        items = self.seq.push(record)
        self.clock.saw(block=isinstance(record, SampleBlock), stream_ns=stream_time_ns(record),
                       clock_ns=clock_ns, wall_s=wall_s)
        self.feed(items)

    def timer(self, clock_ns: int, wall_s: float) -> None:
        poll = self.clock.poll(clock_ns, wall_s, idle_s=IDLE_S, timeout_s=self.buf.timeout_s)
        if poll is not None:
            self.feed(self.seq.release_until(poll.now_ns - round(HOLD_S * S)))
            self.out += self.buf.poll(poll.now_ns, timeouts=poll.timeouts)


def _backlogged_train(*, node_starved: bool):
    """Blocks up to 1.5 s of stream on time; then nothing reaches the node for 12 s of
    wall (the clock runs 120 s ahead: a relay or the node itself starved); then the
    train's detections, drained one every 20 ms, then its blocks. With
    ``node_starved`` the timer does not run during the 12 s either (its first poll
    after them comes late)."""
    site = make_site()
    node = Node(site)
    blocks = [ramp_block(site, k, 100) for k in range(0, 8000, 100)]
    dets = sorted(Train(t_start_s=1.0).detections(site.counter_heads_x_m),
                  key=lambda d: d.stamp_ns)
    wall, next_tick = 0.0, POLL_S

    def clock_ns() -> int:
        return round(1.5 * S + SPEEDUP * max(0.0, wall - 0.15) * S)

    def advance(dt_s: float, *, timer: bool = True) -> None:
        """Let ``dt_s`` of wall pass, the timer firing every POLL_S of it."""
        nonlocal wall, next_tick
        end = wall + dt_s
        while timer and next_tick <= end:
            wall = next_tick
            node.timer(clock_ns(), wall)
            next_tick += POLL_S
        wall = end
        next_tick = max(next_tick, wall)

    for b in blocks[:15]:  # 1.5 s of stream in 0.15 s of wall, lag 0
        advance(0.01)
        node.input(b, b.end_ns, wall)
    advance(12.0, timer=not node_starved)
    assert clock_ns() - dets[-1].stamp_ns > 100 * S  # the clock is far ahead of them
    for d in dets:
        advance(0.02)
        node.input(d, clock_ns(), wall)
    for b in blocks[15:]:
        advance(0.01)
        node.input(b, clock_ns(), wall)
    advance(3.0)
    return site, node


def test_a_train_drained_from_a_backlog_behind_the_clock_is_one_passage_with_its_samples():
    for starved in (False, True):
        site, node = _backlogged_train(node_starved=starved)
        (p,) = node.out
        assert "timeout" not in p.flags and "samples_missing" not in p.flags, starved
        assert p.n_axles_counted("entry") == p.n_axles_counted("exit") == 8
        check_ramp(site, p)


def test_a_stream_that_stops_for_good_still_times_out_on_the_clock():
    """The other side of the rule: the train's detections came, then nothing at all for
    longer than the timeout of wall time: the passage goes, flagged, not held forever."""
    site = make_site()
    node = Node(site)
    dets = sorted(Train(t_start_s=1.0).detections(site.counter_heads_x_m),
                  key=lambda d: d.stamp_ns)[:5]  # the exit head never speaks
    wall = 0.0
    for b in (ramp_block(site, k, 100) for k in range(0, 2500, 100)):
        wall += 0.01
        node.input(b, b.end_ns, wall)
    for d in dets:
        node.input(d, d.stamp_ns, wall)
    while wall < 14.0 and not node.out:
        wall += POLL_S
        node.timer(round(2.5 * S + SPEEDUP * wall * S), wall)
    (p,) = node.out
    assert "timeout" in p.flags and wall > 10.0
