"""Events as Cursor-on-Target: the page route, the SSE stream and the UDP/TCP push, every document
validated against the CoT event schema (schemas/cot/, MITRE's public-release XSDs) with xmlschema."""

from __future__ import annotations

import asyncio
import json
import random
import re
import socket
import threading
import time
import xml.etree.ElementTree as ET
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pyproj
import pytest
import xmlschema
from fastapi.testclient import TestClient

from schemas.events import EventPublic
from schemas.sensors import LocalPosition
from server.app import create_app
from server.db import Database, utcnow
from server.events import (
    EventFilter,
    EventHub,
    NewEvent,
    durable_transaction,
    event_id_for_report,
    insert_events,
    register_hub,
)
from server.events.cot import CotConfig, Placement, callsign, cot_event, decimal, placements
from server.events.tak import cot_stream
from server.settings import Settings
from tests.conftest import BOOTSTRAP, assert_error, free_port, make_key
from workers.geo import georef_for

ROOT = Path(__file__).resolve().parent.parent
SCHEMA = xmlschema.XMLSchema(str(ROOT / "schemas" / "cot" / "navtiles.xsd"))
RFC3339_UTC = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d{1,6})?Z")
T0 = datetime(2024, 5, 1, 12, 0, 0, tzinfo=UTC)
ORIGIN = (84_000.0, 447_000.0, 0.0)  # Delft in EPSG:28992 (RD New), metres
RD_TO_WGS84 = pyproj.Transformer.from_crs("EPSG:28992", "EPSG:4979", always_xy=True)
LOCAL = {"x": 10.0, "y": -5.0, "z": 2.0}
GEO = {"lat": 52.0116, "lon": 4.3571, "alt": 45.0}


def iso(t: datetime) -> str:
    return t.isoformat().replace("+00:00", "Z")


def add_map(settings: Settings, map_id: str, georef: dict | None) -> None:
    """A map row (no files: events need only its georef column)."""
    db = Database(settings.db_path)
    db.migrate()
    with db.transaction() as conn:
        conn.execute(
            "INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, unit_scale, origin, "
            "bounds, points, georef) VALUES (?, 'm', 'ready', ?, 'las', 1, 'm', 1.0, '[0,0,0]', "
            "'{\"min\":[0,0,0],\"max\":[100,100,30]}', 1, ?)",
            (map_id, utcnow(), json.dumps(georef) if georef is not None else None))


def setup_world(c: TestClient, settings: Settings, admin: dict) -> None:
    """g1: a WGS 84 sensor; d1: map-local on a georeferenced map; n1: map-local on a map without one."""
    add_map(settings, "map_geo", georef_for("EPSG:28992", ORIGIN, 1.0).to_json())
    add_map(settings, "map_flat", None)
    for body in ({"id": "g1", "kind": "acoustic+radiation", "position": GEO},
                 {"id": "d1", "kind": "acoustic+radiation", "position": LOCAL, "map_id": "map_geo"},
                 {"id": "n1", "kind": "acoustic", "position": {"x": 1.0, "y": 2.0, "z": 3.0}, "map_id": "map_flat"}):
        assert c.post("/api/sensors", headers=admin, json=body).status_code == 201


def rep(rid: str, sensor: str, t: datetime = T0, type_: str = "acoustic_event", **kw) -> dict:
    body = {"id": rid, "sensor_id": sensor, "time": iso(t), "type": type_}
    if type_ == "acoustic_event":
        body.setdefault("label", "siren")
    else:
        body["cpm"] = 40.0
    body.update(kw)
    return body


def post(c: TestClient, admin: dict, reports: list[dict]) -> None:
    r = c.post("/api/reports", headers=admin, json={"reports": reports})
    assert r.status_code == 200 and r.json()["accepted"] == len(reports), r.text


def rd_wgs84(local: dict) -> tuple[float, float, float]:
    lon, lat, h = RD_TO_WGS84.transform(local["x"] + ORIGIN[0], local["y"] + ORIGIN[1], local["z"] + ORIGIN[2])
    return lat, lon, h


