"""wim-store-node over DDS: keeps reports, alarms, RFID reads and health; refuses bad
and foreign messages, counts them on /diagnostics, and loses nothing to kill -9."""

from __future__ import annotations

import contextlib
import json
import sqlite3
import time
from collections.abc import Callable

import pytest
from conftest import wait_until
from diagnostic_msgs.msg import DiagnosticStatus
from std_msgs.msg import String

from disks import tiny_disk
from wim_fleet.traffic import make_fleet, site_traffic
from wim_msgs_py import convert, topics
from wim_msgs_py.jsoncodec import from_json
from wim_msgs_py.records import HealthStatus, PassageReport

TRAFFIC = site_traffic("site_s", 4, make_fleet(30, seed=2), seed=9, wagons_per_train=(2, 3))


def _counter(listener, key: str) -> int:
    values = [int(kv.value) for msg in listener.got(topics.DIAGNOSTICS.name) for s in msg.status
              if s.name == "wim/site_s/store/node" for kv in s.values if kv.key == key]
    return max(values, default=0)


def _last_rejections(listener) -> set[str]:
    return {kv.value for msg in listener.got(topics.DIAGNOSTICS.name) for s in msg.status
            if s.name == "wim/site_s/store/node" for kv in s.values
            if kv.key == "last_rejection"}


def _count(db, sql: str) -> int:
    try:
        with sqlite3.connect(db) as conn:
            return int(conn.execute(sql).fetchone()[0])
    except sqlite3.OperationalError:  # not created yet
        return 0


def test_store_node_keeps_everything_and_survives_kill_9(procs, listener, tmp_path):
    db = tmp_path / "site.db"
    listener.subscribe(topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.msg_class(),
                       topics.DIAGNOSTICS.qos_profile())
    passages = listener.publisher(topics.PASSAGES.name, String, topics.PASSAGES.qos_profile())
    alarms = listener.publisher(topics.ALARMS.name, topics.ALARMS.msg_class(),
                                topics.ALARMS.qos_profile())
    info = listener.publisher(topics.TRAIN_INFO.name, String, topics.TRAIN_INFO.qos_profile())
    diag = listener.publisher(topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.msg_class(),
                              topics.DIAGNOSTICS.qos_profile())
    args = ["-m", "wim_fleet.store_node", "--ros-args", "-p", "site_id:=site_s",
            "-p", f"database:={db}", "-p", "diagnostics_period_s:=0.2"]
    procs.start("store", args)
    listener.wait_for_subscribers(topics.PASSAGES.name, 1)
    listener.wait_for_subscribers(topics.TRAIN_INFO.name, 1)
    listener.wait_for_subscribers(topics.ALARMS.name, 1)
    report = from_json(PassageReport, TRAFFIC[0][0])
    foreign = json.loads(TRAFFIC[0][0])
    foreign["site_id"] = "site_x"
    poison = json.loads(TRAFFIC[2][0])  # the central's INTEGER column cannot hold it
    poison["axles"][0]["index"] = 2**32
    n_reads = sum(len({r.vehicle_id for r in reads}) for _, reads in TRAFFIC[:2])
    last = [0.0]

    def publish_all() -> None:
        # Again every half second until kept: a publisher may match its subscriber a
        # moment after the graph shows it (the inserts are idempotent).
        if time.monotonic() - last[0] < 0.5:
            return
        last[0] = time.monotonic()
        passages.publish(String(data="{not json"))
        passages.publish(String(data=json.dumps(foreign)))
        passages.publish(String(data=json.dumps(poison)))
        for doc, reads in TRAFFIC[:2]:
            for read in reads:
                info.publish(convert.vehicle_to_msg(read))
            passages.publish(String(data=doc))
        alarms.publish(convert.alarms_to_msg(report.alarms, site_id="site_s",
                                             stamp_ns=report.end_ns))
        diag.publish(convert.health_to_msg([HealthStatus("wim/site_s/conditioning/lc_0",
                                                         "warn", "drift")], 5 * 10**9))

    def all_kept() -> bool:
        publish_all()
        return (_count(db, "SELECT count(*) FROM passages") == 2
                and _count(db, "SELECT count(*) FROM health WHERE name LIKE "
                               "'%conditioning/lc_0'") == 1
                and _count(db, "SELECT count(*) FROM vehicle_types") == n_reads)

    wait_until(all_kept, 60, "two passages, the health status and every RFID read kept")
    wait_until(lambda: _counter(listener, "rejected.wrong_site") >= 1
               and _counter(listener, "rejected.passage") >= 2, 60, "rejections counted")
    wait_until(lambda: any("passage_report.axles[0].index" in r
                           for r in _last_rejections(listener)), 30,
               "the report the central could not hold refused, its field named")
    procs.kill("store")  # kill -9: what was committed is there, the file is sound
    with sqlite3.connect(db) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        ids = {r[0] for r in conn.execute("SELECT passage_id FROM passages")}
    assert ids == {json.loads(d)["passage_id"] for d, _ in TRAFFIC[:2]}
    procs.start("store", args)

    def all_four_kept() -> bool:
        # The dead node's subscription may linger in the graph for a while: publish
        # again until the new one has them (the inserts are idempotent).
        for doc, _ in TRAFFIC:  # the first two again (duplicates) and two new ones
            passages.publish(String(data=doc))
        return _count(db, "SELECT count(*) FROM passages") == 4

    wait_until(all_four_kept, 60, "four passages")
    # Duplicates use up no sequence number: the sequence has no gap.
    assert _count(db, "SELECT max(seq) FROM journal") == _count(db, "SELECT count(*) FROM journal")
    assert procs.stop("store") == 0
    assert "Traceback" not in procs.log("store")


