"""The dashboard in a real headless Chromium (Debian's, driven by Playwright), served
by a site over its SQLite store and by the central over PostgreSQL as the read-only
role: pages, links, plots drawn, tables matching the reports, hostile ids escaped."""

from __future__ import annotations

import json
import shutil
import threading
from collections.abc import Iterator

import psycopg
import pytest

from wim_fleet.central import CentralStore
from wim_fleet.dashboard import make_server
from wim_fleet.queries import Db
from wim_fleet.rows import passage_entry, vehicle_entry
from wim_fleet.sitestore import SiteStore, open_sqlite
from wim_fleet.traffic import make_fleet, site_traffic

CHROMIUM = "/usr/bin/chromium"
FLEET = make_fleet(30, seed=11)
TRAFFIC = site_traffic("site_d", 6, FLEET, seed=2, wagons_per_train=(3, 6),
                       impact_channels=True)
HOSTILE = "<script>window.pwned=1</script>"


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    if shutil.which("chromium") is None:
        pytest.skip("Debian's chromium is not installed and could not be (./scripts/test "
                    "installs it as root with apt-get)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run"])
        yield b
        b.close()


def _entries() -> list:
    out = []
    for i, (doc, reads) in enumerate(TRAFFIC):
        if i == 0:  # an RFID tag can say anything: the page must show it, not run it
            d = json.loads(doc)
            d["vehicles"][0]["vehicle_id"] = HOSTILE
            doc = json.dumps(d)
        out += [vehicle_entry(r, "site_d") for r in reads]
        out.append(passage_entry(doc))
    return out


@pytest.fixture(params=["site", "central"])
def dashboard(request, tmp_path, pg) -> Iterator[str]:
    store = SiteStore(tmp_path / "d.db", "site_d")
    store.add_many(_entries())
    if request.param == "site":
        path = store.path

        def connect() -> Db:
            return Db(open_sqlite(path))
    else:
        dbname = f"dash_{tmp_path.name.replace('-', '_')[-30:]}".lower()
        with psycopg.connect(pg.dsn(), autocommit=True) as conn:
            conn.execute(f"CREATE DATABASE {dbname}")
        central = CentralStore(pg.dsn(dbname=dbname))
        central.add_site("site_d", "pw")
        central.ingest("site_d", store.entries_after(0, 10_000))
        central.set_dashboard_password("dash")
        central.close()

        def connect() -> Db:
            return Db(psycopg.connect(pg.dsn("wim_dashboard", "dash", dbname), autocommit=True))
    server = make_server(connect, "127.0.0.1", 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    store.close()


def test_pages_in_a_real_browser(browser, dashboard):
    page = browser.new_page()
    page.set_default_timeout(120_000)  # a loaded CI machine: what is checked is content
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(dashboard + "/")
    page.wait_for_selector("#tonnage .main-svg")  # plotly drew the tonnage chart
    assert page.locator("#trains tr").count() == len(TRAFFIC) + 1
    first = json.loads(TRAFFIC[0][0])
    page.click(f"#trains a:text('{first['passage_id']}')")
    page.wait_for_selector("#axle-loads .main-svg")
    assert page.locator("#axles tr").count() == len(first["axles"]) + 1
    assert page.locator("#vehicles tr").count() == len(first["vehicles"]) + 1
    # The plot has one bar per axle, as tall as the axle's load in the report.
    bars = page.evaluate("document.getElementById('axle-loads').data[0].y")
    assert bars == pytest.approx([a["load_n"] / 9806.65 for a in first["axles"]], rel=1e-12)
    assert page.evaluate("window.pwned") is None
    assert HOSTILE in page.locator("#vehicles").inner_text()
    # The passage plot: every measured wheel's impact peak, as the report gives it.
    traces = page.evaluate("document.getElementById('passage-plot').data.map("
                           "t => [t.name, t.y])")
    peaks = dict(traces)["left impact peak"]
    assert peaks == pytest.approx([w["peak_force_n"] / 1000 for w in first["wheels"]
                                   if w["rail"] == "left"], rel=1e-12)
    assert page.locator("#wheels tr").count() == len(first["wheels"]) + 1
    # A wagon's history across its passages.
    wagon = first["vehicles"][1]["vehicle_id"]
    page.click(f"#vehicles a:text('{wagon}')")
    page.wait_for_selector("#history .main-svg")
    n = sum(v["vehicle_id"] == wagon for d, _ in TRAFFIC for v in json.loads(d)["vehicles"])
    assert page.locator("#history tr").count() == n + 1
    # Its wheels' trend: one line per wheel, the dynamic ratios of the reports in order.
    page.wait_for_selector("#wheel-trend .main-svg")
    lines = dict(page.evaluate("document.getElementById('wheel-trend').data.map("
                               "t => [t.name, t.y])"))
    assert len(lines) == 8  # four axles, two rails
    ratios = [w["dynamic_ratio"] for d, _ in TRAFFIC for w in json.loads(d)["wheels"]
              if (w["vehicle_id"], w["vehicle_axle"], w["rail"]) == (wagon, 1, "right")]
    assert lines["axle 1 right"] == pytest.approx(ratios, rel=1e-12)
    page.goto(dashboard + "/health")
    page.wait_for_selector("#health .main-svg")
    response = page.goto(dashboard + "/train/nothing-here")
    assert response.status == 404
    assert errors == []
    page.close()
