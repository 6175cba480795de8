"""A data-acquisition driver skeleton: what a real site's driver publishes, per
docs/interfaces.md, with a fake acquisition card standing in for the hardware.

    python examples/acquisition_driver.py [--blocks N] [--wait-for-subscribers N]
                                          [--ros-args -r __ns:=/site_a]

Publishes the site description once (``wim/site``, latched), then every 0.1 s a
block of 100 samples of the 10 load cells (``wim/load_cells/raw``), and one
``wim/axle_counter`` detection per axle and counter head as the fake train
passes. Replace `FakeCard` by the card's own reads: ``read_block`` returns the
acquisition time of the first sample (ns, the card's clock disciplined to the
site's time) and the samples, in N, shaped (channels, samples); ``detections``
the counter's events of that interval. ``--blocks N`` stops after N blocks (0:
until Ctrl-C).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from wim_msgs_py import convert, topics
from wim_msgs_py.records import AxleDetection, ChannelInfo, SampleBlock, SiteInfo

RATE_HZ = 1000.0
BLOCK = 100  # samples per block: 0.1 s
SITE = SiteInfo(
    site_id="example-site",
    channels=tuple(ChannelInfo(f"lc_l_{j:02d}", 0.6 * j, "left") for j in range(10)),
    sample_rate_hz=RATE_HZ,
    counter_heads_x_m={"entry": -10.0, "exit": 15.4},
    rfid_x_m=-20.0,
)


class FakeCard:
    """A pretend acquisition card: a 4-axle wagon at 20 m/s crosses the cells, each
    cell reads a bell of 40 % of the wheel load as an axle passes, plus noise."""

    def __init__(self, start_ns: int, seed: int = 0) -> None:
        self.start_ns = start_ns
        self.rng = np.random.default_rng(seed)
        self.speed_mps = 20.0
        self.axle_offsets_m = np.array([0.0, 1.8, 8.8, 10.6])
        self.wheel_load_n = 100e3
        self.x0_m = -12.0  # the first axle at t = 0
        self.k = 0  # samples read so far
        self.cells_x_m = np.array([c.x_m for c in SITE.channels])

    def read_block(self) -> tuple[int, np.ndarray]:
        t_s = (self.k + np.arange(BLOCK)) / RATE_HZ
        x_m = self.x0_m + self.speed_mps * t_s[None, :] - self.axle_offsets_m[:, None]
        d = x_m[None, :, :] - self.cells_x_m[:, None, None]  # (cells, axles, samples)
        data = 0.4 * self.wheel_load_n * np.exp(-(d / 0.6) ** 2).sum(axis=1)
        data += self.rng.normal(0.0, 500.0, data.shape)
        stamp_ns = self.start_ns + round(self.k * 1e9 / RATE_HZ)
        self.k += BLOCK
        return stamp_ns, data

    def detections(self, from_ns: int, to_ns: int) -> list[AxleDetection]:
        out = []
        for head, x_head in SITE.counter_heads_x_m.items():
            for i, offset in enumerate(self.axle_offsets_m):
                t_ns = self.start_ns + round((x_head + offset - self.x0_m) / self.speed_mps
                                             * 1e9)
                if from_ns <= t_ns < to_ns:
                    out.append(AxleDetection(t_ns, head, i))
        return sorted(out, key=lambda d: d.stamp_ns)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--blocks", type=int, default=0, help="stop after N blocks (0: never)")
    parser.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                        help="start once the blocks have N subscribers (at most 10 s)")
    opts = parser.parse_args(remove_ros_args(sys.argv)[1:])
    rclpy.init(args=sys.argv)
    node = Node("wim_driver")
    pub = {t.name: node.create_publisher(t.msg_class(), t.name, t.qos_profile())
           for t in (topics.SITE, topics.RAW_BLOCKS, topics.AXLE_COUNTER)}
    pub[topics.SITE.name].publish(convert.site_to_msg(SITE))
    deadline = time.monotonic() + 10.0
    while (node.count_subscribers(topics.RAW_BLOCKS.name) < opts.wait_for_subscribers
           and time.monotonic() < deadline):
        time.sleep(0.05)
    card = FakeCard(node.get_clock().now().nanoseconds)
    sent = 0
    try:
        while rclpy.ok() and (opts.blocks == 0 or sent < opts.blocks):
            stamp_ns, data = card.read_block()
            end_ns = stamp_ns + round(BLOCK * 1e9 / RATE_HZ)
            for det in card.detections(stamp_ns, end_ns):
                pub[topics.AXLE_COUNTER.name].publish(convert.detection_to_msg(det))
            block = SampleBlock(stamp_ns, RATE_HZ, SITE.channel_names, data)
            pub[topics.RAW_BLOCKS.name].publish(convert.block_to_msg(block))
            sent += 1
            time.sleep(BLOCK / RATE_HZ)  # a real card blocks in its read until the data are in
        for p in pub.values():  # reliable: let every subscriber have the last ones
            p.wait_for_all_acked(Duration(seconds=2))
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
