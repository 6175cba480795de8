"""``wim-store-node``: keeps every passage report, alarm, RFID read and (sampled)
health status a site sees in its SQLite store (``wim_fleet.sitestore``), and
optionally serves the store's journal to the central over zenoh.

A thin shell: decoding is ``wim_msgs_py.convert``, storing is ``SiteStore``.
A bad message is counted by reason, reported on ``/diagnostics``, and the node
goes on; a report of another site is refused (``rejected.wrong_site``). Every
callback runs under the nodes' one guard (`GuardedNode`). A store that cannot be
written (disk full, a file locked or damaged) keeps what it could not write in
memory, in order, and writes it before anything newer when it can (retried every
``retry_period_s`` and at every new message); it says ERROR on ``/diagnostics``
while anything waits (``unwritten``: how many). What was committed stays committed;
only what overflows ``unwritten_max`` (the oldest first) or dies with the process is
lost, counted under ``not_kept.<kind>``.
"""

from __future__ import annotations

import sqlite3
import sys
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path

from wim_fleet.health_sampling import HealthSampler
from wim_fleet.rows import Entry, alarm_entry, health_entry, passage_entry, vehicle_entry
from wim_fleet.sitestore import Retention, SiteStore
from wim_msgs_py import convert, topics
from wim_msgs_py.errors import RecordError
from wim_msgs_py.nodes import GuardedNode, Param, declare_params, run_node

PARAMS = (
    Param("site_id", "site", "the site whose records this store keeps (others are refused)"),
    Param("database", "wim-site.db", "path of the SQLite store (created if absent)"),
    Param("health_period_s", 300.0, "keep an unchanged health status at most this often",
          minimum=0.0),
    Param("retention.max_age_days", 365.0, "delete delivered entries older than this",
          unit="d", minimum=0.0),
    Param("retention.max_count", 0, "keep at most this many delivered entries (0: no limit)",
          minimum=0),
    Param("prune_period_s", 3600.0, "how often the retention runs", minimum=1.0),
    Param("retry_period_s", 5.0, "how often entries the store could not write are retried",
          unit="s", minimum=0.01),
    Param("unwritten_max", 100000, "entries kept in memory while the store cannot be "
          "written; beyond, the oldest are lost (counted)", minimum=1),
    Param("diagnostics_period_s", 1.0, "period of the node's own status on /diagnostics",
          minimum=0.01),
    Param("link.connect", "", "zenoh router endpoint of the central, tls/host:port ('' = none)"),
    Param("link.cert_dir", "", "directory holding ca.pem and <site_id>.pem/.key for the link"),
)


