"""`wim-bench soak`: N trains through the real chain with /clock, faults injected at
random, both cores kept busy: is every train accounted for, and none weighed wrong?

    wim-bench soak [--trains N] [--seed S] [--json] [--log-dir DIR]

The simulator streams ``--trains`` trains of traffic (1-3 vehicles, 12-25 m/s, model
a) with ``/clock`` at ``--speedup``; its raw blocks and axle detections go through a
relay in this process, which injects faults at random (per message: dropped,
duplicated, or delivered late, after the next few messages of its topic) on their way
to the real conditioning and estimator processes; ``--kills`` times, at a random
moment, the estimator is killed (SIGKILL) and restarted, the relay holding the
stream meanwhile (as a site's acquisition buffer would: the train the killed
estimator held is lost with it and must come back as not weighed). A bounded CPU hog
(two busy processes, stopped with the run) keeps both cores busy.

Each truth (the simulator's ``wim/truth``) is matched with the reports whose window
overlaps its axles' passing times. ``--json`` keys: ``trains``; ``reported`` (trains
with a report); ``weighed``; ``not_weighed_with_reason``; ``lost`` (no report of any
kind); ``doubled`` (more than one report); ``phantoms`` (reports of no train);
``wrong_silently`` (weighed, no flag but the informational ``one_rail`` and
``no_vehicle_layout``, train mass off by more than 5 standard errors);
``node_deaths`` (a node process that exited without being killed by the soak);
``rss_growth_pct`` (conditioning and estimator resident memory, end against the
sample after the warm-up, the estimator's since its last restart); ``faults_injected``
by kind; ``reasons`` (not-weighed reasons, counted); ``doubled_trains`` and
``not_weighed_trains`` (each such train with its reports: passage id, status, reason,
flags). With ``--log-dir``, ``relay-timeline.jsonl`` there holds what the relay saw
of the inputs it relayed as they came (not those it held through an estimator kill):
every detection (wall time, stamp, what the relay did with it) and every stall of the
blocks longer than ``STALL_S`` (wall time, stamp, gap): where a train that was not
weighed or doubled met its inputs.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import random
import struct
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from wim_estimator.bench.pipeline import Tap, _env, _wait, logs_dir
from wim_estimator.pipeline import Chain, quiet_domain_id
from wim_msgs_py import convert, topics
from wim_msgs_py.cli_io import HelpFormatter, json_text
from wim_msgs_py.records import PassageReport, TrainTruth
from wim_msgs_py.vocabulary import PassageFlag, PassageStatus

GOALS = {"lost": 0, "doubled": 0, "wrong_silently": 0, "node_deaths": 0,
         "rss_growth_pct_max": 10.0}
INFORMATIONAL = {PassageFlag.ONE_RAIL, PassageFlag.NO_VEHICLE_LAYOUT}
RELAYED = (topics.RAW_BLOCKS, topics.AXLE_COUNTER)
SOAK_NS = "soak"  # the simulator publishes its blocks and detections under soak/...
HEADS_M = 20.0  # beyond the farthest counter head of the simulated site (m)
GAP_S = (20.0, 40.0)  # quiet time between trains (stream s), kept
LATE_AFTER = 3  # a late message is delivered after this many later ones of its topic
STALL_S = 0.2  # a pause of the blocks at the relay longer than this (wall s) is kept


class Relay:
    """Between the simulator and the chain: forwards serialized blocks and detections,
    dropping, duplicating or delaying one now and then (``p`` each), or holding all."""

    def __init__(self, tap: Tap, p: float, rng: random.Random) -> None:
        self.p, self.rng = p, rng
        self.faults: Counter[str] = Counter()
        self.hold = False
        self._held_since = 0.0
        self._held: list[tuple[object, bytes]] = []
        self._late: dict[str, list[list]] = {}
        self._lock = threading.Lock()
        self.timeline: list[tuple[float, str, int, str]] = []
        self._last_block_s: float | None = None
        for t in RELAYED:
            pub = tap.node.create_publisher(t.msg_class(), t.name, t.qos_profile())
            self._late[t.name] = []
            tap.node.create_subscription(
                t.msg_class(), f"{SOAK_NS}/{t.name}",
                lambda raw, t=t, pub=pub: self._on(t.name, pub, raw), t.qos_profile(), raw=True)

    def _on(self, name: str, pub: object, raw: bytes) -> None:
        with self._lock:
            if self.hold:
                self._held.append((pub, raw))
                return
            self._forward(name, pub, raw)

    def _forward(self, name: str, pub: object, raw: bytes) -> None:
        kind = "block" if name == topics.RAW_BLOCKS.name else "detection"
        late = self._late[name]
        for entry in late:
            entry[0] -= 1
        for entry in [e for e in late if e[0] <= 0]:
            late.remove(entry)
            pub.publish(entry[1])
        u = self.rng.random()
        fault = ("dropped" if u < self.p else "duplicated" if u < 2 * self.p
                 else "late" if u < 3 * self.p else "")
        if fault:
            self.faults[f"{kind}_{fault}"] += 1
        self._note(kind, raw, fault)
        if fault == "dropped":
            return
        if fault == "late":
            late.append([LATE_AFTER, raw])
            return
        if fault == "duplicated":
            pub.publish(raw)
        pub.publish(raw)

    def _note(self, kind: str, raw: bytes, fault: str) -> None:
        """Put a relayed message on the timeline: a detection always, a block when the
        blocks had paused longer than ``STALL_S``."""
        now_s = time.monotonic()
        # both messages open with a std_msgs/Header: CDR encapsulation, sec, nanosec
        sec, nsec = struct.unpack_from("<iI", raw, 4)
        if kind == "detection":
            self.timeline.append((now_s, kind, sec * 10**9 + nsec, fault))
            return
        if self._last_block_s is not None and now_s - self._last_block_s > STALL_S:
            self.timeline.append((now_s, "block_stall", sec * 10**9 + nsec,
                                  f"{now_s - self._last_block_s:.3f} s"))
        self._last_block_s = now_s

    def start_holding(self) -> None:
        with self._lock:
            self.hold, self._held_since = True, time.monotonic()

    def release(self) -> None:
        """Forward what was held, in order, at twice the rate it came in (a burst would
        overflow the keep-last histories downstream), then stop holding."""
        gap_s = (time.monotonic() - self._held_since) / 2.0
        while True:
            with self._lock:
                held, self._held = self._held, []
                if not held:
                    self.hold = False
                    return
            pace_s = gap_s / len(held)
            for pub, raw in held:
                pub.publish(raw)
                time.sleep(pace_s)
            gap_s = 0.1  # what came in meanwhile: at once, nearly


def _hog(deadline: float) -> None:
    while time.monotonic() < deadline:
        pass


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _span_ns(truth: TrainTruth) -> tuple[int, int]:
    """The train's time on the site: its axles at x = 0, widened by the time it takes
    to cover ``HEADS_M`` (counter heads included; trains are ``GAP_S`` apart)."""
    stamps = [a.stamp_ns for a in truth.axles]
    margin = round(HEADS_M / max(truth.speed_mps, 1.0) * 1e9)
    return min(stamps) - margin, max(stamps) + margin


def account(truths: Sequence[TrainTruth], reports: Sequence[PassageReport]) -> dict:
    """The soak's figures from what the simulator sent and the estimator reported."""
    matched: dict[int, list[PassageReport]] = {i: [] for i in range(len(truths))}
    phantoms = 0
    for r in reports:
        hits = [i for i, t in enumerate(truths)
                if r.start_ns <= _span_ns(t)[1] and _span_ns(t)[0] < r.end_ns]
        for i in hits:
            matched[i].append(r)
        phantoms += not hits
    weighed = not_weighed = 0
    wrong: list[dict] = []
    zs: list[float] = []
    reasons: Counter[str] = Counter()
    listed: dict[str, list[dict]] = {"doubled_trains": [], "not_weighed_trains": []}
    for i, got in matched.items():
        entry = {"train": truths[i].train_id,
                 "reports": [[r.passage_id, str(r.status), r.reason, [str(f) for f in r.flags]]
                             for r in got]}
        if len(got) > 1:
            listed["doubled_trains"].append(entry)
        if got and not any(r.status == PassageStatus.WEIGHED for r in got):
            listed["not_weighed_trains"].append(entry)
        good = [r for r in got if r.status == PassageStatus.WEIGHED]
        if good:
            weighed += 1
            r = good[0]
            true_n = sum(a.load_n for a in truths[i].axles)
            silent = not (set(r.flags) - INFORMATIONAL)
            z = (r.train.load_n - true_n) / r.train.std_n
            zs.append(z)
            if silent and abs(z) > 5.0:
                wrong.append({"train": truths[i].train_id, "passage": r.passage_id,
                              "err_pct": round(100 * (r.train.load_n / true_n - 1), 3),
                              "z": round(z, 2), "flags": [str(f) for f in r.flags]})
        elif got and all(r.reason for r in got):
            not_weighed += 1
        reasons.update(r.reason for r in got if r.reason)
    return {
        "trains": len(truths), "reported": sum(bool(g) for g in matched.values()),
        "weighed": weighed, "not_weighed_with_reason": not_weighed,
        "lost": sum(not g for g in matched.values()),
        "doubled": sum(len(g) > 1 for g in matched.values()), "phantoms": phantoms,
        "wrong_silently": len(wrong), "wrong_silently_trains": wrong,
        "lost_trains": [truths[i].train_id for i, g in matched.items() if not g],
        "train_z_abs_p50_p99": _quantiles([abs(z) for z in zs], (0.5, 0.99)),
        "reasons": dict(reasons), **listed,
    }


