"""The stream sequencer: inputs in stream-time order whatever the transport did, and
its judgement of late, early, duplicated and jumped stamps (its rules, tested once)."""

import heapq

import numpy as np
import pytest

from test_passage import Train, check_ramp, make_site, ramp_block
from wim_estimator.passage import PassageBuffer
from wim_estimator.sequencer import StreamSequencer, stream_time_ns
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import AxleDetection, SampleBlock

SITE = make_site()


def blocks(k_from, k_to, n=100):
    return [ramp_block(SITE, k, n) for k in range(k_from, k_to, n)]


def feed(seq, records):
    out = []
    for r in records:
        out += seq.push(r)
    return out


def test_early_detections_come_out_just_before_the_block_that_passes_their_stamp():
    bs = blocks(0, 3000)
    dets = Train(t_start_s=0.2).detections()
    # transport: every detection arrives 0.25 s (2.5 blocks) before the block of its time
    arrival = sorted([*((b.stamp_ns, 1, b) for b in bs), *((d.stamp_ns - 250_000_000, 0, d)
                                                             for d in dets)],
                     key=lambda a: (a[0], a[1]))
    seq = StreamSequencer()
    out = feed(seq, [r for _, _, r in arrival]) + seq.flush()
    # the canonical order: by stream time, a block at its end, at a tie the block first
    assert out == list(heapq.merge(bs, dets, key=stream_time_ns))


def test_late_detections_go_out_at_once_and_stale_ones_are_refused_not_taken_for_a_restart():
    seq = StreamSequencer(max_late_s=2.0)
    feed(seq, blocks(0, 10000))  # the stream is at 10 s
    late = AxleDetection(stamp_ns=9_000_000_000, head="entry", axle_index=0)
    assert seq.push(late) == [late]
    with pytest.raises(RecordError, match=r"detection\.stamp_ns"):
        seq.push(AxleDetection(stamp_ns=0, head="entry", axle_index=0))  # 10 s old
    assert seq.stats.stale == 1 and seq.stats.restarts == 0
    assert seq.push(ramp_block(SITE, 10000, 100))[-1].stamp_ns == 10_000_000_000


def test_a_detection_far_ahead_is_held_and_holds_nothing_back():
    seq = StreamSequencer(max_jump_s=5.0)
    feed(seq, blocks(0, 1000))
    wild = AxleDetection(stamp_ns=3600_000_000_000, head="entry", axle_index=0)
    assert seq.push(wild) == []  # after a gap the next train's detections come first
    near = AxleDetection(stamp_ns=1_050_000_000, head="entry", axle_index=0)
    assert seq.push(near) == []  # held: its block has not come yet
    out = seq.push(ramp_block(SITE, 1000, 100))
    assert out[0] == near and isinstance(out[1], SampleBlock)
    assert seq.stats.early == 1 and seq.stats.held == 1
    assert seq.flush() == [wild]


def test_a_repeated_detection_or_read_is_dropped():
    seq = StreamSequencer()
    feed(seq, blocks(0, 1000))
    d = AxleDetection(stamp_ns=500_000_000, head="exit", axle_index=3)
    assert seq.push(d) == [d]
    assert seq.push(AxleDetection(stamp_ns=500_000_000, head="exit", axle_index=3)) == []
    assert seq.stats.duplicate == 1


def test_a_block_stamped_an_hour_ahead_is_an_outlier_and_the_stream_goes_on():
    seq = StreamSequencer()
    feed(seq, blocks(0, 1000))
    wild = SampleBlock(stamp_ns=3600_000_000_000, rate_hz=SITE.sample_rate_hz,
                       channels=SITE.channel_names, data=np.zeros((10, 100)))
    assert seq.push(wild) == []
    nxt = ramp_block(SITE, 1000, 100)
    assert seq.push(nxt) == [nxt]
    assert seq.stats.block_outliers == 1 and seq.clock_ns == nxt.end_ns


def test_an_outage_confirmed_by_the_next_block_is_a_gap_not_an_outlier():
    seq = StreamSequencer(max_jump_s=5.0)
    feed(seq, blocks(0, 1000))
    after = blocks(61000, 61200)  # a minute later, two contiguous blocks
    assert seq.push(after[0]) == []
    assert seq.push(after[1]) == after
    assert seq.stats.block_jumps == 1 and seq.stats.restarts == 0


def test_a_block_resent_late_is_a_duplicate_for_the_buffer_not_a_restart():
    seq, buf = StreamSequencer(), PassageBuffer(SITE)
    for b in blocks(0, 3000):
        for item in seq.push(b):
            buf.add(item)
    for item in seq.push(ramp_block(SITE, 1400, 100)):  # re-sent 1.5 s late
        buf.add(item)
    assert seq.stats.restarts == 0 and buf.stats.blocks_duplicate == 1


def test_the_hold_is_bounded_oldest_out_first():
    seq = StreamSequencer(max_held=3)
    dets = [AxleDetection(stamp_ns=10 + i, head="entry", axle_index=i) for i in range(5)]
    out = feed(seq, reversed(dets))  # no block yet: nothing passes by itself
    assert out == [dets[1], dets[0]] and seq.stats.forced == 2
    assert seq.release_until(14) == [dets[2], dets[3]] and seq.stats.held == 1


def test_a_clock_that_goes_back_hands_over_what_is_pending_and_starts_afresh():
    seq, buf = StreamSequencer(max_late_s=2.0), PassageBuffer(SITE)
    train = Train(t_start_s=1.0)
    dets = train.detections()
    out = []
    # the stream stops in the middle of the train...
    first = heapq.merge(blocks(0, 2500), [d for d in dets if d.stamp_ns < 2_500_000_000],
                        key=stream_time_ns)
    # ...and the simulator restarts at t = 0
    again = heapq.merge(blocks(0, 8000), dets, key=stream_time_ns)
    for r in [*first, *again]:
        for item in seq.push(r):
            buf.add(item)
        out += buf.poll()
    for item in seq.flush():
        buf.add(item)
    out += buf.flush()
    assert seq.stats.restarts == 1 and buf.stats.clock_jumps == 1
    assert len(out) == 2
    assert out[0].flags == ("axle_count_mismatch", "clock_jump")
    assert out[1].flags == () and out[1].n_axles_counted("exit") == 8
    check_ramp(SITE, out[1])

