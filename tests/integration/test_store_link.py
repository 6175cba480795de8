"""The store node's link through ROS: a real wim-store-node process keeps the reports
published on wim/passages over DDS and serves them over zenoh (TLS, mTLS, access
control) to a central writing into a real PostgreSQL, where they arrive once each,
byte for byte, with their wheels."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator

import psycopg
import pytest
import zenoh
from conftest import wait_until
from std_msgs.msg import String

from wim_fleet.central import CentralStore
from wim_fleet.certs import CertAuthority
from wim_fleet.delivery import Collector
from wim_fleet.links import router_config
from wim_fleet.pgserver import PostgresServer, find_bin_dir
from wim_fleet.traffic import make_fleet, site_traffic
from wim_msgs_py import topics

SITE = "site_s"
DOCS = [d for d, _ in site_traffic(SITE, 3, make_fleet(20, seed=3), seed=4,
                                   wagons_per_train=(2, 3), impact_channels=True)]


@pytest.fixture
def central_db() -> Iterator[str]:
    if find_bin_dir() is None:
        pytest.fail("PostgreSQL is not installed: ./scripts/test installs it (apt-get)")
    with PostgresServer() as server:
        yield server.dsn()


def _endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tls/localhost:{s.getsockname()[1]}"


def test_reports_published_over_dds_reach_the_central_over_zenoh(procs, listener, tmp_path,
                                                                 central_db):
    certs = tmp_path / "certs"
    ca = CertAuthority(certs)
    ca.issue(SITE)
    endpoint = _endpoint()
    router = zenoh.open(router_config(ca.issue("central"), endpoint, [SITE]))
    store = CentralStore(central_db)
    store.add_site(SITE, "pw")
    collector = Collector(store, router, [SITE])
    reader = psycopg.connect(central_db, autocommit=True)
    try:
        passages = listener.publisher(topics.PASSAGES.name, String,
                                      topics.PASSAGES.qos_profile())
        procs.start("store", ["-m", "wim_fleet.store_node", "--ros-args",
                              "-p", f"site_id:={SITE}", "-p", f"database:={tmp_path / 's.db'}",
                              "-p", f"link.connect:={endpoint}",
                              "-p", f"link.cert_dir:={certs}"])
        listener.wait_for_subscribers(topics.PASSAGES.name, 1)

        def delivered() -> bool:
            # Published again until kept (the first samples may precede the match; the
            # store and the central both ignore what they already hold).
            for doc in DOCS:
                passages.publish(String(data=doc))
            return reader.execute("SELECT count(*) FROM passages").fetchone()[0] == len(DOCS)

        wait_until(delivered, 60, "every report at the central")
        bodies = [r[0] for r in reader.execute(
            "SELECT body FROM journal WHERE site_id = %s AND kind = 'passage' ORDER BY seq",
            (SITE,))]
        assert bodies == DOCS  # once each, in order, byte for byte
        wheels = reader.execute("SELECT count(*) FROM wheels WHERE site_id = %s",
                                (SITE,)).fetchone()[0]
        assert wheels == sum(len(json.loads(d)["wheels"]) for d in DOCS) > 0
        assert procs.stop("store") == 0
        assert "Traceback" not in procs.log("store")
    finally:
        reader.close()
        collector.close()
        store.close()
        router.close()