def _quantiles(values: Sequence[float], qs: Sequence[float]) -> list[float] | None:
    if not values:
        return None
    ordered = sorted(values)
    return [round(ordered[min(len(ordered) - 1, int(q * len(ordered)))], 2) for q in qs]


def soak(trains: int, seed: int, p_fault: float, kills: int, speedup: float,
         log_dir: str) -> dict:
    """Run the soak (see the module doc); its figures."""
    rng = random.Random(seed)
    domain_id = quiet_domain_id(os.getpid())
    env = _env(domain_id, log_dir)
    sim_time = ["use_sim_time:=true"]
    nodes = Chain([], {"conditioning": [*sim_time, "wait_for_subscribers:=1"],
                       "estimator": [*sim_time, f"journal_file:={log_dir}/journal.json"]},
                  env=env, log_dir=Path(log_dir))
    remap = [a for t in RELAYED for a in ("-r", f"{t.name}:={SOAK_NS}/{t.name}")]
    sim = Chain(remap, {"sim": [
        f"trains:={trains}", f"seed:={seed}", "set:=['model=a']", f"speedup:={speedup}",
        "traffic.vehicles:=[1, 3]", "traffic.speed_mps:=[12.0, 25.0]",
        "skip_gaps:=false", f"traffic.gap_s:=[{GAP_S[0]}, {GAP_S[1]}]",
        "wait_for_subscribers.truth:=1", "wait_for_subscribers.train_info:=1"]},
        env=env, log_dir=Path(log_dir))
    tap = Tap(domain_id)
    relay = Relay(tap, p_fault, rng)
    deadline = time.monotonic() + 60.0 + trains * 30.0
    hogs = [multiprocessing.Process(target=_hog, args=(deadline,), daemon=True)
            for _ in range(2)]
    kill_at = sorted(rng.sample(range(1, max(2, trains)), min(kills, max(0, trains - 1))))
    deaths, rss, restarts = 0, {"conditioning": [], "estimator": []}, 0
    try:
        for h in hogs:
            h.start()
        nodes.start(["conditioning", "estimator"])
        _wait(lambda: tap.node.count_publishers(topics.PASSAGES.name) >= 1
              and tap.node.count_subscribers(topics.RAW_BLOCKS.name) >= 1
              and tap.node.count_subscribers(topics.AXLE_COUNTER.name) >= 2, 60)
        sim.start(["sim"])
        t_end = None
        while time.monotonic() < deadline:
            n_truths = len(tap.got[topics.TRUTH.name])
            for name, pid in nodes.pids().items():
                kb = _rss_kb(pid)
                if kb is not None:
                    rss[name].append((n_truths, restarts, kb))
            if kill_at and n_truths >= kill_at[0]:
                kill_at.pop(0)
                time.sleep(rng.uniform(0.0, 1.0))
                restarts += 1
                _restart_estimator(nodes, relay, tap)
            polled = {**nodes.poll(), **sim.poll()}
            deaths = sum(code is not None for n, code in polled.items() if n != "sim")
            if polled["sim"] is not None and t_end is None:
                t_end = time.monotonic()
            if deaths or (t_end is not None and time.monotonic() - t_end > 15.0):
                break
            time.sleep(0.5)
        if polled["sim"] not in (None, 0):
            deaths += 1
    finally:
        sim.stop()
        nodes.stop()
        tap.close()
        for h in hogs:
            h.terminate()
    with open(Path(log_dir) / "relay-timeline.jsonl", "w", encoding="utf-8") as f:
        for t_s, kind, stamp_ns, what in relay.timeline:
            f.write(json.dumps({"wall_s": round(t_s, 4), "kind": kind, "stamp_ns": stamp_ns,
                                "fault": what}) + "\n")
    truths = [convert.truth_from_msg(m) for _, _, m in tap.got[topics.TRUTH.name]]
    reports = [convert.report_from_msg(m) for _, _, m in tap.got[topics.PASSAGES.name]]
    out = account(truths, reports)
    out.update(node_deaths=deaths, rss_growth_pct=_growth(rss, trains),
               rss_kb_end={n: v[-1][2] for n, v in rss.items() if v},
               faults_injected={**dict(relay.faults), "estimator_killed": restarts})
    return out


