"""Over DDS: `wim-record --all-wim --namespace /site_a` records that site's topics and
not another site's."""

from __future__ import annotations

import pytest
from conftest import wait_until
from std_msgs.msg import String

from wim_msgs_py import topics
from wim_msgs_py.bag import BagReader


@pytest.mark.timeout(90)
def test_namespace_records_that_site_only(procs, listener, tmp_path):
    bag = tmp_path / "bag"
    procs.start("rec", ["-m", "wim_msgs_py.recorder", "--all-wim", "--namespace", "site_a",
                        "-o", str(bag), "--discovery-interval", "0.2"])
    qos = topics.SITE.qos_profile()
    mine = listener.publisher("/site_a/wim/site", String, qos)
    other = listener.publisher("/site_b/wim/site", String, qos)
    bare = listener.publisher("/wim/site", String, qos)
    listener.wait_for_subscribers("/site_a/wim/site", 1, timeout_s=30)
    for pub, text in ((mine, "a"), (other, "b"), (bare, "none")):
        pub.publish(String(data=text))
    wait_until(lambda: mine.wait_for_all_acked(), 10, "the recorder's ack")
    assert procs.stop("rec") == 0, procs.log("rec")
    reader = BagReader(bag)
    assert set(reader.topics) == {"/site_a/wim/site"}
    assert reader.message_count == 1
