"""Print every passage report and alarm a WIM site publishes.

    python examples/listen_passages.py [--count N] [--ros-args -r __ns:=/site_a]

One line per train (speed, axles, gross mass, standard error), one per vehicle,
one per alarm. ``--count N`` exits after N reports (0: until Ctrl-C).
"""

from __future__ import annotations

import argparse
import sys

import rclpy
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from wim_msgs_py import convert, topics

T = 9.80665 * 1000.0  # N per tonne


def main() -> int:
    args = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    args.add_argument("--count", type=int, default=0, help="exit after N reports (0: never)")
    opts = args.parse_args(remove_ros_args(sys.argv)[1:])
    rclpy.init(args=sys.argv)
    node = Node("wim_listener")
    reports = []

    def on_report(msg: object) -> None:
        r = convert.report_from_msg(msg)
        reports.append(r)
        print(f"passage {r.passage_id}: {r.speed_mps * 3.6:.1f} km/h, {len(r.axles)} axles, "
              f"{r.train.load_n / T:.2f} t (std {r.train.std_n / T:.2f} t)", flush=True)
        for v in r.vehicles:
            print(f"  vehicle {v.index} {v.vehicle_id}: {v.load_n / T:.2f} t", flush=True)

    def on_alarms(msg: object) -> None:
        for a in convert.alarms_from_msg(msg):
            print(f"ALARM {a.severity} {a.kind}: {a.message}", flush=True)

    node.create_subscription(topics.PASSAGES.msg_class(), topics.PASSAGES.name, on_report,
                             topics.PASSAGES.qos_profile())
    node.create_subscription(topics.ALARMS.msg_class(), topics.ALARMS.name, on_alarms,
                             topics.ALARMS.qos_profile())
    try:
        while rclpy.ok() and (opts.count == 0 or len(reports) < opts.count):
            rclpy.spin_once(node, timeout_sec=0.1)
        rclpy.spin_once(node, timeout_sec=0.5)  # the alarms sent right after the last report
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