def _restart_estimator(nodes: Chain, relay: Relay, tap: Tap) -> None:
    """SIGKILL the estimator, the relay holding the stream; start a new one and release
    the stream once it has its basis (its /diagnostics say ``basis_ready``)."""
    relay.start_holding()
    nodes.procs["estimator"].kill()
    nodes.procs["estimator"].wait(10)
    if nodes.log_dir is not None:  # keep the killed one's log
        log = nodes.log_dir / "estimator.log"
        if log.exists():
            log.rename(nodes.log_dir / f"estimator-killed-{time.monotonic_ns()}.log")
    since = len(tap.got[topics.DIAGNOSTICS.name])
    nodes.start(["estimator"])

    def ready() -> bool:
        return any(s.name.endswith("/estimator") and kv.key == "basis_ready"
                   and kv.value == "True"
                   for _, _, m in tap.got[topics.DIAGNOSTICS.name][since:]
                   for s in m.status for kv in s.values)

    _wait(ready, 60)
    relay.release()


def _growth(rss: dict[str, list[tuple[int, int, int]]], trains: int) -> float | None:
    """Largest RSS growth (%) of a node from its first sample after the warm-up (a fifth
    of the trains, and since the node's last restart) to its last sample."""
    growth = []
    for samples in rss.values():
        if not samples:
            continue
        last_restart = samples[-1][1]
        since = [kb for n, r, kb in samples if r == last_restart and n >= max(1, trains // 5)]
        if len(since) >= 2:
            growth.append(100.0 * (since[-1] - since[0]) / since[0])
    return round(max(growth), 2) if growth else None


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="wim-bench soak", description=__doc__.split("\n\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--trains", type=int, default=30, help="trains streamed")
    ap.add_argument("--seed", type=int, default=1, help="traffic and fault seed")
    ap.add_argument("--fault-rate", type=float, default=0.002,
                    help="per relayed message: probability of each of drop, duplicate, late")
    ap.add_argument("--kills", type=int, default=2, help="estimator kills and restarts")
    ap.add_argument("--speedup", type=float, default=10.0, help="stream s per wall s")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--log-dir", type=Path, help="keep the node logs here (default: a temp dir)")
    args = ap.parse_args(argv)
    with logs_dir(args.log_dir, "wim-bench-soak-") as tmp:
        t0 = time.monotonic()
        out = soak(args.trains, args.seed, args.fault_rate, args.kills, args.speedup, tmp)
        out["wall_s"] = round(time.monotonic() - t0, 1)
    growth = out["rss_growth_pct"]
    out["goals_met"] = {
        **{f"{k} = 0": out[k] == 0 for k in ("lost", "doubled", "wrong_silently",
                                            "node_deaths")},
        "rss_growth_pct <= 10": growth is not None and growth <= GOALS["rss_growth_pct_max"],
    }
    if args.json:
        print(json_text(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
