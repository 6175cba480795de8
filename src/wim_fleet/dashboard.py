"""The dashboard: a few HTML pages over the shared queries, served by the central
(over PostgreSQL, as the read-only role) or by a site for itself (its SQLite store).

    /                      latest trains, tonnage per site and day, the sites
    /train/<passage_id>    one train: the passage plot (wheel loads and impact peaks
                           along the train), axle loads, vehicle, axle, wheel tables, alarms
    /vehicle/<vehicle_id>  a vehicle's history across the sites (plot and table) and its
                           wheels' impact trend (dynamic ratio per wheel over time)
    /health[?site=S]       the sites' health statuses over time
    /static/plotly.min.js  the plotting library (plotly, served from its package)

Plots are plotly figures, written as plotly's figure dicts and serialized by
``plotly.io`` without the ``graph_objects`` layer (which validates every call:
~15 ms a figure, most of a train page's time); every text from the database is
HTML-escaped (a vehicle id comes from an RFID tag: anyone can write one).
"""

from __future__ import annotations

import html
import queue
import sqlite3
import threading
import time
import urllib.parse
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

import plotly.io as pio

from wim_fleet import queries
from wim_fleet.queries import Db, Table, iso_utc
from wim_fleet.rows import G_MPS2

PLOTLY_JS = "/static/plotly.min.js"
_STYLE = """body{font-family:sans-serif;margin:1.5em;color:#222}table{border-collapse:collapse;
font-size:13px;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}
th{background:#eee}td.t{text-align:left}nav a{margin-right:1em}.warn{background:#fff3c4}
.error{background:#ffd0d0}"""


def _iso(stamp_ns: Any) -> str:
    return iso_utc(stamp_ns) if isinstance(stamp_ns, int) else ""


def _fmt(column: str, value: Any) -> str:
    if value is None:
        return ""
    if column.endswith("_ns"):
        return _iso(value)
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1e-2 else f"{value:.3f}"
    return html.escape(str(value))


def table_html(table: Table, links: dict[str, Callable[[Any], str]] | None = None,
               table_id: str = "") -> str:
    """``table`` as an HTML table; ``links`` maps a column to the URL of its cells."""
    links = links or {}
    head = "".join(f"<th>{html.escape(c.removesuffix('_ns'))}</th>" for c in table.columns)
    body = []
    for row in table.rows:
        cells = []
        for c, v in zip(table.columns, row, strict=True):
            text = _fmt(c, v)
            css = " class='t'" if isinstance(v, str) else ""
            if c in links and v is not None:
                text = f"<a href='{html.escape(links[c](v))}'>{text}</a>"
            level = v if c in ("level", "severity") and v in ("warn", "error") else ""
            css = f" class='{level}'" if level else css
            cells.append(f"<td{css}>{text}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    ident = f" id='{table_id}'" if table_id else ""
    return f"<table{ident}><tr>{head}</tr>{''.join(body)}</table>"


def _page(title: str, body: str) -> str:
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
            f"</title><script src='{PLOTLY_JS}'></script><style>{_STYLE}</style></head><body>"
            "<nav><a href='/'>trains</a><a href='/health'>health</a></nav>"
            f"<h1>{html.escape(title)}</h1>{body}</body></html>")


Figure = dict[str, Any]  # a plotly figure: {"data": [trace, ...], "layout": {...}}


def _figure(traces: list[dict[str, Any]], title: str, x: str = "", y: str = "",
            **layout: Any) -> Figure:
    """A plotly figure of ``traces`` (plotly trace dicts) with its titles."""
    return {"data": traces, "layout": {"title": {"text": title},
                                       "xaxis": {"title": {"text": x}},
                                       "yaxis": {"title": {"text": y}}, **layout}}


def _plot(fig: Figure, div_id: str) -> str:
    fig["layout"].update(height=320, margin={"l": 50, "r": 20, "t": 30, "b": 40})
    return pio.to_html(fig, validate=False, full_html=False, include_plotlyjs=False,
                       div_id=div_id)


def _url(prefix: str) -> Callable[[Any], str]:
    return lambda v: f"{prefix}{urllib.parse.quote(str(v), safe='')}"


def home_page(db: Db) -> str:
    trains = queries.latest_trains(db, limit=50)
    day = queries.tonnage(db, queries.NS_PER_DAY).dicts()
    bars = []
    for site in sorted({r["site_id"] for r in day}):
        rows = [r for r in day if r["site_id"] == site]
        bars.append({"type": "bar", "x": [_iso(r["period_start_ns"]) for r in rows],
                     "y": [r["tonnes"] for r in rows], "name": site})
    fig = _figure(bars, "tonnage", y="t per day", barmode="stack")
    return _page("latest trains", _plot(fig, "tonnage") + table_html(
        trains, {"passage_id": _url("/train/")}, "trains") + "<h2>sites</h2>" + table_html(
        queries.sites(db), {"site_id": lambda s: f"/health?site={urllib.parse.quote(s)}"}))