class StoreNode(GuardedNode):
    """Persists what the site publishes; see the module docstring."""

    def __init__(self) -> None:
        super().__init__("wim_store")
        self.p = declare_params(self, PARAMS)
        self.site_id = self.p["site_id"]
        if not self.site_id or "/" in self.site_id:
            raise RecordError("site_id", f"must be non-empty without '/', got {self.site_id!r}")
        self.store = SiteStore(Path(self.p["database"]), self.site_id)
        self.retention = Retention(self.p["retention.max_age_days"] * 86400.0,
                                   self.p["retention.max_count"] or None)
        self.sampler = HealthSampler(self.p["health_period_s"])
        self.write_error: str | None = None
        self._unwritten: deque[tuple[str, Entry]] = deque()  # in arrival order
        self.link = None
        if self.p["link.connect"]:
            from wim_fleet.delivery import SiteLink
            self.link = SiteLink.from_cert_dir(self.store, Path(self.p["link.cert_dir"]),
                                               self.p["link.connect"])
        self.diag = self.create_publisher(topics.DIAGNOSTICS.msg_class(), topics.DIAGNOSTICS.name,
                                          topics.DIAGNOSTICS.qos_profile())
        self.create_subscription(topics.PASSAGES.msg_class(), topics.PASSAGES.name,
                                 self._on_passage, topics.PASSAGES.qos_profile())
        self.create_subscription(topics.ALARMS.msg_class(), topics.ALARMS.name,
                                 self._on_alarms, topics.ALARMS.qos_profile())
        self.create_subscription(topics.TRAIN_INFO.msg_class(), topics.TRAIN_INFO.name,
                                 self._on_vehicle, topics.TRAIN_INFO.qos_profile())
        self.create_subscription(topics.DIAGNOSTICS.msg_class(), topics.DIAGNOSTICS.name,
                                 self._on_diagnostics, topics.DIAGNOSTICS.qos_profile())
        self.create_timer(self.p["diagnostics_period_s"], self._publish_diagnostics)
        self.create_timer(self.p["prune_period_s"], self._prune)
        self.create_timer(self.p["retry_period_s"], self._write)

    def _store(self, what: str, entries: list[Entry]) -> None:
        wrong = [e for e in entries if e.site_id != self.site_id]
        if wrong:
            self.health.reject("wrong_site", f"{what} of site {wrong[0].site_id!r}, this store "
                               f"keeps {self.site_id!r}")
            entries = [e for e in entries if e.site_id == self.site_id]
        if self._unwritten:  # after what waits, never before it
            self._wait(what, entries)
            self._write()
            return
        self._add(what, entries)

    def _add(self, what: str, entries: list[Entry], *, waited: bool = False) -> bool:
        """Write ``entries`` of one kind in one transaction; False when the store could not
        be written: then they wait in memory (``waited``: back at the front, where they
        were)."""
        try:
            stored = self.store.add_many(entries)
        except (RecordError, ValueError) as exc:
            self.health.reject(what, str(exc))
            return True
        except sqlite3.Error as exc:  # the transaction rolled back: nothing of it is in
            self.write_error = f"cannot write {self.store.path}: {exc}"
            if waited:
                self._unwritten.extendleft((what, e) for e in reversed(entries))
            else:
                self._wait(what, entries)
            return False
        self.write_error = None
        self.health.count(f"stored.{what}", len(stored))
        self.health.count(f"duplicate.{what}", len(entries) - len(stored))
        if waited:
            self.health.count(f"retried.{what}", len(entries))
        if stored and self.link is not None:
            self.link.announce()
        return True

    def _wait(self, what: str, entries: list[Entry]) -> None:
        self._unwritten.extend((what, e) for e in entries)
        self.health.count(f"unwritten.{what}", len(entries))
        while len(self._unwritten) > self.p["unwritten_max"]:
            self.health.count(f"not_kept.{self._unwritten.popleft()[0]}")

    def _write(self) -> None:
        """Write what waits, oldest first, a kind at a time, until the store refuses."""
        while self._unwritten:
            what = self._unwritten[0][0]
            batch = []
            while self._unwritten and self._unwritten[0][0] == what and len(batch) < 1000:
                batch.append(self._unwritten.popleft()[1])
            if not self._add(what, batch, waited=True):
                return

    def _on_passage(self, msg: object) -> None:
        self.health.count("passages_in")
        try:
            entry = passage_entry(msg.data)
        except RecordError as exc:
            self.health.reject("passage", str(exc))
            return
        self._store("passage", [entry])

    def _on_alarms(self, msg: object) -> None:
        try:
            stamp = convert.stamp_from_msg(msg.header.stamp)
            alarms = convert.alarms_from_msg(msg, site_id=self.site_id)
        except RecordError as exc:
            self.health.reject("alarm", str(exc))
            return
        self._store("alarm", [alarm_entry(a, self.site_id, stamp) for a in alarms])

    def _on_vehicle(self, msg: object) -> None:
        try:
            read = convert.vehicle_from_msg(msg)
        except RecordError as exc:
            self.health.reject("vehicle", str(exc))
            return
        self._store("vehicle", [vehicle_entry(read, self.site_id)])

    def _on_diagnostics(self, msg: object) -> None:
        try:
            stamp = convert.stamp_from_msg(msg.header.stamp)
            statuses = convert.health_from_msg(msg)
        except RecordError as exc:
            self.health.reject("health", str(exc))
            return
        own = f"wim/{self.site_id}/store/"
        kept = [health_entry(s, self.site_id, stamp) for s in statuses
                if not s.name.startswith(own) and self.sampler.keep(s, stamp)]
        if kept:
            self._store("health", kept)

    def _prune(self) -> None:
        try:
            n = self.store.prune(time.time_ns(), self.retention)
        except Exception as exc:  # a full disk must not stop the node from storing
            self.health.reject("prune", repr(exc))
            return
        self.health.count("pruned", n)

    def _publish_diagnostics(self) -> None:
        self.health.values.update(head_seq=str(self.store.head()),
                                  delivered_seq=str(self.store.delivered()),
                                  database=str(self.store.path),
                                  unwritten=str(len(self._unwritten)))
        if self.link is not None:
            self.health.values["link"] = self.link.state()
        rejected = self.health.counters["rejected"]
        if self.write_error or self._unwritten:
            level = "error"
            message = (f"{len(self._unwritten)} entries wait in memory: "
                       f"{self.write_error or 'writing them'}")
        elif rejected:
            level, message = "warn", f"{rejected} message(s) rejected"
        else:
            level, message = "ok", "storing"
        status = self.health.status(f"wim/{self.site_id}/store/node",
                                    self.get_fully_qualified_name(), level, message)
        self.diag.publish(convert.health_to_msg([status], self.get_clock().now().nanoseconds))

    def destroy_node(self) -> None:
        if self.link is not None:
            self.link.close()
        self.store.close()
        super().destroy_node()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``wim-store-node``; ROS arguments after ``--ros-args``."""
    return run_node(StoreNode, argv, PARAMS, __doc__.split("\n\n")[0])


if __name__ == "__main__":
    sys.exit(main())