def _store_level(listener) -> bytes | None:
    levels = [s.level for msg in listener.got(topics.DIAGNOSTICS.name) for s in msg.status
              if s.name == "wim/site_s/store/node"]
    return levels[-1] if levels else None


@pytest.mark.timeout(120)
def test_store_node_on_a_full_disk_says_error_holds_what_it_cannot_write_and_writes_it_later(
        procs, listener, tmp_path):
    with tiny_disk(tmp_path, "2m") as disk:
        db = disk / "site.db"
        listener.subscribe(topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.msg_class(),
                           topics.DIAGNOSTICS.qos_profile())
        passages = listener.publisher(topics.PASSAGES.name, String,
                                      topics.PASSAGES.qos_profile())
        procs.start("store", ["-m", "wim_fleet.store_node", "--ros-args", "-p",
                              "site_id:=site_s", "-p", f"database:={db}",
                              "-p", "diagnostics_period_s:=0.2", "-p", "retry_period_s:=0.5"])
        listener.wait_for_subscribers(topics.PASSAGES.name, 1)
        docs = [doc for doc, _ in TRAFFIC]

        def kept(n: int) -> Callable[[], bool]:
            def check() -> bool:
                for doc in docs[:n]:  # again until kept: the inserts are idempotent
                    passages.publish(String(data=doc))
                time.sleep(0.2)
                return _count(db, "SELECT count(*) FROM passages") == n
            return check

        def refused_on_full_disk() -> bool:
            passages.publish(String(data=docs[2]))
            time.sleep(0.2)
            return _counter(listener, "unwritten.passage") >= 1

        wait_until(kept(2), 60, "two passages kept before the disk fills")
        # Every block of the disk taken (the flush that finds it full raises too).
        with contextlib.suppress(OSError), open(disk / "filler", "wb") as f:
            while True:
                f.write(b"\0" * 4096)
                f.flush()
        wait_until(refused_on_full_disk, 60, "a passage the full disk refused, held")
        wait_until(lambda: _store_level(listener) == DiagnosticStatus.ERROR, 10,
                   "the store node saying ERROR on /diagnostics")
        assert procs.poll_alive("store")
        (disk / "filler").unlink()
        # Not published again: the node writes what it held once the disk has room.
        wait_until(lambda: _count(db, "SELECT count(*) FROM passages") == 3, 30,
                   "the held passage written from memory")
        wait_until(kept(4), 60, "all four passages kept once the disk has room")
        wait_until(lambda: _store_level(listener) == DiagnosticStatus.OK, 10,
                   "the store node back from ERROR: nothing was lost")
        assert _counter(listener, "retried.passage") >= 1
        assert _counter(listener, "not_kept.passage") == 0
        assert procs.stop("store") == 0
        with sqlite3.connect(db) as conn:
            assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
            ids = [r[0] for r in conn.execute("SELECT passage_id FROM passages ORDER BY seq")]
        assert ids == [json.loads(d)["passage_id"] for d in docs[:4]]
        assert "Traceback" not in procs.log("store")