def train_page(db: Db, passage_id: str) -> tuple[int, str]:
    page = queries.train(db, passage_id)
    if not page.passage.rows:
        return 404, _page("no such train", f"<p>no passage {html.escape(passage_id)}</p>")
    axles = page.axles.dicts()
    fig = _figure([{"type": "bar", "x": [a["axle_index"] for a in axles],
                    "y": [a["load_t"] for a in axles], "name": "axle load (±2σ)",
                    "error_y": {"type": "data",
                                "array": [2 * (a["std_t"] or 0) for a in axles]}}],
                  "axle loads", "axle", "t")
    impact = page.passage.dicts()[0].get("impact_status", "")
    wheels = (table_html(page.wheels, table_id="wheels") if page.wheels.rows else
              f"<p id='wheels'>wheels {queries.NOT_MEASURED} ({html.escape(impact)})</p>")
    body = (table_html(page.passage, table_id="passage")
            + _plot(passage_figure(page), "passage-plot") + _plot(fig, "axle-loads")
            + "<h2>vehicles</h2>" + table_html(page.vehicles,
                                               {"vehicle_id": _url("/vehicle/")}, "vehicles")
            + "<h2>alarms</h2>" + table_html(page.alarms, table_id="alarms")
            + "<h2>wheels</h2>" + wheels
            + "<h2>axles</h2>" + table_html(page.axles, {"vehicle_id": _url("/vehicle/")},
                                            "axles"))
    return 200, _page(f"train {passage_id}", body)


def passage_figure(page: queries.TrainPage) -> Figure:
    """The passage along the train: each wheel's static load (kN) at the time its axle
    crossed the site (s from the first axle), the impact channels' peak force of each
    measured wheel above it, the vehicles as bands. From the report: the raw signals
    are not kept by the store."""
    axles = page.axles.dicts()
    title = "the passage: wheel loads and impact peaks"
    if not axles:
        return _figure([], title)
    t0 = min(a["stamp_ns"] for a in axles)
    at_s = {a["axle_index"]: (a["stamp_ns"] - t0) / 1e9 for a in axles}
    kn = G_MPS2  # a tonne-force in kN
    traces = []
    for rail in ("left", "right"):
        mine = [a for a in axles if a[f"{rail}_t"] is not None]
        traces.append({"type": "scatter", "x": [at_s[a["axle_index"]] for a in mine],
                       "y": [a[f"{rail}_t"] * kn for a in mine], "mode": "markers",
                       "marker": {"symbol": "line-ew-open", "size": 14},
                       "name": f"{rail} static"})
    if not any(a["left_t"] is not None for a in axles):  # one rail: the axle loads
        traces.append({"type": "scatter", "x": [at_s[a["axle_index"]] for a in axles],
                       "y": [a["load_t"] * kn for a in axles], "mode": "markers",
                       "name": "axle load"})
    wheels = page.wheels.dicts()
    for rail in ("left", "right"):
        mine = [w for w in wheels if w["rail"] == rail and w["peak_kn"] is not None]
        if mine:
            traces.append({"type": "scatter", "x": [at_s.get(w["axle_index"]) for w in mine],
                           "y": [w["peak_kn"] for w in mine], "mode": "markers",
                           "text": [w["wheel_class"] for w in mine],
                           "name": f"{rail} impact peak"})
    by_vehicle: dict[int, list[float]] = {}
    for a in axles:
        by_vehicle.setdefault(a["vehicle_index"], []).append(at_s[a["axle_index"]])
    bands = [{"type": "rect", "xref": "x", "yref": "paper", "x0": min(times) - 0.1,
              "x1": max(times) + 0.1, "y0": 0, "y1": 1, "line": {"width": 0},
              "opacity": 0.08, "fillcolor": "#444" if k % 2 else "#48c"}
             for k, (_, times) in enumerate(sorted(by_vehicle.items()))]
    return _figure(traces, title, "s from the first axle", "kN", shapes=bands)


def vehicle_page(db: Db, vehicle_id: str) -> str:
    hist = queries.vehicle_history(db, vehicle_id)
    rows = hist.dicts()
    masses = []
    for site in sorted({r["site_id"] for r in rows}):
        mine = [r for r in rows if r["site_id"] == site]
        masses.append({"type": "scatter", "x": [_iso(r["stamp_ns"]) for r in mine],
                       "y": [r["mass_t"] for r in mine], "mode": "markers", "name": site,
                       "error_y": {"type": "data",
                                   "array": [2 * (r["std_t"] or 0) for r in mine]}})
    fig = _figure(masses, "gross mass (±2σ) per passage", y="gross mass, t")
    trend = queries.wheel_trend(db, vehicle_id)
    lines = []
    measured: dict[tuple[int, str], list[dict[str, Any]]] = {}
    for r in trend.dicts():
        if r["wheel_class"] != queries.NOT_MEASURED:
            measured.setdefault((r["vehicle_axle"], r["rail"]), []).append(r)
    for (axle, rail), mine in sorted(measured.items()):
        lines.append({"type": "scatter", "x": [_iso(r["stamp_ns"]) for r in mine],
                      "y": [r["dynamic_ratio"] for r in mine], "mode": "lines+markers",
                      "text": [f"{r['site_id']} {r['wheel_class']}" for r in mine],
                      "name": f"axle {axle} {rail}"})
    wheels = _figure(lines, "wheel impacts: dynamic ratio", y="peak / static")
    return _page(f"vehicle {vehicle_id}", _plot(fig, "history") + table_html(
        hist, {"passage_id": _url("/train/")}, "history") + "<h2>wheels</h2>"
        + _plot(wheels, "wheel-trend")
        + table_html(queries.wheel_summary(trend), table_id="wheel-summary"))