def check_event(el: ET.Element, stale_s: float = 600.0) -> dict:
    """The checks every CoT event must pass beyond the schema; returns its fields."""
    assert el.tag == "event" and el.get("version") == "2.0"
    times = {k: el.get(k) for k in ("time", "start", "stale")}
    assert all(RFC3339_UTC.fullmatch(v or "") for v in times.values()), times
    t, start, stale = (datetime.fromisoformat(times[k]) for k in ("time", "start", "stale"))
    assert start <= t < stale
    nav = el.find("detail/navtiles")
    point = el.find("point")
    assert nav is not None and point is not None
    received = datetime.fromisoformat(nav.get("received_at"))
    assert stale == max(t, received) + timedelta(seconds=stale_s)
    assert el.get("uid") == "navtiles.event." + nav.get("event_id")
    contact = el.find("detail/contact")
    assert contact is not None and contact.get("callsign")
    return {"uid": el.get("uid"), "type": el.get("type"), "how": el.get("how"), "lat": float(point.get("lat")),
            "lon": float(point.get("lon")), "hae": float(point.get("hae")), "ce": float(point.get("ce")),
            "le": float(point.get("le")), "callsign": contact.get("callsign"), "nav": dict(nav.attrib),
            "remarks": el.findtext("detail/remarks")}


def cot_page(c: TestClient, admin: dict, **params) -> tuple[list[dict], ET.Element, dict]:
    r = c.get("/api/events.cot", headers=admin, params=params)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/xml")
    SCHEMA.validate(r.text)
    root = ET.fromstring(r.content)
    assert root.tag == "events" and int(root.get("count")) == len(root)
    assert root.get("left_out") == r.headers["x-left-out"]
    assert root.get("next_cursor") == r.headers.get("x-next-cursor")
    return [check_event(el) for el in root], root, dict(r.headers)


@pytest.fixture
def world(client, admin, settings):
    setup_world(client, settings, admin)
    return client


# ------------------------------------------------------------------ the page


def test_page_places_types_and_labels_every_event_with_a_wgs84_position(world, admin):
    c = world
    post(c, admin, [
        rep("a1", "g1", confidence=0.92),
        rep("a2", "d1", T0 + timedelta(seconds=1), label="gun_shot", confidence=0.5),
        rep("a3", "n1", T0 + timedelta(seconds=2)),
        rep("r1", "g1", T0 + timedelta(seconds=3), "radiation"),
        rep("r2", "d1", T0 + timedelta(seconds=4), "radiation", position={"x": 20.0, "y": 30.0, "z": 1.5}),
        rep("a4", "g1", T0 + timedelta(seconds=5), position={"lat": 52.0, "lon": 4.35, "alt": 10.0}),
        rep("a5", "n1", T0 + timedelta(seconds=6), label="dog_bark"),
    ])
    events, root, _ = cot_page(c, admin)
    assert root.get("left_out") == "2" and root.get("next_cursor") is None
    by = {e["nav"]["report_id"]: e for e in events}
    assert list(by) == ["a1", "a2", "r1", "r2", "a4"]  # (time, id) order; n1's map has no georeference
    assert {e["uid"] for e in events} == {f"navtiles.event.{event_id_for_report(k)}" for k in by}
    assert {e["type"] for e in events} == {"a-u-G"}
    assert {k: by[k]["nav"]["detection"] for k in by} == {"a1": "b-d-a", "a2": "b-d-a", "r1": "b-d-c-n-r",
                                                         "r2": "b-d-c-n-r", "a4": "b-d-a"}
    # positions: WGS 84 as stored; map-local through the map's EPSG:28992 georeference (pyproj, independently)
    for k, (lat, lon, h) in {"a1": (GEO["lat"], GEO["lon"], GEO["alt"]), "a2": rd_wgs84(LOCAL),
                             "r2": rd_wgs84({"x": 20.0, "y": 30.0, "z": 1.5}), "a4": (52.0, 4.35, 10.0)}.items():
        e = by[k]
        assert abs(e["lat"] - lat) < 1e-8 and abs(e["lon"] - lon) < 1e-8 and abs(e["hae"] - h) < 1e-3, (k, e)
    assert 51.9 < by["a2"]["lat"] < 52.1 and 4.2 < by["a2"]["lon"] < 4.5  # Delft
    # how and errors: at the sensor's registered position, or the report's own position
    assert [(by[k]["how"], by[k]["ce"], by[k]["le"]) for k in by] == [
        ("h-e", 5.0, 5.0), ("h-e", 5.0, 5.0), ("h-e", 5.0, 5.0), ("m-f", 10.0, 15.0), ("m-g", 10.0, 15.0)]
    assert by["a1"]["callsign"] == "siren 92%" and by["a2"]["callsign"] == "gun_shot 50%"
    assert by["r1"]["callsign"] == "0.12 µSv/h"  # 40 cpm / 334
    assert by["a2"]["nav"]["frame"] == "map_local" and by["a2"]["nav"]["map_id"] == "map_geo"
    assert by["a1"]["nav"]["frame"] == "wgs84" and "map_id" not in by["a1"]["nav"]
    assert float(by["r1"]["nav"]["cpm"]) == 40.0 and abs(float(by["r1"]["nav"]["usv_h"]) - 40 / 334) < 1e-12
    assert "heard by sensor g1" in by["a1"]["remarks"] and "report a1" in by["a1"]["remarks"]
    assert by["a1"]["nav"]["confidence"] == "0.92" and "confidence" not in by["r1"]["nav"]


