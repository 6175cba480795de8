"""wim-fleet as a user runs it: certificates, the central as its own process, a site
delivering to it, then the questions, as text and CSV, on the central and the site."""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import time

import psycopg
import pytest

from wim_fleet.cli import main
from wim_fleet.delivery import SiteLink
from wim_fleet.rows import G_MPS2, passage_entry, vehicle_entry
from wim_fleet.sitestore import SiteStore
from wim_fleet.traffic import make_fleet, site_traffic

TRAFFIC = site_traffic("site_c", 5, make_fleet(20, seed=5), seed=3, wagons_per_train=(2, 4))


def _run(capsys, *argv: str) -> str:
    assert main(list(argv)) == 0
    return capsys.readouterr().out


def test_a_site_delivers_to_the_central_process_and_both_answer(capsys, tmp_path, fresh_db,
                                                                endpoint):
    certs = tmp_path / "certs"
    assert "central:" in _run(capsys, "certs", str(certs), "site_c")
    central = subprocess.Popen(
        [sys.executable, "-m", "wim_fleet.cli", "--dsn", fresh_db, "central", "--listen",
         endpoint, "--certs", str(certs), "site_c"], start_new_session=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    store = SiteStore(tmp_path / "c.db", "site_c")
    link = SiteLink.from_cert_dir(store, certs, endpoint)
    try:
        for doc, reads in TRAFFIC:
            store.add_many([*(vehicle_entry(r, "site_c") for r in reads), passage_entry(doc)])
        link.announce()
        deadline = time.monotonic() + 30
        with psycopg.connect(fresh_db, autocommit=True) as conn:
            while True:
                try:
                    n = conn.execute("SELECT count(*) FROM passages").fetchone()[0]
                except psycopg.errors.UndefinedTable:
                    n = 0
                if n == len(TRAFFIC):
                    break
                assert time.monotonic() < deadline and central.poll() is None, "no delivery"
                time.sleep(0.1)
    finally:
        link.close()
        os.killpg(central.pid, signal.SIGTERM)
        assert central.wait(20) == 0
    for where in (["--dsn", fresh_db], ["--db", str(store.path)]):
        tonnage = list(csv.DictReader(io.StringIO(_run(capsys, *where, "--csv", "tonnage",
                                                       "--period", "year"))))
        total_t = sum(a["load_n"] for d, _ in TRAFFIC for a in json.loads(d)["axles"]) / G_MPS2
        assert float(tonnage[0]["tonnes"]) * 1000 == pytest.approx(total_t, rel=1e-9)
        assert int(tonnage[0]["trains"]) == len(TRAFFIC)
        first = json.loads(TRAFFIC[0][0])
        text = _run(capsys, *where, "train", first["passage_id"])
        assert "# axles" in text and first["vehicles"][0]["vehicle_id"] in text
        wagon = first["vehicles"][0]["vehicle_id"]
        rows = list(csv.DictReader(io.StringIO(_run(capsys, *where, "--csv", "vehicle", wagon))))
        assert len(rows) == sum(v["vehicle_id"] == wagon for d, _ in TRAFFIC
                                for v in json.loads(d)["vehicles"])
        assert rows[0]["stamp_utc"].endswith("Z")
        assert "vehicle_type" in _run(capsys, *where, "rankings", "--by", "type")
    assert main(["--db", str(store.path), "train", "nothing"]) == 1