_LEVEL = {"ok": 0, "warn": 1, "error": 2, "stale": 3}


def health_page(db: Db, site_id: str) -> str:
    site_ids = [r[0] for r in queries.sites(db).rows]
    chosen = [site_id] if site_id else site_ids
    traces = []
    tables = []
    for site in chosen:
        statuses = queries.site_health(db, site).dicts()
        for name in sorted({s["name"] for s in statuses}):
            mine = [s for s in statuses if s["name"] == name]
            traces.append({"type": "scatter", "x": [_iso(s["stamp_ns"]) for s in mine],
                           "y": [_LEVEL.get(s["level"], 3) for s in mine],
                           "mode": "lines+markers", "line": {"shape": "hv"}, "name": name})
        latest = queries.site_health(db, site, since_ns=0)
        tables.append(f"<h2>{html.escape(site)}</h2>" + table_html(
            Table(latest.columns, latest.rows[-50:]), table_id=f"health-{html.escape(site)}"))
    fig = _figure(traces, "health level over time")
    fig["layout"]["yaxis"].update(tickvals=[0, 1, 2, 3], ticktext=list(_LEVEL))
    return _page("health", _plot(fig, "health") + "".join(tables))


class _Pool:
    """Database connections the request threads borrow (opened on demand)."""

    def __init__(self, connect: Callable[[], Db], size: int = 4) -> None:
        self._connect = connect
        self._free: queue.LifoQueue[Db] = queue.LifoQueue(size)

    @contextmanager
    def get(self) -> Iterator[Db]:
        try:
            db = self._free.get_nowait()
        except queue.Empty:
            db = self._connect()
        try:
            yield db
        except BaseException:
            db.conn.close()  # it may be broken: the next request opens a new one
            raise
        try:
            self._free.put_nowait(db)
        except queue.Full:
            db.conn.close()


def make_server(connect: Callable[[], Db], host: str = "127.0.0.1", port: int = 8080
                ) -> ThreadingHTTPServer:
    """The dashboard's HTTP server (not started); ``connect`` opens a read connection."""
    pool = _Pool(connect)
    plotly_js = (resources.files("plotly") / "package_data" / "plotly.min.js").read_bytes()

    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args: object) -> None:  # quiet: one line per request is noise
            pass

        def _send(self, code: int, body: bytes, ctype: str) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            if ctype.startswith("application/javascript"):
                self.send_header("Cache-Control", "max-age=86400")
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:
            url = urllib.parse.urlsplit(self.path)
            path = urllib.parse.unquote(url.path)
            params = urllib.parse.parse_qs(url.query)
            if path == PLOTLY_JS:
                self._send(200, plotly_js, "application/javascript")
                return
            code, text = 200, ""
            try:
                with pool.get() as db:
                    if path == "/":
                        text = home_page(db)
                    elif path.startswith("/train/"):
                        code, text = train_page(db, path.removeprefix("/train/"))
                    elif path.startswith("/vehicle/"):
                        text = vehicle_page(db, path.removeprefix("/vehicle/"))
                    elif path == "/health":
                        text = health_page(db, params.get("site", [""])[0])
                    else:
                        code, text = 404, _page("not found", "")
            except Exception as exc:  # one failing request answers 500, the server goes on
                code, text = 500, _page("error", f"<pre>{html.escape(repr(exc))}</pre>")
            self._send(code, text.encode(), "text/html; charset=utf-8")

    return ThreadingHTTPServer((host, port), Handler)


def serve(db: Db, host: str, port: int) -> None:
    """Serve the dashboard until interrupted. For SQLite each request thread opens
    its own read-only connection to the same file; PostgreSQL connections are pooled."""
    if db.dialect == "sqlite":
        path = db.conn.execute("PRAGMA database_list").fetchone()[2]
        db.conn.close()

        def connect() -> Db:
            return Db(sqlite3.connect(f"file:{path}?mode=ro", uri=True,
                                      check_same_thread=False))
    else:
        info = db.conn.info.dsn
        password = db.conn.info.password
        db.conn.close()

        def connect() -> Db:
            import psycopg

            return Db(psycopg.connect(info, password=password, autocommit=True))
    server = make_server(connect, host, port)
    print(f"wim-fleet: dashboard on http://{host}:{server.server_address[1]}/", flush=True)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        while thread.is_alive():
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        server.shutdown()
