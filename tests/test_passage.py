from dataclasses import dataclass

import numpy as np
import pytest

from wim_estimator.passage import PassageBuffer, passage_kinematics
from wim_model.simulate import Motion
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import ChannelInfo, SampleBlock, SiteInfo, VehicleRead
from wim_sim.detectors import axle_counter

HEADS = {"entry": -10.0, "exit": 15.4}
WAGON = (1.62, 3.42, 8.62, 10.42)
PAPER8 = np.concatenate([WAGON, np.array(WAGON) + 12.04])
V = 20.0


def make_site(rate_hz=1000.0, heads=HEADS, rfid_x_m=-20.0):
    chans = tuple(ChannelInfo(name=f"lc_l_{i:02d}", x_m=0.6 * i) for i in range(10))
    return SiteInfo(site_id="t", channels=chans, sample_rate_hz=rate_hz,
                    counter_heads_x_m=dict(heads), rfid_x_m=rfid_x_m)


@dataclass(frozen=True)
class Train:
    t_start_s: float  # when the front buffer is at x = -30 m
    accel_mps2: float = 0.0
    offsets_m: tuple = tuple(PAPER8)
    rfid: bool = False
    rfid_vehicles: int | None = None  # default: every vehicle is read
    name: str = "a"

    def detections(self, heads=HEADS):
        m = Motion(speed_mps=V, accel_mps2=self.accel_mps2, x_front0_m=-30.0)
        return axle_counter(self.offsets_m, m, heads, jitter_s=0.0,
                            rng=np.random.default_rng(0), start_ns=round(self.t_start_s * 1e9))

    def reads(self, rfid_x_m):
        """One read per vehicle as its front buffer passes the reader."""
        if not self.rfid:
            return []
        n = len(self.offsets_m) // 4 if self.rfid_vehicles is None else self.rfid_vehicles
        return [VehicleRead(stamp_ns=round(self.time_at_s(rfid_x_m, 12.04 * k) * 1e9),
                            vehicle_id=f"{self.name}{k}", vehicle_type="Shimmns", position=k,
                            length_m=12.04, axle_offsets_m=WAGON, speed_mps=V)
                for k in range(n)]

    def time_at_s(self, x_m, offset_m):
        d = x_m + offset_m + 30.0
        a = self.accel_mps2
        return self.t_start_s + (d / V if a == 0 else (-V + np.sqrt(V * V + 2 * a * d)) / a)


def ramp_block(site, k0, n):
    """Block of samples whose value is the global sample index (channel j adds 1e6 j)."""
    rate = site.sample_rate_hz
    data = np.arange(k0, k0 + n, dtype=float)[None, :] + 1e6 * np.arange(10)[:, None]
    return SampleBlock(stamp_ns=round(k0 * 1e9 / rate), rate_hz=rate,
                       channels=site.channel_names, data=data)


def run(site, trains, duration_s, block_n=100, *, drop=(), swap=(), drop_det=lambda d: False,
        buf=None, flush=True, **kwargs):
    """Feed blocks, detections and reads in time order, polling after each block."""
    buf = buf or PassageBuffer(site, **kwargs)
    events = [(d.stamp_ns, 1, d) for t in trains for d in t.detections(site.counter_heads_x_m)
              if not drop_det(d)]
    events += [(r.stamp_ns, 2, r) for t in trains for r in t.reads(site.rfid_x_m)]
    events.sort(key=lambda e: (e[0], e[1]))
    n_total = round(duration_s * site.sample_rate_hz)
    blocks = [ramp_block(site, k, min(block_n, n_total - k)) for k in range(0, n_total, block_n)]
    for i, j in swap:
        blocks[i], blocks[j] = blocks[j], blocks[i]
    out, polled_at = [], []
    ei = 0
    for b_index, b in enumerate(blocks):
        if b_index not in drop:
            buf.add_block(b)
        while ei < len(events) and events[ei][0] < b.end_ns:
            _, kind, rec = events[ei]
            (buf.add_detection if kind == 1 else buf.add_vehicle_read)(rec)
            ei += 1
        got = buf.poll(b.end_ns)
        out += got
        polled_at += [b.end_ns] * len(got)
    tail = buf.flush() if flush else []
    return out + tail, polled_at + [None] * len(tail), buf


def check_ramp(site, p):
    """The passage's samples are exactly the stream's, at the right times."""
    k0 = round(p.t0_ns * site.sample_rate_hz / 1e9)
    expect = np.arange(k0, k0 + p.n_samples)[None, :] + 1e6 * np.arange(10)[:, None]
    got = np.where(p.covered[None, :], p.data, expect)
    np.testing.assert_array_equal(got, expect)