def test_page_filters_and_paging_follow_api_events(world, admin, settings):
    c = world
    rng = random.Random(17)
    labels = ["siren", "gun_shot", "dog_bark"]
    reports = []
    for i in range(120):
        s = rng.choice(["g1", "d1", "n1"])
        kind = "radiation" if s != "n1" and rng.random() < 0.3 else "acoustic_event"
        extra = {"label": rng.choice(labels), "confidence": round(rng.random(), 3)} if kind == "acoustic_event" else {}
        reports.append(rep(f"x{i:03d}", s, T0 + timedelta(seconds=rng.randrange(0, 60)), kind, **extra))
    post(c, admin, reports)
    filters = [{}, {"label": ["siren"]}, {"type": ["radiation"]}, {"sensor_id": ["n1", "d1"], "min_confidence": 0.3},
               {"since": "2024-05-01T12:00:20Z", "until": "2024-05-01T12:00:40Z", "order": "desc"}]
    for f in filters:
        # the same pages as GET /api/events, with the same cursors, minus the events with no WGS 84 position
        cursor, pages = None, 0
        got, left_out = [], 0
        while True:
            q = {**f, "limit": 13, **({"cursor": cursor} if cursor else {})}
            plain = c.get("/api/events", headers=admin, params=q).json()
            events, root, _ = cot_page(c, admin, **q)
            want = [e for e in plain["events"] if e["sensor_id"] != "n1"]
            assert [e["nav"]["event_id"] for e in events] == [e["id"] for e in want]
            assert int(root.get("left_out")) == len(plain["events"]) - len(want)
            assert root.get("next_cursor") == plain["next_cursor"]
            got += events
            left_out += int(root.get("left_out"))
            pages += 1
            cursor = plain["next_cursor"]
            if cursor is None:
                break
        everything = c.get("/api/events", headers=admin, params={**f, "limit": 1000}).json()["events"]
        assert len(got) + left_out == len(everything) and pages == max(1, -(-len(everything) // 13))
        assert left_out == sum(e["sensor_id"] == "n1" for e in everything)
        assert len({e["uid"] for e in got}) == len(got)
    assert_error(c.get("/api/events.cot", headers=admin, params={"cursor": "nope"}), 400, "invalid_cursor")
    assert c.get("/api/events.cot").status_code == 401


def test_escaping_odd_labels_and_tiny_numbers_stay_valid_xml(world, admin):
    c = world
    label = 'glass "break" <&>\nnext'
    post(c, admin, [rep("e1", "g1", label=label, confidence=0.000001234), rep("e2", "g1", T0, "radiation", cpm=0.0)])
    events, _, _ = cot_page(c, admin)
    by = {e["nav"]["report_id"]: e for e in events}
    assert by["e1"]["nav"]["label"] == label and by["e1"]["nav"]["confidence"] == "0.000001234"
    assert by["e2"]["callsign"] == "0 µSv/h"
    assert decimal(1e-7) == "0.0000001" and decimal(-0.0) == "0" and decimal(1.23456789, 3) == "1.235"


def test_configured_types_stale_and_errors(tmp_path, admin):
    settings = Settings(data_dir=tmp_path / "d", bootstrap_key=BOOTSTRAP, workers=0, tak_stale_s=90.0,
                        tak_types={"radiation": "b-d-c-n-r"}, tak_sensor_ce_m=2.5, tak_sensor_le_m=4.0)
    with TestClient(create_app(settings)) as c:
        setup_world(c, settings, admin)
        post(c, admin, [rep("a1", "g1"), rep("r1", "g1", T0, "radiation")])
        r = c.get("/api/events.cot", headers=admin)
        SCHEMA.validate(r.text)
        events = [check_event(el, stale_s=90.0) for el in ET.fromstring(r.content)]
    assert [(e["type"], e["ce"], e["le"]) for e in events] == [("a-u-G", 2.5, 4.0), ("b-d-c-n-r", 2.5, 4.0)]
    for bad in ({"tak_url": "http://h:1"}, {"tak_url": "udp://h"}, {"tak_types": {"seismic": "a-u-G"}},
                {"tak_types": {"radiation": "a u G"}}):
        with pytest.raises(ValueError):
            Settings(**bad)


def test_a_map_local_event_outside_the_crs_area_is_left_out(settings):
    add_map(settings, "far", georef_for("EPSG:28992", (1e12, 1e12, 0.0), 1.0).to_json())
    e = EventPublic.model_construct(
        id="ev_1", seq=1, sensor_id="s", time="2024-05-01T12:00:00Z", type="acoustic_event", label="x",
        confidence=None, cpm=None, usv_h=None, source="audio", onset_s=0.5, offset_s=1.25, report_id=None,
        clip_id="c", received_at="2024-05-01T12:00:01.000Z", map_id="far", position=LocalPosition(x=0.0, y=0.0, z=0.0))
    with Database(settings.db_path).connect() as conn:
        assert placements(conn, [e], CotConfig()) == [None]
        assert placements(conn, [e.model_copy(update={"map_id": None})], CotConfig()) == [None]
    assert callsign(e) == "x"
    xml = cot_event(e, Placement(lat=1.0, lon=2.0, hae=0.0, how="h-e", ce=1.0, le=1.0), CotConfig())
    SCHEMA.validate(xml)
    assert "audio clip c, 0.5-1.25 s" in xml


# ------------------------------------------------------------------ the SSE stream


def sse(lines, want: int, deadline_s: float = 10.0) -> tuple[list[dict], list[str]]:
    messages, comments, current = [], [], {}
    t_end = time.monotonic() + deadline_s
    for line in lines:
        if line == "":
            if "data" in current:
                messages.append(current)
                if len(messages) >= want:
                    break
            current = {}
        elif line.startswith(":"):
            comments.append(line[1:].strip())
        else:
            name, _, value = line.partition(":")
            current[name] = value[1:] if value.startswith(" ") else value
        if time.monotonic() > t_end:
            break
    return messages, comments


def later(fn, delay: float = 0.3) -> threading.Thread:
    t = threading.Thread(target=lambda: (time.sleep(delay), fn()))
    t.start()
    return t


def test_stream_sends_each_new_event_as_cot_and_resumes(settings, admin):
    app = create_app(settings)
    app.state.events_hub = register_hub(EventHub(app.state.navtiles.db, poll_s=0.05, keepalive_s=0.2))
    with TestClient(app) as c:
        setup_world(c, settings, admin)
        post(c, admin, [rep("old", "g1")])  # before connecting: not sent
        batch = [rep("s1", "d1", T0), rep("s2", "n1", T0), rep("s3", "g1", T0, "radiation"),
                 rep("s4", "g1", T0, label="dog_bark")]
        with c.stream("GET", "/api/events/cot/stream", headers=admin) as r:
            assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
            t = later(lambda: post(c, admin, batch))
            msgs, comments = sse(r.iter_lines(), 3)
            t.join()
        assert "stream open after seq 1" in comments
        assert [m["event"] for m in msgs] == ["cot"] * 3
        for m in msgs:
            SCHEMA.validate(m["data"])
        events = [check_event(ET.fromstring(m["data"])) for m in msgs]
        assert [e["nav"]["report_id"] for e in events] == ["s1", "s3", "s4"]
        assert [int(m["id"]) for m in msgs] == [int(e["nav"]["seq"]) for e in events] == [2, 4, 5]
        assert abs(events[0]["lat"] - rd_wgs84(LOCAL)[0]) < 1e-8
        # the page route writes the same event byte for byte
        page = c.get("/api/events.cot", headers=admin, params={"sensor_id": "d1"}).text
        assert msgs[0]["data"] in page.splitlines()
        # filters, and resuming after the first message: the rest come from the database
        with c.stream("GET", "/api/events/cot/stream", headers={**admin, "Last-Event-ID": msgs[0]["id"]},
                      params={"type": "radiation"}) as r:
            t = later(lambda: post(c, admin, [rep("s5", "d1", T0, "radiation"), rep("s6", "g1", T0)]))
            resumed, _ = sse(r.iter_lines(), 2)
            t.join()
        assert [ET.fromstring(m["data"]).find("detail/navtiles").get("report_id") for m in resumed] == ["s3", "s5"]
        with c.stream("GET", "/api/events/cot/stream", headers=admin, params={"after": "0", "max_events": 2}) as r:
            replay = list(r.iter_lines())
        got = [line for line in replay if line.startswith("data: ")]
        assert len(got) == 2 and "left out" not in "".join(replay)  # g1, d1: both placed
        with c.stream("GET", "/api/events/cot/stream", headers=admin, params={"after": "1", "timeout_s": 0.5}) as r:
            _, comments = sse(r.iter_lines(), 10, deadline_s=3.0)
        assert any(x.startswith("left out 1 events without a WGS 84 position") for x in comments), comments
        assert "keep-alive" in comments  # 0.5 s with keep-alives every 0.2 s when idle
        assert_error(c.get("/api/events/cot/stream", headers={**admin, "Last-Event-ID": "x"}), 400,
                     "invalid_last_event_id")


def test_stream_ends_when_the_server_exits_or_the_hub_closes(settings):
    db = Database(settings.db_path)
    db.migrate()
    hub = EventHub(db, poll_s=0.05, keepalive_s=30.0)
    exiting: list[bool] = []

    async def read(stop) -> list[bytes]:
        out = []
        async for chunk in cot_stream(hub, db, CotConfig(), EventFilter(), None, should_stop=stop):
            out.append(chunk)
            exiting.append(True)  # told to exit once the stream is open
        return out

    t0 = time.monotonic()
    assert asyncio.run(read(lambda: bool(exiting))) == [b"retry: 2000\n: stream open after seq 0\n\n"]
    assert time.monotonic() - t0 < 2.0
    threading.Timer(0.2, hub.close).start()
    assert len(asyncio.run(read(lambda: False))) == 1 and time.monotonic() - t0 < 4.0


def test_roles(world, admin, settings):
    post(world, admin, [rep("k1", "g1")])
    operator = make_key(settings, "operator")
    assert world.get("/api/events.cot", headers=operator).status_code == 200
    ingest = make_key(settings, "ingest", sensors=["g1"])
    assert_error(world.get("/api/events.cot", headers=ingest), 403, "forbidden")
    assert_error(world.get("/api/events/cot/stream", headers=ingest), 403, "forbidden")


# ------------------------------------------------------------------ push: UDP and TCP


def pusher_settings(tmp_path: Path, url: str, **kw) -> Settings:
    return Settings(data_dir=tmp_path / "d", bootstrap_key=BOOTSTRAP, workers=0, tak_url=url,
                    tak_backoff_s=0.05, tak_backoff_max_s=0.2, **kw)


def live_app(settings: Settings):
    app = create_app(settings)
    app.state.events_hub = register_hub(EventHub(app.state.navtiles.db, poll_s=0.05, keepalive_s=0.5))
    return app


def wait_for(pred, timeout: float = 10.0) -> None:
    t_end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > t_end:
            pytest.fail("timed out")
        time.sleep(0.02)


def udp_receiver(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(10.0)
    return s


def report_ids(xml_events: list[str]) -> list[str]:
    return [ET.fromstring(x).find("detail/navtiles").get("report_id") for x in xml_events]


def test_udp_push_one_datagram_per_event_and_a_missing_receiver_never_blocks_ingest(tmp_path, admin):
    rx = udp_receiver()
    port = rx.getsockname()[1]
    settings = pusher_settings(tmp_path, f"udp://127.0.0.1:{port}")
    with TestClient(live_app(settings)) as c:
        pusher = c.app.state.tak_pusher
        setup_world(c, settings, admin)
        post(c, admin, [rep("u1", "g1"), rep("u2", "n1"), rep("u3", "d1", T0, "radiation")])
        got = [rx.recvfrom(65536)[0].decode() for _ in range(2)]
        for g in got:
            assert g.startswith('<?xml version="1.0" encoding="UTF-8"?>\n<event ')
            SCHEMA.validate(g)
            check_event(ET.fromstring(g))
        assert report_ids(got) == ["u1", "u3"]
        wait_for(lambda: pusher.stats.left_out == 1)
        rx.close()  # the receiver dies: ingest goes on, datagrams go nowhere
        t0 = time.monotonic()
        post(c, admin, [rep(f"gone{i}", "g1") for i in range(50)])
        assert time.monotonic() - t0 < 5.0
        wait_for(lambda: pusher.stats.sent + pusher.stats.send_errors == 52)
        rx = udp_receiver(port)  # back: the next events arrive
        post(c, admin, [rep("u4", "g1")])
        assert report_ids([rx.recvfrom(65536)[0].decode()]) == ["u4"]
        # written without publishing, as `navtiles worker` would: the database poll brings it
        with durable_transaction(Database(settings.db_path)) as conn:
            insert_events(conn, [NewEvent(sensor_id="d1", time=T0, type="acoustic_event", source="audio",
                                          label="siren", confidence=0.7, clip_id="clip_1", onset_s=0.5, offset_s=1.0)])
        nav = ET.fromstring(rx.recvfrom(65536)[0].decode()).find("detail/navtiles")
        assert (nav.get("source"), nav.get("clip_id"), nav.get("frame")) == ("audio", "clip_1", "map_local")
    rx.close()
    assert not pusher._thread.is_alive()


class TcpReceiver:
    """A TAK-server stand-in on 127.0.0.1: accepts one connection at a time and keeps what it reads."""

    def __init__(self, port: int = 0, read: bool = True):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", port))
        self.sock.listen(4)
        self.port = self.sock.getsockname()[1]
        self.read = read
        self.data = bytearray()
        self.conns: list[socket.socket] = []
        self.accepted = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            conn, _ = self.sock.accept()
        except OSError:
            return
        self.conns.append(conn)
        self.accepted.set()
        if not self.read:
            return
        while True:
            try:
                chunk = conn.recv(65536)
            except OSError:
                return
            if not chunk:
                return
            self.data += chunk

    def events(self) -> list[str]:
        text = self.data.decode()
        found = re.findall(r"<event .*?</event>", text)
        assert "".join(found) == text, "the stream holds only concatenated events"
        return found

    def kill(self) -> None:
        # first: nothing may connect to a receiver that is going away (shutdown also ends a pending accept)
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
        for c in self.conns:
            c.shutdown(socket.SHUT_RDWR)
            c.close()


def test_tcp_push_streams_events_and_reconnects_after_the_receiver_dies(tmp_path, admin):
    rx = TcpReceiver()
    settings = pusher_settings(tmp_path, f"tcp://127.0.0.1:{rx.port}")
    with TestClient(live_app(settings)) as c:
        pusher = c.app.state.tak_pusher
        setup_world(c, settings, admin)
        assert rx.accepted.wait(10)
        post(c, admin, [rep("t1", "g1"), rep("t2", "n1"), rep("t3", "d1"), rep("t4", "g1", T0, "radiation")])
        wait_for(lambda: len(rx.data) > 0 and rx.data.count(b"</event>") == 3)
        got = rx.events()
        assert b"\n" not in rx.data and b"<?xml" not in rx.data
        for g in got:
            SCHEMA.validate(g)
            check_event(ET.fromstring(g))
        assert report_ids(got) == ["t1", "t3", "t4"]
        rx.kill()
        wait_for(lambda: not pusher.stats.connected)
        t0 = time.monotonic()
        post(c, admin, [rep(f"o{i}", "g1") for i in range(20)])  # while nobody listens
        assert time.monotonic() - t0 < 5.0
        rx2 = TcpReceiver(rx.port)
        assert rx2.accepted.wait(10)
        post(c, admin, [rep("t5", "d1")])
        wait_for(lambda: rx2.data.count(b"</event>") == 21)
        assert report_ids(rx2.events()) == [f"o{i}" for i in range(20)] + ["t5"]
        assert pusher.stats.connects == 2
        rx2.kill()


def test_tcp_events_that_went_stale_while_nobody_listened_are_dropped(tmp_path, admin):
    port = free_port()  # nobody listens there
    settings = pusher_settings(tmp_path, f"tcp://127.0.0.1:{port}", tak_stale_s=1.0)
    with TestClient(live_app(settings)) as c:
        pusher = c.app.state.tak_pusher
        setup_world(c, settings, admin)
        post(c, admin, [rep(f"s{i}", "g1") for i in range(5)])
        wait_for(lambda: pusher.stats.events == 5)
        failures = pusher.stats.connect_failures
        time.sleep(1.2)  # all five are stale now
        # retried with backoff (0.05 s doubling to 0.2 s): a handful of attempts, not a busy loop
        assert 2 <= pusher.stats.connect_failures - failures <= 12, pusher.stats
        rx = TcpReceiver(port)
        assert rx.accepted.wait(10)
        post(c, admin, [rep("fresh", "g1")])
        wait_for(lambda: rx.data.count(b"</event>") == 1)
        assert report_ids(rx.events()) == ["fresh"] and pusher.stats.dropped_stale == 5
        rx.kill()


@pytest.mark.slow
def test_a_receiver_that_never_reads_holds_up_neither_ingest_nor_memory(tmp_path, admin):
    rx = TcpReceiver(read=False)
    settings = pusher_settings(tmp_path, f"tcp://127.0.0.1:{rx.port}", tak_queue=200, tak_write_timeout_s=0.5)
    with TestClient(live_app(settings)) as c:
        pusher = c.app.state.tak_pusher
        setup_world(c, settings, admin)
        assert rx.accepted.wait(10)
        worst = 0.0
        for k in range(12):  # 6000 events (about 6 MB of CoT) in batches of 500, each past the queue's 200
            t0 = time.monotonic()
            post(c, admin, [rep(f"b{k}-{i}", "g1", T0 + timedelta(milliseconds=i)) for i in range(500)])
            worst = max(worst, time.monotonic() - t0)
        wait_for(lambda: pusher.stats.events == 6000, timeout=30)
        assert len(pusher._queue) <= 200 and pusher.stats.dropped_full > 0
        assert worst < 5.0, worst
        assert c.get("/api/events", headers=admin, params={"limit": 1}).status_code == 200
        rx.kill()
