"""`wim-bench pipeline`: the ROS chain's figures, measured over DDS with real processes.

    wim-bench pipeline [--json] [--trains N] [--window S]

1. Real time, 1 kHz x 10 channels: the simulator paced on the wall clock streams
   ``--trains`` back-to-back trains (model a, no gaps, so blocks flow all the time);
   CPU of the three node processes together, from /proc/<pid>/stat utime + stime
   over a window of ``--window`` seconds of streaming, in % of one core (goal
   <= 25 %); messages lost = blocks the simulator sent minus blocks the estimator
   took in (from /diagnostics), reports missing = trains minus reports.
2. Latency (same run): per train, the arrival of its report (wall clock) minus the
   end of its passage (``report.end_ns``: when the last axle has left the influence
   zone plus the configured margin; the stamps are on the wall clock); goal
   <= 200 ms. It includes filling the block that holds that moment (up to one
   block, 100 ms at the default 100 samples), the two hops and the solve.
3. As fast as possible with /clock: paper-8 (model e as shipped) streamed flat out
   (``speedup 0``); speed-up = simulated duration of the recording / wall time from
   the first message (the truth) to the report (goal >= 10); also the wall time of
   the whole run including process start-up and the simulation itself.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from wim_estimator.pipeline import Chain, quiet_domain_id
from wim_msgs_py import convert, topics
from wim_msgs_py.cli_io import HelpFormatter, json_text
from wim_msgs_py.nodes import BackgroundNode
from wim_sim.run import run_scenario
from wim_sim.scenario import load_scenario

GOALS = {"cpu_pct_max": 25.0, "speedup_min": 10.0, "latency_ms_max": 200.0}
_TICKS_S = os.sysconf("SC_CLK_TCK")
_WAIT = ["wait_for_subscribers.axle_counter:=2", "wait_for_subscribers.train_info:=1",
         "wait_for_subscribers.truth:=1"]


def cpu_s(pid: int) -> float:
    """User + system CPU time (s) a process has used so far (/proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICKS_S


class Tap(BackgroundNode):
    """An rclpy node of the benchmark that records reports, truths and diagnostics."""

    def __init__(self, domain_id: int) -> None:
        super().__init__("wim_bench_tap", domain_id)
        self.got: dict[str, list[tuple[int, float, object]]] = {}
        for t in (topics.PASSAGES, topics.TRUTH, topics.DIAGNOSTICS):
            self.got[t.name] = []
            self.node.create_subscription(
                t.msg_class(), t.name,
                lambda m, name=t.name: self.got[name].append((time.time_ns(),
                                                              time.monotonic(), m)),
                t.qos_profile())

    def values(self, status_suffix: str, key: str) -> list[str]:
        """Every distinct value of ``key`` in /diagnostics statuses whose name ends so."""
        seen = [kv.value for _, _, msg in self.got[topics.DIAGNOSTICS.name] for s in msg.status
                if s.name.endswith(status_suffix) for kv in s.values if kv.key == key]
        return list(dict.fromkeys(seen))

    def counter(self, status_suffix: str, key: str) -> int:
        """The latest value of ``key`` in a /diagnostics status whose name ends so."""
        value = 0
        for _, _, msg in self.got[topics.DIAGNOSTICS.name]:
            for s in msg.status:
                if s.name.endswith(status_suffix):
                    value = next((int(kv.value) for kv in s.values if kv.key == key), value)
        return value

    def start(self, chain: Chain) -> None:
        """Start ``chain``, the simulator once this tap hears the estimator's reports."""
        chain.start(["conditioning", "estimator"])
        _wait(lambda: self.node.count_publishers(topics.PASSAGES.name) >= 1, 30)
        chain.start(["sim"])


@contextlib.contextmanager
def logs_dir(log_dir: Path | None, prefix: str) -> Iterator[str]:
    """Where a bench's node logs go: ``log_dir`` when given (kept), else a temporary
    directory removed afterwards."""
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
        yield str(log_dir)
        return
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        yield tmp


def _env(domain_id: int, log_dir: str) -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_LOG_DIR=log_dir)
    env.pop("ROS_LOCALHOST_ONLY", None)
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "FASTDDS_BUILTIN_TRANSPORTS",
                                           "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR")})
    return env


