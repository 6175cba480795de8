"""The replay loop on a real rclpy node (no peer needed): topic choice, start offset, loop."""

from __future__ import annotations

import os
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from wim_msgs_py.bag import BagReader, BagWriter
from wim_msgs_py.replay import Player

N = 10
STEP_NS = 2_000_000


@pytest.fixture(scope="module")
def node():
    context = Context()
    rclpy.init(context=context, domain_id=1 + (os.getpid() * 13) % 200)
    node = rclpy.create_node("test_replay", context=context)
    yield node
    node.destroy_node()
    context.try_shutdown()


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "bag"
    with BagWriter(path) as writer:
        writer.add_topic("/a", "std_msgs/msg/String")
        writer.add_topic("/b", "std_msgs/msg/String")
        for i in range(N):
            writer.write("/a" if i % 2 else "/b", serialize_message(String(data=str(i))),
                         1_000 + i * STEP_NS)
    return path


def test_plays_every_message_once_per_topic(node, bag):
    report = Player(node, BagReader(bag)).play(rate=1.0)
    assert report.counts == {"/a": N // 2, "/b": N // 2} and report.messages == N
    assert report.loops == 1 and not report.stopped
    assert report.bag_span_s == pytest.approx((N - 1) * STEP_NS / 1e9)
    assert report.wall_s >= report.bag_span_s  # never faster than the schedule


def test_topics_and_start_offset_select_messages(node, bag):
    player = Player(node, BagReader(bag), topics=["/a", "/missing"])
    assert "/missing" in player.report_skipped
    report = player.play(rate=4.0, start_offset_s=4 * STEP_NS / 1e9)
    # /a holds the odd messages; from message 4 on: 5, 7, 9.
    assert report.counts == {"/a": 3}


def test_loop_repeats_until_stopped(node, bag):
    t_stop = time.monotonic() + 0.3
    report = Player(node, BagReader(bag)).play(
        rate=1.0, loop=True, should_stop=lambda: time.monotonic() > t_stop)
    assert report.stopped and report.loops >= 2
    assert (report.loops - 1) * N <= report.messages <= report.loops * N
