"""The fault suite: each fault of the unattended-operation issue as a short test over DDS
with the real node processes. A node never dies on a message, a bad latched site does
not kill its restarts, inputs beyond their limits are refused and counted."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import wait_until
from std_msgs.msg import String
from test_nodes import SITE, _block, _counter

from wim_msgs_py import convert, jsoncodec, topics
from wim_msgs_py.records import AxleDetection, SampleBlock, SiteInfo, VehicleRead

EST = ["-m", "wim_estimator.estimator_node", "--ros-args", "-p", "diagnostics_period_s:=0.2"]
COND = ["-m", "wim_estimator.conditioning_node", "--ros-args", "-p", "diagnostics_period_s:=0.2"]
DEEP = "[" * 100_000 + "]" * 100_000  # a JSON document 100,000 deep


def _rejected(listener, prefix: str, since: int = 0) -> int:
    """Sum over the nodes of their rejection counters whose key starts with
    ``rejected.<prefix>``, in the /diagnostics messages from the ``since``-th on."""
    latest: dict[tuple[str, str], int] = {}
    for msg in listener.got(topics.DIAGNOSTICS.name)[since:]:
        for s in msg.status:
            for kv in s.values:
                if kv.key.startswith(f"rejected.{prefix}"):
                    latest[(s.name, kv.key)] = int(kv.value)
    return sum(latest.values())


def _diagnostics(listener) -> None:
    listener.subscribe(topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.msg_class(),
                       topics.DIAGNOSTICS.qos_profile())


def test_a_document_100000_deep_on_train_info_is_counted_and_the_estimator_goes_on(
        procs, listener):
    _diagnostics(listener)
    site = listener.publisher(topics.SITE.name, topics.SITE.msg_class(), topics.SITE.qos_profile())
    site.publish(convert.site_to_msg(SITE))
    info = listener.publisher(topics.TRAIN_INFO.name, String, topics.TRAIN_INFO.qos_profile())
    procs.start("est", EST)
    listener.wait_for_subscribers(topics.TRAIN_INFO.name, 1)
    info.publish(String(data=DEEP))
    nan_read = jsoncodec.to_json(VehicleRead(0, "v", "Shimmns", 0, 12.0, (1.0, 2.0), 20.0))
    info.publish(String(data=nan_read.replace("[1.0,2.0]", '["NaN"]')))  # schema-valid NaN
    info.publish(String(data=nan_read.replace("[1.0,2.0]", "[1.0,2.0]")))  # a good one
    wait_until(lambda: _rejected(listener, "vehicle") + _rejected(listener, "callback") >= 2,
               20, "the deep and the NaN documents counted")
    wait_until(lambda: _counter(listener, topics.DIAGNOSTICS.name, "vehicles_in") >= 1, 10,
               "the good read after them")
    assert procs.poll_alive("est")
    assert procs.stop("est") == 0


def test_a_latched_bad_site_kills_neither_node_nor_their_restarts(procs, listener):
    _diagnostics(listener)
    site = listener.publisher(topics.SITE.name, topics.SITE.msg_class(), topics.SITE.qos_profile())
    listener.subscribe(topics.CONDITIONING.name, topics.CONDITIONING.msg_class(),
                       topics.CONDITIONING.qos_profile())
    site.publish(String(data=DEEP))  # latched: every node that starts gets it
    for _ in range(2):
        since = len(listener.got(topics.DIAGNOSTICS.name))
        procs.start("est", EST)
        procs.start("cond", COND)
        wait_until(lambda n=since: _rejected(listener, "", n) >= 2, 30,
                   "both nodes counting the bad site")
        assert procs.poll_alive("est") and procs.poll_alive("cond")
        procs.kill("est")
        procs.kill("cond")
    since = len(listener.got(topics.DIAGNOSTICS.name))
    procs.start("cond", COND)
    wait_until(lambda: _rejected(listener, "", since) >= 1, 30,
               "the third start counting it")
    site.publish(convert.site_to_msg(SITE))  # and a good site is taken at once
    wait_until(lambda: len(listener.got(topics.CONDITIONING.name)) >= 1, 20,
               "the conditioning declaring its filter for the good site")
    assert procs.stop("cond") == 0


def test_a_site_that_changes_its_id_mid_stream_is_refused_and_alarmed(procs, listener):
    _diagnostics(listener)
    listener.subscribe(topics.ALARMS.name, topics.ALARMS.msg_class(), topics.ALARMS.qos_profile())
    site = listener.publisher(topics.SITE.name, topics.SITE.msg_class(), topics.SITE.qos_profile())
    site.publish(convert.site_to_msg(SITE))
    procs.start("est", EST)
    listener.wait_for_subscribers(topics.AXLE_COUNTER.name, 1)
    listener.wait_for_publishers(topics.ALARMS.name, 1)
    wait_until(lambda: any(s.name == f"wim/{SITE.site_id}/estimator"
                           for m in listener.got(topics.DIAGNOSTICS.name) for s in m.status),
               20, "the site taken")
    other = SiteInfo(site_id="another-site", channels=SITE.channels,
                     sample_rate_hz=SITE.sample_rate_hz, counter_heads_x_m=SITE.counter_heads_x_m)
    site.publish(convert.site_to_msg(other))
    wait_until(lambda: listener.got(topics.ALARMS.name), 20, "the site_changed alarm")
    alarms = convert.alarms_from_msg(listener.got(topics.ALARMS.name)[0])
    assert [(a.kind, a.severity) for a in alarms] == [("site_changed", "error")]
    assert "another-site" in alarms[0].message
    wait_until(lambda: _rejected(listener, "site") >= 1, 10, "the refusal counted")
    assert procs.stop("est") == 0


def test_a_block_longer_than_ten_seconds_is_refused_by_both_nodes(procs, listener):
    _diagnostics(listener)
    site = listener.publisher(topics.SITE.name, topics.SITE.msg_class(), topics.SITE.qos_profile())
    site.publish(convert.site_to_msg(SITE))
    raw = listener.publisher(topics.RAW_BLOCKS.name, topics.RAW_BLOCKS.msg_class(),
                             topics.RAW_BLOCKS.qos_profile())
    conditioned = listener.publisher(topics.CONDITIONED_BLOCKS.name,
                                     topics.CONDITIONED_BLOCKS.msg_class(),
                                     topics.CONDITIONED_BLOCKS.qos_profile())
    procs.start("cond", COND)
    procs.start("est", EST)
    listener.wait_for_subscribers(topics.RAW_BLOCKS.name, 1)
    listener.wait_for_subscribers(topics.CONDITIONED_BLOCKS.name, 1)
    huge = convert.block_to_msg(SampleBlock(10**9, 1000.0, SITE.channel_names,
                                            np.zeros((3, 10_001))))
    raw.publish(huge)
    conditioned.publish(huge)
    wait_until(lambda: _rejected(listener, "block") >= 2, 20, "both refusals counted")
    raw.publish(_block(2 * 10**9))  # and the stream goes on
    wait_until(lambda: _counter(listener, topics.DIAGNOSTICS.name, "blocks_out") >= 1, 20,
               "the next block conditioned")
    assert procs.poll_alive("est") and procs.poll_alive("cond")
    procs.stop_all()


def _conditioning_with_site(procs, listener):
    _diagnostics(listener)
    listener.subscribe(topics.CONDITIONED_BLOCKS.name, topics.CONDITIONED_BLOCKS.msg_class(),
                       topics.CONDITIONED_BLOCKS.qos_profile())
    site = listener.publisher(topics.SITE.name, topics.SITE.msg_class(), topics.SITE.qos_profile())
    site.publish(convert.site_to_msg(SITE))
    raw = listener.publisher(topics.RAW_BLOCKS.name, topics.RAW_BLOCKS.msg_class(),
                             topics.RAW_BLOCKS.qos_profile())
    counter = listener.publisher(topics.AXLE_COUNTER.name, topics.AXLE_COUNTER.msg_class(),
                                 topics.AXLE_COUNTER.qos_profile())
    procs.start("cond", [*COND, "-p", "tare.tau_s:=0.5"])
    listener.wait_for_subscribers(topics.RAW_BLOCKS.name, 1)
    listener.wait_for_subscribers(topics.AXLE_COUNTER.name, 1)
    listener.wait_for_publishers(topics.CONDITIONED_BLOCKS.name, 1)
    return raw, counter


def _conditioned(listener, n: int) -> np.ndarray:
    wait_until(lambda: len(listener.got(topics.CONDITIONED_BLOCKS.name)) >= n, 20,
               f"{n} conditioned blocks")
    blocks = sorted((convert.block_from_msg(m) for m in
                     listener.got(topics.CONDITIONED_BLOCKS.name)), key=lambda b: b.stamp_ns)
    return np.concatenate([b.data for b in blocks], axis=1)


def _load_blocks(loads_n: np.ndarray, t0_ns: int = 10**9) -> list:
    """Raw blocks of 100 samples of ``loads_n`` (channels, samples) over a 200 N zero."""
    return [convert.block_to_msg(SampleBlock(t0_ns + k * 10**8, 1000.0, SITE.channel_names,
                                             200.0 + loads_n[:, 100 * k:100 * (k + 1)]))
            for k in range(loads_n.shape[1] // 100)]


def test_an_entry_detection_stamped_in_the_future_does_not_tare_the_train_away(procs, listener):
    raw, counter = _conditioning_with_site(procs, listener)
    loads = np.zeros((3, 3000))
    loads[:, 1500:2000] = 4e4  # a train over every cell, seen by no good detection
    # the counter's only word: an entry detection stamped an hour ahead ("clear" till then)
    counter.publish(convert.detection_to_msg(AxleDetection(3600 * 10**9, "entry", 0)))
    for msg in _load_blocks(loads):
        raw.publish(msg)
    out = _conditioned(listener, 30)
    # the block levels veto the tare: the load comes through, not tared to zero
    assert np.mean(out[:, 1600:2000]) == pytest.approx(4e4, rel=0.02)
    assert procs.stop("cond") == 0


def test_samples_far_over_the_range_come_out_masked_not_weighed(procs, listener):
    raw, _ = _conditioning_with_site(procs, listener)
    loads = np.zeros((3, 1000))
    loads[1, 500:505] = 1e12  # five samples of 1e12 N on a 100 kN cell
    for msg in _load_blocks(loads):
        raw.publish(msg)
    out = _conditioned(listener, 10)
    assert np.isnan(out[1, 500:505]).all()
    assert np.isfinite(np.delete(out, np.s_[500:505], axis=1)).all()
    assert np.nanmax(np.abs(out)) < 1e3  # nothing of the 1e12 leaks into the tare
    assert procs.stop("cond") == 0


def _chain(procs, listener, run, *, est=(), late_detections=0, edit=None,
           stall_s=0.0, backlog_s=0.0) -> list:
    """The train of ``run`` through the real conditioning and estimator, its events
    published by this test at 100 a second (``edit(k, event, publish)`` may publish
    more at event k; detections delivered ``late_detections`` blocks late); the
    reports, 1 s after the first (a second one would come right after).

    With ``stall_s`` both nodes run on ``/clock``, which this test publishes at each
    event's stamp, and from the train's middle block on the blocks stall for
    ``stall_s`` of wall time while the detections go on and the clock runs at 10x
    the wall (as a simulator's /clock does); then the held blocks come all at once.

    With ``backlog_s`` both nodes run on ``/clock`` too; from 0.5 s before the first
    detection on nothing comes for ``backlog_s`` of wall time while the clock runs on
    at 10x the wall (a relay or a node starved on a loaded machine), then the rest
    comes as a backlog is drained: the detections and reads first (they come one hop
    earlier than the conditioned blocks), then the blocks, the clock running on.
    """
    from wim_sim.node import train_events

    clock = None
    if stall_s or backlog_s:
        sim_time = ["-p", "use_sim_time:=true"]
        est, cond = (*sim_time, *est), [*COND, *sim_time]
        clock = listener.publisher(topics.CLOCK_TOPIC.name, topics.CLOCK_TOPIC.msg_class(),
                                   topics.CLOCK_TOPIC.qos_profile())
    else:
        cond = COND
    _diagnostics(listener)
    listener.subscribe(topics.PASSAGES.name, topics.PASSAGES.msg_class(),
                       topics.PASSAGES.qos_profile())
    listener.subscribe(topics.ALARMS.name, topics.ALARMS.msg_class(), topics.ALARMS.qos_profile())
    pubs = {t.name: listener.publisher(t.name, t.msg_class(), t.qos_profile())
            for t in (topics.SITE, topics.RAW_BLOCKS, topics.AXLE_COUNTER, topics.TRAIN_INFO)}
    pubs[topics.SITE.name].publish(convert.site_to_msg(run.site))
    procs.start("cond", cond)
    procs.start("est", [*EST, *est])
    listener.wait_for_subscribers(topics.RAW_BLOCKS.name, 1)
    listener.wait_for_subscribers(topics.AXLE_COUNTER.name, 2)
    listener.wait_for_subscribers(topics.TRAIN_INFO.name, 1)
    wait_until(lambda: any(kv.key == "basis_ready" and kv.value == "True"
                           for m in listener.got(topics.DIAGNOSTICS.name)
                           for s in m.status for kv in s.values), 120, "the basis")
    to_msg = {"block": (topics.RAW_BLOCKS, convert.block_to_msg),
              "detection": (topics.AXLE_COUNTER, convert.detection_to_msg),
              "vehicle": (topics.TRAIN_INFO, convert.vehicle_to_msg)}

    def publish(kind, record):
        topic, conv = to_msg[kind]
        pubs[topic.name].publish(conv(record))

    events = [ev for ev in train_events(run, 100) if ev.kind in to_msg]
    backlog_at = None
    if backlog_s:
        first_ns = min(e.record.stamp_ns for e in events if e.kind == "detection")
        backlog_at = next(k for k, e in enumerate(events)
                          if e.record.stamp_ns >= first_ns - 500_000_000)
        rest = events[backlog_at:]
        events = (events[:backlog_at] + [e for e in rest if e.kind != "block"]
                  + [e for e in rest if e.kind == "block"])
    blocks = [e for e in events if e.kind == "block"]
    stall_from = blocks[len(blocks) // 2].record.stamp_ns if stall_s else None
    stalled: list = []  # blocks held by the stall
    stall_end = None
    clock_ns = 0
    free = None  # (wall s, clock ns) from which /clock runs on at 10x the wall

    def tick(stamp_ns: int) -> None:
        """/clock at the source's time, and 10x the wall's pace during the stall or from
        the backlog on."""
        nonlocal clock_ns
        if free is not None:
            stamp_ns = max(stamp_ns, free[1] + round(10 * (time.monotonic() - free[0]) * 1e9))
        if stall_end is not None:
            stalled_s = min(time.monotonic(), stall_end) - (stall_end - stall_s)
            stamp_ns = max(stamp_ns, stall_from + round(10 * stalled_s * 1e9))
        clock_ns = max(clock_ns, stamp_ns)
        clock.publish(convert.clock_to_msg(clock_ns))

    held: list = []  # detections on their way, (blocks to go, detection)
    for k, e in enumerate(events):
        if k == backlog_at:
            free = (time.monotonic(), clock_ns)
            while time.monotonic() - free[0] < backlog_s:
                tick(0)
                time.sleep(0.01)
        if clock is not None:
            tick(e.record.stamp_ns)
        if stall_from is not None and e.kind == "block" and e.record.stamp_ns >= stall_from:
            stall_end = stall_end or time.monotonic() + stall_s
            if time.monotonic() < stall_end:
                stalled.append(e.record)
                time.sleep(0.01)
                continue
            for b in stalled:
                publish("block", b)
            stalled, stall_from = [], None
        if e.kind == "detection" and late_detections:
            held.append([late_detections, e.record])
        else:
            publish(e.kind, e.record)
        if e.kind == "block":
            for h in held:
                h[0] -= 1
            for _, d in [h for h in held if h[0] <= 0]:
                publish("detection", d)
            held = [h for h in held if h[0] > 0]
        if edit is not None:
            edit(k, e, publish)
        time.sleep(0.01)
    for _, d in held:
        publish("detection", d)
    while stalled and time.monotonic() < stall_end:
        tick(0)
        time.sleep(0.01)
    for b in stalled:
        publish("block", b)
    wait_until(lambda: listener.got(topics.PASSAGES.name), 60, "the report")
    time.sleep(1.0)
    return [convert.report_from_msg(m) for m in listener.got(topics.PASSAGES.name)]


def _paper8(**over):
    from wim_sim.run import run_scenario
    from wim_sim.scenario import load_scenario

    return run_scenario(load_scenario(over.pop("name", "paper-8"), {"model": "a", **over}))


def _weighed_right(reports, run, rel: float = 0.01) -> None:
    assert [(r.status, len(r.axles)) for r in reports] == [("weighed", len(run.truth.axles))]
    true_n = sum(a.load_n for a in run.truth.axles)
    assert reports[0].train.load_n == pytest.approx(true_n, rel=rel)


def test_a_block_resent_late_one_stamped_an_hour_ahead_and_a_stale_detection_lose_no_train(
        procs, listener):
    """paper-8 through the real conditioning and estimator, with faults on the wire."""
    import dataclasses

    run = _paper8()
    blocks: list = []

    def faults(k, e, publish):
        if e.kind != "block":
            return
        blocks.append(e.record)
        if len(blocks) == 20:
            publish("block", blocks[5])  # re-sent 1.5 s late
            publish("block", dataclasses.replace(
                blocks[19], stamp_ns=blocks[19].stamp_ns + 3600 * 10**9))  # +1 h
            publish("detection", AxleDetection(blocks[19].stamp_ns - 10 * 10**9, "entry", 0))

    _weighed_right(_chain(procs, listener, run, edit=faults), run)
    wait_until(lambda: _rejected(listener, "detection") >= 1, 10, "the stale detection refused")
    diag = topics.DIAGNOSTICS.name
    wait_until(lambda: _counter(listener, diag, "sequencer.block_outliers") >= 1, 10,
               "the +1 h block refused as an outlier")
    assert _counter(listener, diag, "buffer.blocks_duplicate") >= 1  # the re-sent one
    assert procs.poll_alive("est") and procs.poll_alive("cond")
    procs.stop_all()


def test_an_entry_head_missing_an_axle_is_alarmed_and_the_train_weighed(procs, listener):
    import dataclasses

    run = _paper8()
    entry = [d for d in run.detections if d.head == "entry" and d.axle_index != 3]
    dets = [dataclasses.replace(d, axle_index=k) for k, d in enumerate(entry)]
    run = dataclasses.replace(run, detections=tuple(sorted(
        [*dets, *(d for d in run.detections if d.head != "entry")], key=lambda d: d.stamp_ns)))
    reports = _chain(procs, listener, run)
    _weighed_right(reports, run)
    assert "counter_fault:entry:1" in reports[0].flags
    wait_until(lambda: listener.got(topics.ALARMS.name), 10, "the alarms")
    alarms = [a for m in listener.got(topics.ALARMS.name) for a in convert.alarms_from_msg(m)]
    assert [a.subject for a in alarms if a.kind == "counter_fault"] == ["counter head entry"]
    assert not [a for a in alarms if a.severity == "error"]
    procs.stop_all()


def test_a_counter_stream_0_3_s_late_does_not_tare_the_train_away(procs, listener):
    run = _paper8()
    _weighed_right(_chain(procs, listener, run, late_detections=3), run)
    procs.stop_all()


def test_a_1_5_s_stall_of_the_blocks_under_a_running_clock_loses_no_train(procs, listener):
    """The clock runs ahead while the blocks stall: not a train standing still."""
    _weighed_right(_chain(procs, listener, _paper8(), stall_s=1.5), _paper8())
    procs.stop_all()


def test_a_backlog_behind_a_running_clock_splits_no_train(procs, listener):
    """The chain wakes from a stall with /clock fresh and its inputs 30 s of stream behind
    it, the detections drained before the blocks: one train, one report, weighed (a
    1000-train soak once reported one slow train as four pieces, each timed out on the
    clock). The timeout is 2 s here, so that 3 s of wall is a stall longer than it."""
    run = _paper8()
    _weighed_right(_chain(procs, listener, run, backlog_s=3.0,
                          est=("-p", "passage.timeout_s:=2.0")), run)


def test_one_counter_head_with_the_rfid_weighs_the_train(procs, listener):
    run = _paper8(**{"counter.heads": {"entry": -10.0}})
    reports = _chain(procs, listener, run)
    _weighed_right(reports, run)
    assert "no_exit_head" in reports[0].flags
    procs.stop_all()


def test_a_stop_and_go_train_is_weighed(procs, listener):
    run = _paper8(name="paper-8-stop", **{"motion.stop_s": 2.0})
    reports = _chain(procs, listener, run, est=["-p", "passage.timeout_s:=2.0"])
    _weighed_right(reports, run, rel=0.005)
    assert "stop_and_go" in reports[0].flags
    procs.stop_all()


def test_a_reversing_train_is_reported_reversed(procs, listener):
    run = _paper8(name="paper-8-reverse", **{"motion.stop_s": 2.0})
    # (it is reported timeout_s after its last axle backed over the entry head; backing
    # off from a stand, its bogies pass the head up to 2.4 s apart)
    reports = _chain(procs, listener, run, est=["-p", "passage.timeout_s:=4.0"])
    assert [(r.status, r.reason) for r in reports] == [("not_weighed", "reversed")]
    assert listener.got(topics.ALARMS.name) == []  # no alarms: no array (not an empty one)
    procs.stop_all()


def test_a_simulator_started_before_the_chain_waits_for_it_and_loses_no_train(procs, listener):
    """Readiness with the nodes' defaults: the simulator first, the chain 3 s later."""
    listener.subscribe(topics.PASSAGES.name, topics.PASSAGES.msg_class(),
                       topics.PASSAGES.qos_profile())
    listener.subscribe(topics.TRUTH.name, topics.TRUTH.msg_class(), topics.TRUTH.qos_profile())
    # settle_s: the readiness waits for the chain, not for this test's listener, whose
    # volatile subscription to the reports must match the estimator before the train
    procs.start("sim", ["-m", "wim_sim.node", "--ros-args", "-p", "set:=['model=a']",
                        "-p", "speedup:=5.0", "-p", "use_sim_time:=true",
                        "-p", "wait_for_subscribers.settle_s:=2.0"])
    time.sleep(3.0)
    assert not listener.got(topics.TRUTH.name)  # it streams nothing into the void
    procs.start("cond", [*COND, "-p", "use_sim_time:=true"])
    procs.start("est", [*EST, "-p", "use_sim_time:=true"])
    wait_until(lambda: listener.got(topics.PASSAGES.name), 90, "the report")
    assert procs.wait("sim", 30) == 0
    truth = convert.truth_from_msg(listener.got(topics.TRUTH.name)[0])
    reports = [convert.report_from_msg(m) for m in listener.got(topics.PASSAGES.name)]
    assert [r.status for r in reports] == ["weighed"]
    assert reports[0].train.load_n == pytest.approx(sum(a.load_n for a in truth.axles),
                                                    rel=0.01)
    procs.stop_all()