def _wait(predicate: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def realtime_figures(trains: int, window_s: float, block_samples: int, domain_id: int,
                     log_dir: str) -> dict:
    """CPU, loss and latency of the chain streaming in real time (see the module doc)."""
    env = _env(domain_id, log_dir)
    sim = [*_WAIT, "realtime:=true", f"trains:={trains}", "seed:=3", "set:=['model=a']",
           "traffic.gap_s:=[0.0, 0.0]", "traffic.vehicles:=[2, 3]",
           f"block_samples:={block_samples}"]
    chain = Chain([], {"sim": sim, "conditioning": ["wait_for_subscribers:=1"]}, env=env,
                  log_dir=Path(log_dir))
    tap = Tap(domain_id)
    try:
        tap.start(chain)
        if not _wait(lambda: tap.got[topics.TRUTH.name], 120):
            raise RuntimeError(f"no train started; logs in {log_dir}")
        time.sleep(2.0)  # past start-up transients (imports, first basis load)
        pids = chain.pids()
        t0, c0 = time.monotonic(), {n: cpu_s(p) for n, p in pids.items()}
        time.sleep(window_s)
        t1, c1 = time.monotonic(), {n: cpu_s(p) for n, p in pids.items()}
        done = _wait(lambda: chain.poll()["sim"] is not None, 300)
        _wait(lambda: len(tap.got[topics.PASSAGES.name]) >= trains, 10)
        time.sleep(2.0)  # the last /diagnostics of every node
        sent = tap.counter("conditioning/node", "blocks_in")
        taken = tap.counter("/estimator", "blocks_in")
        reports = [(wall, convert.report_from_msg(m))
                   for wall, _, m in tap.got[topics.PASSAGES.name]]
        solves = [float(v) for v in tap.values("/estimator", "last_solve_s")]
        axles = [len(r.axles) for _, r in reports]
    finally:
        chain.stop()
        tap.close()
    in_order = [round((wall - r.end_ns) * 1e-6, 1) for wall, r in reports]
    latencies = sorted(in_order)
    per_node = {n: 100.0 * (c1[n] - c0[n]) / (t1 - t0) for n in pids}
    return {
        "trains": trains, "sim_finished": done, "window_s": round(t1 - t0, 2),
        "cpu_pct_total": round(sum(per_node.values()), 2),
        "cpu_pct_per_node": {n: round(v, 2) for n, v in per_node.items()},
        "blocks_conditioned": sent, "blocks_estimated": taken,
        "blocks_lost": sent - taken, "reports": len(reports),
        "reports_missing": trains - len(reports),
        "latency_ms_median": round(latencies[len(latencies) // 2], 1) if latencies else None,
        "latency_ms_max": round(latencies[-1], 1) if latencies else None,
        "latency_ms_per_train": in_order,
        "block_samples": block_samples,
        "solve_ms_max_seen": round(1e3 * max(solves), 1) if solves else None,
        "axles_per_train": axles,
    }


def fast_figures(domain_id: int, log_dir: str) -> dict:
    """Speed-up of paper-8 end to end with /clock, streamed flat out (see the module doc)."""
    env = _env(domain_id, log_dir)
    duration_s = run_scenario(load_scenario("paper-8")).duration_s
    sim_time = ["use_sim_time:=true"]
    chain = Chain([], {"sim": [*_WAIT, "speedup:=0.0"],
                       "conditioning": [*sim_time, "wait_for_subscribers:=1"],
                       "estimator": sim_time}, env=env, log_dir=Path(log_dir))
    tap = Tap(domain_id)
    try:
        start = time.monotonic()
        tap.start(chain)
        ok = _wait(lambda: tap.got[topics.PASSAGES.name], 120)
        end = time.monotonic()
    finally:
        chain.stop()
        tap.close()
    if not ok:
        raise RuntimeError(f"no paper-8 report; logs in {log_dir}")
    first = tap.got[topics.TRUTH.name][0][1]
    report_at = tap.got[topics.PASSAGES.name][0][1]
    stream_s = report_at - first
    return {
        "recording_s": round(duration_s, 3), "stream_to_report_s": round(stream_s, 3),
        "speedup": round(duration_s / stream_s, 1),
        "whole_run_s": round(end - start, 2),
        "speedup_whole_run": round(duration_s / (end - start), 2),
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="wim-bench pipeline", description=__doc__.split("\n\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--trains", type=int, default=8, help="real-time trains (back to back)")
    ap.add_argument("--window", type=float, default=15.0, help="CPU window (s)")
    ap.add_argument("--block-samples", type=int, default=100, help="samples per block")
    ap.add_argument("--log-dir", type=Path, help="keep the node logs here (default: a temp dir)")
    args = ap.parse_args(argv)
    with logs_dir(args.log_dir, "wim-bench-pipeline-") as tmp:
        fast = fast_figures(quiet_domain_id(os.getpid()), tmp)
        rt = realtime_figures(args.trains, args.window, args.block_samples,
                              quiet_domain_id(os.getpid() + 1), tmp)
    goals = {
        "cpu_pct_total <= 25": rt["cpu_pct_total"] <= GOALS["cpu_pct_max"],
        "no block lost": rt["blocks_lost"] == 0 and rt["reports_missing"] == 0,
        "speedup >= 10": fast["speedup"] >= GOALS["speedup_min"],
        "latency_ms_max <= 200": (rt["latency_ms_max"] is not None
                                  and rt["latency_ms_max"] <= GOALS["latency_ms_max"]),
    }
    out = {"realtime": rt, "fast": fast, "goals_met": goals}
    if args.json:
        print(json_text(out))
    else:
        print("real time, 1 kHz x 10 channels:")
        for k, v in rt.items():
            print(f"  {k}: {v}")
        print("as fast as possible with /clock (paper-8):")
        for k, v in fast.items():
            print(f"  {k}: {v}")
        for k, v in goals.items():
            print(f"goal {k}: {'met' if v else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