def test_single_train_window_covers_the_influence_zone():
    site = make_site()
    train = Train(t_start_s=2.0)
    out, _, buf = run(site, [train], 8.0, influence_m=4.0, margin_s=0.25, pre_roll_s=0.5)
    assert len(out) == 1
    p = out[0]
    assert p.flags == ()
    assert p.n_axles_counted("entry") == p.n_axles_counted("exit") == 8
    first_in = train.time_at_s(-4.0, PAPER8[0])
    last_out = train.time_at_s(5.4 + 4.0, PAPER8[-1])
    assert p.t0_ns * 1e-9 <= first_in - 0.5
    assert p.t0_ns * 1e-9 + p.n_samples / site.sample_rate_hz >= last_out + 0.25 - 1e-3
    assert p.passage_id == f"t-{p.detections['entry'][0].stamp_ns}"
    assert p.n_missing_samples == 0
    check_ramp(site, p)
    assert buf.stats.passages_emitted == 1 and buf.stats.detections_stray == 0


def test_two_back_to_back_trains_do_not_mix():
    site = make_site()
    first = Train(t_start_s=1.0)
    # the second front reaches the entry head 0.3 s after the first train's last exit,
    # less than the pre-roll (0.5 s)
    t_clear = first.time_at_s(15.4, PAPER8[-1])
    second = Train(t_start_s=t_clear + 0.3 - (20.0 + PAPER8[0]) / V)
    out, _, _ = run(site, [first, second], 12.0)
    assert len(out) == 2
    for p, train in zip(out, (first, second), strict=True):
        assert p.flags == ()
        stamps = {d.stamp_ns for d in p.all_detections()}
        assert stamps == {d.stamp_ns for d in train.detections()}
        check_ramp(site, p)
    # the windows overlap in time, each passage has its own copy
    assert out[1].t0_ns < out[0].t0_ns + out[0].n_samples * 1e6
    out[0].data[:] = -1.0
    check_ramp(site, out[1])


def test_back_to_back_trains_keep_their_own_rfid_reads():
    """The reader is upstream of the entry head: the second train's reads arrive while
    the first passage is still open."""
    site = make_site(rfid_x_m=-20.0)
    first = Train(t_start_s=1.0, rfid=True, name="a")
    t_clear = first.time_at_s(15.4, PAPER8[-1])
    second = Train(t_start_s=t_clear + 0.3 - (20.0 + PAPER8[0]) / V, rfid=True, name="b")
    assert second.reads(-20.0)[0].stamp_ns < t_clear * 1e9
    out, _, buf = run(site, [first, second], 12.0)
    assert [[r.vehicle_id for r in p.vehicle_reads] for p in out] == [["a0", "a1"], ["b0", "b1"]]
    assert all(p.flags == () for p in out)
    assert buf.stats.reads_dropped == 0


def test_a_train_standing_longer_than_max_stop_times_out():
    site = make_site()
    # v0 = 20 m/s, a = -5 m/s^2: stops after 40 m with its front at +10 m, on the section
    # (the RFID offsets let the entry head's detections alone show it braking to a stand)
    train = Train(t_start_s=1.0, accel_mps2=-5.0, rfid=True)
    out, polled_at, _ = run(site, [train], 12.0, timeout_s=1.0, max_stop_s=3.0)
    assert len(out) == 1
    p = out[0]
    assert {"timeout", "axle_count_mismatch"} <= set(p.flags)
    last_det = max(d.stamp_ns for d in p.all_detections())
    assert polled_at[0] >= last_det + 3e9
    assert polled_at[0] <= last_det + 3e9 + 0.2e9  # closed at the first poll after max_stop_s


def test_a_standing_train_is_waited_for_beyond_the_timeout():
    site = make_site()
    out, _, buf = run(site, [Train(t_start_s=1.0, accel_mps2=-5.0, rfid=True)], 12.0,
                      timeout_s=1.0, max_stop_s=30.0, flush=False)
    assert out == [] and buf.pending()  # still held, 10 s after it stopped


def test_missing_exit_detections_close_by_timeout_with_a_flag():
    site = make_site()
    out, _, _ = run(site, [Train(t_start_s=1.0)], 12.0, timeout_s=2.0,
                    drop_det=lambda d: d.head == "exit" and d.axle_index == 7)
    assert len(out) == 1
    assert {"timeout", "axle_count_mismatch"} <= set(out[0].flags)
    assert out[0].n_axles_counted("exit") == 7


