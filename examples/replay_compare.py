"""Replay a recorded bag through the conditioning and estimator nodes and compare the
reports they publish with those recorded in the bag.

    python examples/replay_compare.py BAG [--tolerance PCT] [--rate R]

BAG was recorded with the reports (``wim-pipeline ... --record BAG``, or
``wim-record`` next to a running estimator). The script starts the two nodes on
simulated time, replays the bag's inputs (raw blocks, axle counter, RFID, site)
with ``/clock``, listens to ``wim/passages`` and prints, per recorded report, the
largest axle-load difference. Exit 0 when every recorded passage is reported
again within ``--tolerance`` % on every axle, 1 otherwise.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from rclpy.node import Node

from wim_msgs_py import convert, topics
from wim_msgs_py.bag import BagReader
from wim_msgs_py.bagio import read_records_bag

INPUTS = (topics.RAW_BLOCKS, topics.AXLE_COUNTER, topics.TRAIN_INFO, topics.SITE)


def start(module: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", module, *args], start_new_session=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("bag", type=Path)
    parser.add_argument("--tolerance", type=float, default=0.1, metavar="PCT",
                        help="largest axle-load difference accepted (%% of the load)")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="replay speed factor (faster on a loaded machine may split a "
                             "passage: its blocks then come late against the counter)")
    parser.add_argument("--timeout", type=float, default=120.0, help="give up after S s")
    opts = parser.parse_args()
    recorded = read_records_bag(opts.bag).reports
    if not recorded:
        print(f"{opts.bag}: no report recorded on wim/passages", file=sys.stderr)
        return 2
    in_bag = BagReader(opts.bag).topics
    replayed = [f"/{t.name}" for t in INPUTS if f"/{t.name}" in in_bag]

    rclpy.init()
    node = Node("wim_replay_compare")
    got = []
    node.create_subscription(topics.PASSAGES.msg_class(), topics.PASSAGES.name,
                             lambda m: got.append(convert.report_from_msg(m)),
                             topics.PASSAGES.qos_profile())
    nodes = [start(m, "--ros-args", "-p", "use_sim_time:=true", "--log-level", "warn")
             for m in ("wim_estimator.conditioning_node", "wim_estimator.estimator_node")]
    replay = None
    try:
        deadline = time.monotonic() + 30
        while node.count_publishers(topics.PASSAGES.name) < 1 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        replay = start("wim_msgs_py.replay", str(opts.bag), "--clock", "--rate", str(opts.rate),
                       "--topics", *replayed, "--wait-for-subscribers", "1")
        deadline = time.monotonic() + opts.timeout
        while len(got) < len(recorded) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        for p in [replay, *nodes]:
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(10)
        node.destroy_node()
        rclpy.try_shutdown()

    again = {r.passage_id: r for r in got}
    ok = True
    for r in recorded:
        new = again.get(r.passage_id)
        if new is None or len(new.axles) != len(r.axles):
            print(f"{r.passage_id}: not reported again" if new is None else
                  f"{r.passage_id}: {len(new.axles)} axles, recorded {len(r.axles)}")
            ok = False
            continue
        worst = max(abs(b.load_n / a.load_n - 1) * 100 for a, b in zip(r.axles, new.axles,
                                                                          strict=True))
        ok &= worst <= opts.tolerance
        print(f"{r.passage_id}: {len(r.axles)} axles, largest difference {worst:.4f} % "
              f"({'ok' if worst <= opts.tolerance else 'beyond'} {opts.tolerance:g} %)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