def test_with_rfid_the_passage_closes_before_the_exit_head_sees_the_last_axle():
    site = make_site()
    train = Train(t_start_s=1.0, rfid=True)
    out, polled_at, buf = run(site, [train], 8.0, margin_s=0.1)
    assert len(out) == 1
    p = out[0]
    last_exit = train.time_at_s(15.4, PAPER8[-1])
    last_out = train.time_at_s(9.4, PAPER8[-1])
    assert polled_at[0] * 1e-9 < last_exit
    assert polled_at[0] * 1e-9 <= last_out + 0.1 + 0.1  # within one block of the decided end
    assert len(p.vehicle_reads) == 2
    np.testing.assert_allclose(p.layout().offsets_m, PAPER8)
    kin = passage_kinematics(p, site)
    assert kin.offsets_source == "rfid"
    assert kin.section_speed_mps == pytest.approx(V, abs=1e-6)
    # the exit detections that came after the hand-over were not taken for another train
    assert buf.stats.detections_stray == 8 - p.n_axles_counted("exit")


def test_rfid_that_lists_too_few_axles_does_not_split_the_train():
    site = make_site()
    train = Train(t_start_s=1.0, rfid=True, rfid_vehicles=2,
                  offsets_m=tuple(PAPER8) + tuple(PAPER8[:4] + 24.08))
    out, _, _ = run(site, [train], 9.0)
    assert len(out) == 1
    assert out[0].n_axles_counted("entry") == 12
    assert "rfid_axle_count_mismatch" in out[0].flags


def test_out_of_order_blocks_are_put_in_place_and_gaps_are_nan():
    site = make_site()
    train = Train(t_start_s=1.0)
    ref, _, _ = run(site, [train], 8.0)
    shuffled, _, buf = run(site, [train], 8.0, swap=[(20, 21), (30, 32)])
    assert buf.stats.blocks_out_of_order >= 2
    np.testing.assert_array_equal(shuffled[0].data, ref[0].data)
    assert shuffled[0].flags == ()

    k_drop = 25  # a block inside the window
    gappy, _, buf = run(site, [train], 8.0, drop={k_drop})
    p = gappy[0]
    assert "samples_missing" in p.flags
    assert p.n_missing_samples == 100
    assert buf.stats.gaps == 1 and buf.stats.gap_samples == 100
    missing = np.nonzero(~p.covered)[0]
    k0 = round(p.t0_ns * 1e-6)
    assert missing[0] + k0 == k_drop * 100 and np.all(np.diff(missing) == 1)
    assert np.all(np.isnan(p.data[:, missing]))
    check_ramp(site, p)


@pytest.mark.parametrize(("rate_hz", "block_n"), [(733.0, 37), (2000.0, 1000), (500.0, 1)])
def test_any_block_size_and_rate_give_the_same_passage(rate_hz, block_n):
    site = make_site(rate_hz)
    train = Train(t_start_s=1.0)
    ref, _, _ = run(site, [train], 7.0, block_n=64)
    out, _, _ = run(site, [train], 7.0, block_n=block_n)
    assert len(out) == len(ref) == 1
    assert out[0].t0_ns == ref[0].t0_ns
    np.testing.assert_array_equal(out[0].data, ref[0].data)
    check_ramp(site, out[0])


def test_bad_blocks_are_rejected_with_the_field_and_counted():
    site = make_site()
    buf = PassageBuffer(site)
    good = ramp_block(site, 0, 10)
    with pytest.raises(RecordError, match=r"block\.channels") as err:
        buf.add_block(SampleBlock(stamp_ns=0, rate_hz=1000.0, channels=("a",),
                                  data=np.zeros((1, 10))))
    assert err.value.field == "block.channels"
    with pytest.raises(RecordError) as err:
        buf.add_block(SampleBlock(stamp_ns=0, rate_hz=999.0, channels=good.channels,
                                  data=good.data))
    assert err.value.field == "block.rate_hz"
    assert buf.stats.blocks_rejected == 2 and "rate_hz" in buf.stats.last_rejection
    # channels in another order are put in the site's order
    rev = SampleBlock(stamp_ns=0, rate_hz=1000.0, channels=good.channels[::-1],
                      data=good.data[::-1])
    buf.add_block(rev)
    assert buf.stats.blocks_accepted == 1
    out, _, _ = run(site, [Train(t_start_s=1.0)], 7.0, buf=buf)
    assert len(out) == 1


def test_memory_stays_bounded_without_trains():
    site = make_site()
    buf = PassageBuffer(site, pre_roll_s=0.5, data_wait_s=1.0)
    for k in range(0, 600_000, 100):  # 10 minutes of idle stream
        buf.add_block(ramp_block(site, k, 100))
        buf.poll()
    # pre-roll + data_wait (+ one block) of history
    assert buf.n_buffered_samples <= 1600


def test_a_simulated_paper8_passage_is_cut_and_placed():
    """The simulator's own stream: one passage, every axle placed where the physics had it."""
    from wim_sim.run import iter_blocks, run_scenario
    from wim_sim.scenario import load_scenario

    sim = run_scenario(load_scenario("paper-8"))
    buf = PassageBuffer(sim.site)
    dets = sorted([*sim.detections, *sim.vehicle_reads], key=lambda r: r.stamp_ns)
    out = []
    for block in iter_blocks(sim, 50):
        buf.add_block(block)
        while dets and dets[0].stamp_ns < block.end_ns:
            rec = dets.pop(0)
            (buf.add_detection if hasattr(rec, "head") else buf.add_vehicle_read)(rec)
        out += buf.poll()
    out += buf.flush()
    assert len(out) == 1
    p = out[0]
    assert p.flags == () and p.n_axles_counted("entry") == 8
    kin = passage_kinematics(p, sim.site)
    assert kin.offsets_source == "rfid"
    assert kin.section_speed_mps == pytest.approx(sim.truth.speed_mps, abs=0.01)
    k0 = round((p.t0_ns - sim.start_ns) * sim.site.sample_rate_hz * 1e-9)
    truth_x = sim.axle_x_m[:, k0:k0 + p.n_samples]
    assert truth_x.shape[1] == p.n_samples  # the window lies inside the simulated record
    # counter jitter 0.1 ms at 20 m/s: millimetres
    np.testing.assert_allclose(kin.x_m(p.t_s()), truth_x, atol=5e-3)
    np.testing.assert_array_equal(p.data, sim.samples[:, k0:k0 + p.n_samples])


def test_a_repeated_block_is_dropped_as_a_duplicate():
    site = make_site()
    buf = PassageBuffer(site)
    for k in range(0, 1000, 100):
        buf.add_block(ramp_block(site, k, 100))
    before = buf.n_buffered_samples
    buf.add_block(ramp_block(site, 900, 100))
    buf.add_block(ramp_block(site, 850, 100))
    assert buf.stats.blocks_duplicate == 2 and buf.n_buffered_samples == before
    assert buf.stats.clock_jumps == 0


def test_an_axle_0_detection_delivered_late_does_not_split_its_train():
    # the soak's fault: the entry head's axle 0 delivered after axles 1 and 2 (it was
    # read as "the counter restarted its count" and cut the train in two)
    site = make_site()
    train = Train(t_start_s=1.0, rfid=True)
    dets = sorted(train.detections(), key=lambda d: d.stamp_ns)
    first = next(d for d in dets if d.head == "entry" and d.axle_index == 0)
    rest = [d for d in dets if d is not first]
    late = [*rest[:2], first, *rest[2:]]  # axle 0 after axles 1 and 2 of the entry head
    buf = PassageBuffer(site)
    for k in range(0, 8000, 100):
        buf.add_block(ramp_block(site, k, 100))
    for d in late:
        buf.add_detection(d)
    for r in train.reads(site.rfid_x_m):
        buf.add_vehicle_read(r)
    (p,) = buf.poll() + buf.flush()  # one passage, the whole train
    assert p.n_axles_counted("entry") == 8 and p.n_axles_counted("exit") == 8
    assert not {"partial_train", "axle_count_mismatch", "timeout"} & set(p.flags)


def test_a_clock_running_ahead_of_stalled_blocks_waits_for_them():
    """Under a fast /clock the stream stalls after the train has passed the heads: the
    clock's extrapolation (``timeouts=False``) must not hand the passage over with its
    samples missing; the blocks that come after the stall complete it."""
    site = make_site()
    buf = PassageBuffer(site, data_wait_s=1.0)
    events = sorted([(d.stamp_ns, d) for d in Train(t_start_s=1.0).detections(
        site.counter_heads_x_m)], key=lambda e: e[0])
    blocks = [ramp_block(site, k, 100) for k in range(0, 8000, 100)]
    stall = 30  # blocks from 3.0 s on come only after every detection
    for b in blocks[:stall]:
        buf.add_block(b)
    for _, det in events:
        buf.add_detection(det)
    assert buf.pending() and buf.poll() == []
    clock_ns = blocks[-1].end_ns + 60 * 10**9  # a minute of /clock ahead of the data
    assert buf.poll(clock_ns, timeouts=False) == []
    for b in blocks[stall:]:
        buf.add_block(b)
    (p,) = buf.poll(clock_ns, timeouts=False)
    assert p.n_missing_samples == 0 and "samples_missing" not in p.flags
    check_ramp(site, p)


def test_a_stream_that_stopped_for_good_hands_its_passage_over_flagged():
    """The same stall with the wall-time verdict (``timeouts=True``: blocks quiet for
    the node's timeout): the passage goes with its samples missing, flagged."""
    site = make_site()
    buf = PassageBuffer(site, data_wait_s=1.0)
    for b in (ramp_block(site, k, 100) for k in range(0, 3000, 100)):
        buf.add_block(b)
    for det in sorted(Train(t_start_s=1.0).detections(site.counter_heads_x_m),
                      key=lambda d: d.stamp_ns):
        buf.add_detection(det)
    (p,) = buf.poll(60 * 10**9, timeouts=True)
    assert "samples_missing" in p.flags and p.n_missing_samples > 0
