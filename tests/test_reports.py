"""Sensors, report ingest, events query/GeoJSON and the live stream (CONTRACT.md rows), on a fresh app."""

from __future__ import annotations

import json
import random
import sqlite3
import threading
import time
from datetime import UTC, datetime, timedelta

import pytest
from fastapi.testclient import TestClient

from schemas.errors import InputError, NotFoundError
from schemas.reports import MAX_BATCH_REPORTS
from schemas.sensors import BGEIGIE_CPM_PER_USV_H, GeoPosition, LocalPosition
from server.app import create_app
from server.db import Database, utcnow
from server.events import (
    EventFilter,
    EventHub,
    NewEvent,
    durable_transaction,
    event_id_for_report,
    format_us,
    insert_events,
    query_events,
    register_hub,
    store_events,
    to_us,
)
from tests.conftest import assert_error, make_key

T0 = datetime(2024, 5, 1, 12, 0, 0, tzinfo=UTC)


def iso(t: datetime) -> str:
    return t.isoformat().replace("+00:00", "Z")


def rep(rid: str, sensor: str = "s1", t: datetime = T0, type_: str = "acoustic_event", **kw) -> dict:
    body = {"id": rid, "sensor_id": sensor, "time": iso(t), "type": type_}
    if type_ == "acoustic_event":
        body["label"] = "siren"
    else:
        body["cpm"] = 40.0
    body.update(kw)
    return {k: v for k, v in body.items() if v is not None}


def sensor(client, headers, sid: str, kind: str = "acoustic+radiation", position=None, **kw):
    body = {"id": sid, "kind": kind, "position": position or {"lat": 35.68, "lon": 139.76, "alt": 40.0}, **kw}
    return client.post("/api/sensors", headers=headers, json=body)


def post(client, headers, reports):
    return client.post("/api/reports", headers=headers, json={"reports": reports})


def event_rows(settings) -> list[tuple]:
    with Database(settings.db_path).connect() as conn:
        return [tuple(r) for r in conn.execute("SELECT report_id, sensor_id FROM events ORDER BY seq")]


def all_events(client, headers, **params) -> list[dict]:
    out, cursor = [], None
    while True:
        q = {**params, "limit": 1000, **({"cursor": cursor} if cursor else {})}
        page = client.get("/api/events", headers=headers, params=q).json()
        out += page["events"]
        cursor = page["next_cursor"]
        if cursor is None:
            return out


@pytest.fixture
def sensors(client, admin):
    assert sensor(client, admin, "s1").status_code == 201
    assert sensor(client, admin, "s2", kind="acoustic", position={"x": 10.0, "y": -4.5, "z": 2.0}).status_code == 201
    assert sensor(client, admin, "g1", kind="radiation", cpm_per_usv_h=100.0).status_code == 201
    return ["s1", "s2", "g1"]


# ------------------------------------------------------------------ sensors


def test_register_and_list_sensors(client, admin, settings):
    r = sensor(client, admin, "aaus-07", kind="acoustic", position={"x": 1.5, "y": 2.0, "z": -0.25}, comm_radius_m=80.0)
    assert r.status_code == 201, r.text
    s = r.json()
    assert s["id"] == "aaus-07" and s["kind"] == "acoustic" and s["frame"] == "map_local"
    assert s["position"] == {"x": 1.5, "y": 2.0, "z": -0.25} and s["comm_radius_m"] == 80.0
    assert s["cpm_per_usv_h"] == BGEIGIE_CPM_PER_USV_H and s["map_id"] is None
    assert s["status"] == {"reports": 0, "last_report_time": None, "last_received_at": None,
                           "battery_v": None, "battery_pct": None, "battery_time": None}
    # the same registration again is a no-op; a different one is a conflict
    again = sensor(client, admin, "aaus-07", kind="acoustic", position={"x": 1.5, "y": 2.0, "z": -0.25}, comm_radius_m=80.0)
    assert again.status_code == 200 and again.json() == s
    err = assert_error(sensor(client, admin, "aaus-07", kind="acoustic", position={"x": 9, "y": 2, "z": 0}), 409, "sensor_exists")
    assert err["details"]["sensor"]["position"] == {"x": 1.5, "y": 2.0, "z": -0.25}
    geo = sensor(client, admin, "bg-1", kind="radiation", position={"lat": -33.9, "lon": 151.2, "alt": 12.0}).json()
    assert geo["frame"] == "wgs84" and geo["position"] == {"lat": -33.9, "lon": 151.2, "alt": 12.0}
    listed = client.get("/api/sensors", headers=admin).json()["sensors"]
    assert [x["id"] for x in listed] == ["aaus-07", "bg-1"] and listed[0] == s
    assert client.get("/api/sensors/bg-1", headers=admin).json() == geo
    assert_error(client.get("/api/sensors/nope", headers=admin), 404, "sensor_not_found")


@pytest.mark.parametrize("body, field", [
    ({"kind": "seismic"}, "kind"),
    ({"position": {"x": 1, "y": 2}}, "position.map_local.z"),
    ({"position": {"lat": 91, "lon": 0, "alt": 0}}, "position.wgs84.lat"),
    ({"position": {"lat": 10, "lon": 0, "alt": 0, "x": 3}}, "position.wgs84.x"),
    ({"id": "has space"}, "id"),
    ({"comm_radius_m": -5}, "comm_radius_m"),
    ({"cpm_per_usv_h": 0}, "cpm_per_usv_h"),
    ({"colour": "red"}, "colour"),
])
def test_sensor_validation(client, admin, settings, body, field):
    full = {"id": "s9", "kind": "acoustic", "position": {"x": 0, "y": 0, "z": 0}, **body}
    err = assert_error(client.post("/api/sensors", headers=admin, json=full), 422, "validation_error")
    assert field in [d["field"] for d in err["details"]], err
    assert client.get("/api/sensors", headers=admin).json() == {"sensors": []}


def test_sensor_on_a_map_survives_the_map_deletion(client, admin, settings):
    with Database(settings.db_path).transaction() as conn:
        conn.execute(
            "INSERT INTO maps (id, name, state, created_at, source_format, source_bytes, units, unit_scale, origin, "
            "bounds, points) VALUES ('map_1', 'm', 'ready', ?, 'las', 1, 'm', 1.0, '[0,0,0]', "
            "'{\"min\":[0,0,0],\"max\":[1,1,1]}', 1)", (utcnow(),))
    err = assert_error(sensor(client, admin, "s1", map_id="map_nope", position={"x": 0, "y": 0, "z": 0}), 422, "unknown_map")
    assert err["details"][0]["field"] == "map_id"
    assert sensor(client, admin, "s1", map_id="map_1", position={"x": 3, "y": 4, "z": 5}).status_code == 201
    assert post(client, admin, [rep("r1")]).json() == {"accepted": 1, "duplicates": 0}
    ev = client.get("/api/events", headers=admin).json()["events"][0]
    assert ev["map_id"] == "map_1" and ev["position"] == {"x": 3.0, "y": 4.0, "z": 5.0}
    feat = client.get("/api/events.geojson", headers=admin).json()["features"][0]
    assert feat["properties"]["frame"] == "map_local" and feat["properties"]["map_id"] == "map_1"
    assert client.delete("/api/maps/map_1", headers=admin).status_code == 204
    assert client.get("/api/sensors/s1", headers=admin).json()["map_id"] is None
    assert len(client.get("/api/events", headers=admin).json()["events"]) == 1


# ------------------------------------------------------------------ validation: all or nothing

FUTURE = datetime.now(UTC) + timedelta(days=2)

# (entry changes, the field named in details, the problem type)
BAD_ENTRIES = [
    ({"id": None}, "id", "missing"),
    ({"id": "with space"}, "id", "string_pattern_mismatch"),
    ({"sensor_id": None}, "sensor_id", "missing"),
    ({"time": "2024-05-01T12:00:00"}, "time", "value_error"),
    ({"time": "2024-05-01 noon"}, "time", "value_error"),
    ({"time": 1714564800}, "time", "value_error"),
    ({"time": "2024-02-30T12:00:00Z"}, "time", "value_error"),
    ({"time": iso(FUTURE)}, "time", "time_in_future"),
    ({"type": "seismic"}, "type", "literal_error"),
    ({"label": None}, "label", "missing"),
    ({"label": ""}, "label", "string_too_short"),
    ({"cpm": 12.0}, "cpm", "not_allowed"),
    ({"type": "radiation", "label": None}, "cpm", "missing"),
    ({"type": "radiation", "label": None, "cpm": -1}, "cpm", "greater_than_equal"),
    ({"confidence": 1.5}, "confidence", "less_than_equal"),
    ({"position": {"lat": 91.0, "lon": 0.0, "alt": 0.0}}, "position.wgs84.lat", "less_than_equal"),
    ({"position": {"x": 1.0, "y": 2.0}}, "position.map_local.z", "missing"),
    ({"battery_pct": 120}, "battery_pct", "less_than_equal"),
    ({"colour": "red"}, "colour", "extra_forbidden"),
    ({"sensor_id": "ghost"}, "sensor_id", "unknown_sensor"),
    ({"sensor_id": "s2", "type": "radiation", "label": None, "cpm": 20.0}, "type", "type_not_supported"),
]


def bad_entry(k: int, changes: dict) -> dict:
    entry = {**rep(f"bad{k}"), **changes}
    return {key: v for key, v in entry.items() if v is not None}


@pytest.mark.parametrize("changes, field, kind", BAD_ENTRIES, ids=[f"{f}-{k}" for _, f, k in BAD_ENTRIES])
def test_each_bad_entry_is_listed_with_its_index_and_nothing_is_stored(client, admin, settings, sensors,
                                                                         changes, field, kind):
    batch = [rep("ok0"), bad_entry(0, changes), rep("ok2", sensor="s2")]
    err = assert_error(post(client, admin, batch), 422, "invalid_reports")
    assert [(d["index"], d["field"], d["type"]) for d in err["details"]] == [(1, field, kind)], err["details"]
    assert err["details"][0]["id"] == batch[1].get("id")
    assert event_rows(settings) == []
    assert all(s["status"]["reports"] == 0 for s in client.get("/api/sensors", headers=admin).json()["sensors"])


def test_every_bad_entry_of_a_large_batch_is_listed(client, admin, settings, sensors):
    rng = random.Random(11)
    batch, bad = [], set()
    for i in range(300):
        if rng.random() < 0.1:
            changes, _, _ = rng.choice(BAD_ENTRIES)
            batch.append(bad_entry(i, changes))
            bad.add(i)
        else:
            batch.append(rep(f"r{i}", sensor=rng.choice(["s1", "s2"]), t=T0 + timedelta(seconds=i)))
    err = assert_error(post(client, admin, batch), 422, "invalid_reports")
    indices = [d["index"] for d in err["details"]]
    assert set(indices) == bad and indices == sorted(indices)
    assert err["message"].startswith(f"{len(bad)} of 300 reports are invalid")
    assert event_rows(settings) == []
    # the same batch without its bad entries goes in whole
    good = [e for i, e in enumerate(batch) if i not in bad]
    assert post(client, admin, good).json() == {"accepted": len(good), "duplicates": 0}


def test_batch_level_problems(client, admin, settings, sensors):
    err = assert_error(client.post("/api/reports", headers=admin, json={"reports": "nope"}), 422, "invalid_reports")
    assert err["details"] == [{"index": None, "id": None, "field": "reports", "problem": err["details"][0]["problem"],
                               "type": "list_type"}]
    err = assert_error(client.post("/api/reports", headers=admin, json={"events": []}), 422, "validation_error")
    assert {"reports", "events"} <= {d["field"] for d in err["details"]}
    err = assert_error(client.post("/api/reports", headers=admin, json={"reports": ["x", 3]}), 422, "invalid_reports")
    assert [(d["index"], d["type"]) for d in err["details"]] == [(0, "model_type"), (1, "model_type")]
    too_many = [rep(f"r{i}") for i in range(MAX_BATCH_REPORTS + 1)]
    assert_error(post(client, admin, too_many), 413, "batch_too_large")
    assert post(client, admin, []).json() == {"accepted": 0, "duplicates": 0}
    assert event_rows(settings) == []


def test_report_ids_are_never_reused_for_other_content(client, admin, settings, sensors):
    assert post(client, admin, [rep("r1", label="dog")]).json() == {"accepted": 1, "duplicates": 0}
    err = assert_error(post(client, admin, [rep("r2"), rep("r1", label="cat")]), 422, "invalid_reports")
    assert [(d["index"], d["field"], d["type"]) for d in err["details"]] == [(1, "id", "report_id_conflict")]
    err = assert_error(post(client, admin, [rep("r3", label="a"), rep("r4"), rep("r3", label="b")]), 422,
                       "invalid_reports")
    assert [(d["index"], d["field"], d["type"]) for d in err["details"]] == [(2, "id", "conflicting_duplicate")]
    assert event_rows(settings) == [("r1", "s1")]
    # the same instant written another way is the same report
    same = rep("r1", label="dog", t=T0)
    same["time"] = "2024-05-01T14:00:00.000000+02:00"
    assert post(client, admin, [same]).json() == {"accepted": 0, "duplicates": 1}


# ------------------------------------------------------------------ idempotency


def test_reposting_is_idempotent(client, admin, settings, sensors):
    first = [rep(f"r{i}", sensor=["s1", "s2"][i % 2], t=T0 + timedelta(seconds=i)) for i in range(20)]
    assert post(client, admin, first).json() == {"accepted": 20, "duplicates": 0}
    assert post(client, admin, first).json() == {"accepted": 0, "duplicates": 20}
    mixed = first[5:15] + [rep(f"n{i}", t=T0 + timedelta(minutes=i)) for i in range(5)]
    random.Random(3).shuffle(mixed)
    assert post(client, admin, mixed).json() == {"accepted": 5, "duplicates": 10}
    twice = rep("t1")
    assert post(client, admin, [twice, dict(twice)]).json() == {"accepted": 1, "duplicates": 1}
    ids = [r for r, _ in event_rows(settings)]
    assert sorted(ids) == sorted({e["id"] for e in first} | {f"n{i}" for i in range(5)} | {"t1"})
    assert len(ids) == len(set(ids)) == 26
    status = {s["id"]: s["status"]["reports"] for s in client.get("/api/sensors", headers=admin).json()["sensors"]}
    assert status == {"s1": 16, "s2": 10, "g1": 0}


# ------------------------------------------------------------------ roles


def test_roles(client, admin, settings, sensors):
    operator = make_key(settings, "operator")
    ingest = make_key(settings, "ingest", ["s1", "s7"])
    assert_error(post(client, {}, [rep("r1")]), 401, "missing_key")
    assert_error(post(client, operator, [rep("r1")]), 403, "forbidden")
    assert_error(sensor(client, operator, "s5"), 403, "forbidden")
    err = assert_error(sensor(client, ingest, "s5"), 403, "foreign_sensor")
    assert err["details"]["sensor_ids"] == ["s5"]
    assert sensor(client, ingest, "s7", kind="radiation").status_code == 201
    assert post(client, ingest, [rep("r1"), rep("r2", sensor="s7", type_="radiation")]).json() == {
        "accepted": 2, "duplicates": 0}
    err = assert_error(post(client, ingest, [rep("r3"), rep("r4", sensor="s2"), rep("r5", sensor="g1"),
                                             rep("r6", sensor="s2")]), 403, "foreign_sensor")
    assert err["details"]["sensor_ids"] == ["g1", "s2"] and "g1, s2" in err["message"]
    assert [r for r, _ in event_rows(settings)] == ["r1", "r2"]
    for path in ("/api/sensors", "/api/events", "/api/events.geojson", "/api/events/stream"):
        assert_error(client.get(path, headers=ingest), 403, "forbidden")
    assert client.get("/api/sensors", headers=operator).status_code == 200
    assert len(client.get("/api/events", headers=operator).json()["events"]) == 2
    assert client.get("/api/events.geojson", headers=operator).status_code == 200


# ------------------------------------------------------------------ radiation and status


def test_radiation_dose_rate(client, admin, settings, sensors):
    assert post(client, admin, [rep("a", type_="radiation", cpm=334.0), rep("b", sensor="g1", type_="radiation", cpm=250.0),
                                rep("c", sensor="g1", type_="radiation", cpm=0.0)]).json()["accepted"] == 3
    events = {e["report_id"]: e for e in client.get("/api/events", headers=admin).json()["events"]}
    assert events["a"]["usv_h"] == pytest.approx(1.0, rel=1e-12) and events["a"]["cpm"] == 334.0
    assert events["b"]["usv_h"] == pytest.approx(2.5, rel=1e-12)
    assert events["c"]["usv_h"] == 0.0
    assert all(e["type"] == "radiation" and e["label"] is None for e in events.values())


def test_sensor_status_follows_the_newest_report(client, admin, settings, sensors):
    t = T0 + timedelta(hours=1)
    assert post(client, admin, [rep("r1", t=t, battery_v=3.7, battery_pct=81.5), rep("r2", t=t - timedelta(minutes=5))]
                ).json()["accepted"] == 2
    s = client.get("/api/sensors/s1", headers=admin).json()["status"]
    assert s["reports"] == 2 and s["last_report_time"] == "2024-05-01T13:00:00Z"
    assert (s["battery_v"], s["battery_pct"], s["battery_time"]) == (3.7, 81.5, "2024-05-01T13:00:00Z")
    received = s["last_received_at"]
    assert received is not None and abs(datetime.fromisoformat(received) - datetime.now(UTC)) < timedelta(minutes=1)
    # a late report from earlier moves neither the last report time nor the battery
    assert post(client, admin, [rep("r3", t=T0, battery_pct=99.0)]).json()["accepted"] == 1
    s = client.get("/api/sensors/s1", headers=admin).json()["status"]
    assert s["reports"] == 3 and s["last_report_time"] == "2024-05-01T13:00:00Z" and s["battery_pct"] == 81.5
    # a newer one does; battery values come from one report together
    assert post(client, admin, [rep("r4", t=t + timedelta(seconds=1, milliseconds=250), battery_pct=60.0)]
                ).json()["accepted"] == 1
    s = client.get("/api/sensors/s1", headers=admin).json()["status"]
    assert s["last_report_time"] == "2024-05-01T13:00:01.250Z"
    assert (s["battery_v"], s["battery_pct"], s["battery_time"]) == (None, 60.0, "2024-05-01T13:00:01.250Z")
    assert client.get("/api/sensors/s2", headers=admin).json()["status"]["reports"] == 0


def test_times_are_normalised_to_utc():
    assert format_us(0) == "1970-01-01T00:00:00Z"
    assert format_us(1_500_000) == "1970-01-01T00:00:01.500Z"
    assert format_us(1_000_001) == "1970-01-01T00:00:01.000001Z"
    assert format_us(-1) == "1969-12-31T23:59:59.999999Z"
    t = datetime(2024, 2, 29, 23, 59, 59, 999_999, tzinfo=UTC)
    assert format_us(to_us(t)) == "2024-02-29T23:59:59.999999Z"
    rng = random.Random(5)
    for _ in range(2000):
        us = rng.randrange(-2**40, 2**52)
        assert to_us(datetime.fromisoformat(format_us(us))) == us


def test_report_times_with_offsets_and_long_fractions(client, admin, settings, sensors):
    r = rep("r1")
    r["time"] = "2024-05-01t14:30:00.123456789+02:30"
    assert post(client, admin, [r]).json()["accepted"] == 1
    assert client.get("/api/events", headers=admin).json()["events"][0]["time"] == "2024-05-01T12:00:00.123456Z"


def test_durable_transaction_is_full_sync_and_all_or_nothing(settings, client):
    db = Database(settings.db_path)
    with durable_transaction(db) as conn:
        assert conn.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    with pytest.raises(NotFoundError):
        with durable_transaction(db) as conn:
            conn.execute("INSERT INTO sensors (id, kind, frame, px, py, pz, cpm_per_usv_h, created_at) "
                         "VALUES ('s1', 'acoustic', 'wgs84', 0, 0, 0, 334, 'now')")
            insert_events(conn, [NewEvent(sensor_id="nope", time=T0, type="acoustic_event", source="audio")])
    with db.connect() as conn:
        assert conn.execute("SELECT COUNT(*) FROM sensors").fetchone()[0] == 0


# ------------------------------------------------------------------ events written by jobs


def test_store_events_from_audio(client, admin, settings, sensors):
    db = Database(settings.db_path)
    stored = store_events(db, [
        NewEvent(sensor_id="s2", time=T0 + timedelta(seconds=3.5), type="acoustic_event", source="audio",
                 label="dog_bark", confidence=0.71, onset_s=3.5, offset_s=4.25, clip_id="clip_1"),
        NewEvent(sensor_id="s1", time=T0, type="acoustic_event", source="audio", label="siren", confidence=0.5,
                 position=GeoPosition(lat=1.0, lon=2.0, alt=3.0), clip_id="clip_2"),
    ])
    assert [e.seq for e in stored] == [1, 2]
    api = client.get("/api/events", headers=admin, params={"source": "audio"}).json()["events"]
    assert api == [stored[1].model_dump(mode="json"), stored[0].model_dump(mode="json")]
    assert api[1]["position"] == {"x": 10.0, "y": -4.5, "z": 2.0} and api[1]["report_id"] is None
    assert (api[1]["onset_s"], api[1]["offset_s"], api[1]["clip_id"]) == (3.5, 4.25, "clip_1")
    assert api[0]["position"] == {"lat": 1.0, "lon": 2.0, "alt": 3.0}
    with pytest.raises(InputError):
        store_events(db, [NewEvent(sensor_id="s1", time=T0, type="acoustic_event", source="report")])
    with pytest.raises(NotFoundError):
        store_events(db, [NewEvent(sensor_id="zz", time=T0, type="acoustic_event", source="audio")])
    assert len(client.get("/api/events", headers=admin).json()["events"]) == 2


# ------------------------------------------------------------------ filters and paging

LABELS = ["siren", "dog_bark", "car_horn", "gun_shot", "drilling"]


def seed_events(client, admin, settings, rng: random.Random, n: int = 700) -> list[dict]:
    """n random reports (time ties on purpose) plus a few audio events; returns what /api/events must hold."""
    truth, batch = [], []
    for i in range(n):
        s = rng.choice(["s1", "s2", "g1"])
        kind = "radiation" if s == "g1" or (s == "s1" and rng.random() < 0.3) else "acoustic_event"
        t = T0 + timedelta(seconds=rng.randrange(0, 400), milliseconds=rng.choice([0, 0, 250, 500]))
        r = {"id": f"r{i:04d}-{rng.randrange(10**6)}", "sensor_id": s, "time": iso(t), "type": kind}
        if kind == "acoustic_event":
            r["label"] = rng.choice(LABELS)
            if rng.random() < 0.8:
                r["confidence"] = round(rng.random(), 3)
        else:
            r["cpm"] = rng.uniform(10, 90)
        batch.append(r)
        truth.append({"id": event_id_for_report(r["id"]), "t": to_us(t), "sensor_id": s, "type": kind,
                      "label": r.get("label"), "confidence": r.get("confidence"), "source": "report"})
    for k in range(0, n, 100):
        assert post(client, admin, batch[k:k + 100]).json()["accepted"] == len(batch[k:k + 100])
    audio = store_events(Database(settings.db_path), [
        NewEvent(sensor_id="s2", time=T0 + timedelta(seconds=rng.randrange(0, 400)), type="acoustic_event",
                 source="audio", label=rng.choice(LABELS), confidence=round(rng.random(), 3), onset_s=1.0,
                 offset_s=2.0, clip_id="clip_x")
        for _ in range(30)
    ])
    truth += [{"id": e.id, "t": to_us(datetime.fromisoformat(e.time)), "sensor_id": e.sensor_id, "type": e.type,
               "label": e.label, "confidence": e.confidence, "source": "audio"} for e in audio]
    return truth


FILTERS = [
    {},
    {"label": ["siren"]},
    {"label": ["siren", "gun_shot"], "min_confidence": 0.5},
    {"sensor_id": ["s2"]},
    {"sensor_id": ["s1", "g1"], "type": ["radiation"]},
    {"source": ["audio"]},
    {"since": "2024-05-01T12:01:40Z", "until": "2024-05-01T12:03:20.250Z"},
    {"since": "2024-05-01T12:02:00+00:00", "sensor_id": ["s2"], "min_confidence": 0.2, "source": ["report"]},
    {"min_confidence": 0.0},
    {"until": "2024-05-01T11:00:00Z"},
]


def expected(truth: list[dict], f: dict) -> list[dict]:
    since = to_us(datetime.fromisoformat(f["since"])) if "since" in f else None
    until = to_us(datetime.fromisoformat(f["until"])) if "until" in f else None
    out = [e for e in truth
           if ("label" not in f or e["label"] in f["label"])
           and ("sensor_id" not in f or e["sensor_id"] in f["sensor_id"])
           and ("type" not in f or e["type"] in f["type"])
           and ("source" not in f or e["source"] in f["source"])
           and ("min_confidence" not in f or (e["confidence"] is not None and e["confidence"] >= f["min_confidence"]))
           and (since is None or e["t"] >= since) and (until is None or e["t"] < until)]
    return sorted(out, key=lambda e: (e["t"], e["id"]))


def test_filters_and_keyset_paging(client, admin, settings, sensors):
    truth = seed_events(client, admin, settings, random.Random(2024))
    assert len({(e["t"], e["id"]) for e in truth}) == len(truth) > len({e["t"] for e in truth})  # ties exist
    for f in FILTERS:
        want = [e["id"] for e in expected(truth, f)]
        for order, limit in (("asc", 37), ("desc", 64), ("asc", 1000)):
            got, cursor, pages = [], None, 0
            while True:
                params = {**f, "limit": limit, "order": order, **({"cursor": cursor} if cursor else {})}
                page = client.get("/api/events", headers=admin, params=params)
                assert page.status_code == 200, page.text
                body = page.json()
                assert len(body["events"]) <= limit
                got += [e["id"] for e in body["events"]]
                pages += 1
                cursor = body["next_cursor"]
                if cursor is None:
                    break
            assert got == (want if order == "asc" else want[::-1]), (f, order)
            assert pages == max(1, -(-len(want) // limit)), (f, order, pages)
    assert len(expected(truth, FILTERS[-1])) == 0


def test_memory_filter_matches_the_sql_filter(client, admin, settings, sensors):
    seed_events(client, admin, settings, random.Random(77), n=300)
    db = Database(settings.db_path)
    with db.connect() as conn:
        everything, _ = query_events(conn, EventFilter(), limit=10_000)
        for f in FILTERS:
            filt = EventFilter(
                since_us=to_us(datetime.fromisoformat(f["since"])) if "since" in f else None,
                until_us=to_us(datetime.fromisoformat(f["until"])) if "until" in f else None,
                labels=tuple(f.get("label", ())), sensor_ids=tuple(f.get("sensor_id", ())),
                sources=tuple(f.get("source", ())), types=tuple(f.get("type", ())),
                min_confidence=f.get("min_confidence"))
            by_sql, _ = query_events(conn, filt, limit=10_000)
            assert [e.id for e in everything if filt.matches(e)] == [e.id for e in by_sql], f


def test_cursor_errors(client, admin, settings, sensors):
    assert post(client, admin, [rep(f"r{i}", t=T0 + timedelta(seconds=i)) for i in range(5)]).json()["accepted"] == 5
    page = client.get("/api/events", headers=admin, params={"limit": 2, "label": "siren"}).json()
    assert len(page["events"]) == 2 and page["next_cursor"]
    assert_error(client.get("/api/events", headers=admin, params={"limit": 2, "cursor": page["next_cursor"]}),
                 400, "cursor_mismatch")
    assert_error(client.get("/api/events", headers=admin, params={"limit": 2, "label": "siren", "order": "desc",
                                                                  "cursor": page["next_cursor"]}), 400, "cursor_mismatch")
    assert_error(client.get("/api/events", headers=admin, params={"cursor": "garbage!"}), 400, "invalid_cursor")
    assert_error(client.get("/api/events", headers=admin, params={"cursor": "eyJ0IjoxfQ"}), 400, "invalid_cursor")
    # the page's own cursor with a boolean time (JSON true is no microsecond count)
    import base64
    import json as _json
    doc = _json.loads(base64.urlsafe_b64decode(page["next_cursor"] + "=" * (-len(page["next_cursor"]) % 4)))
    forged = base64.urlsafe_b64encode(_json.dumps({**doc, "t": True}).encode()).decode().rstrip("=")
    assert_error(client.get("/api/events", headers=admin, params={"limit": 2, "label": "siren", "cursor": forged}),
                 400, "invalid_cursor")
    err = assert_error(client.get("/api/events", headers=admin, params={"since": "yesterday"}), 422, "validation_error")
    assert err["details"][0]["field"] == "query.since"
    assert_error(client.get("/api/events", headers=admin, params={"limit": 0}), 422, "validation_error")
    assert_error(client.get("/api/events", headers=admin, params={"source": "radio"}), 422, "validation_error")


# ------------------------------------------------------------------ GeoJSON


def test_geojson_export(client, admin, settings, sensors):
    truth = seed_events(client, admin, settings, random.Random(9), n=120)
    params = {"limit": 50, "min_confidence": 0.3}
    r = client.get("/api/events.geojson", headers=admin, params=params)
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/geo+json")
    fc = r.json()
    events = client.get("/api/events", headers=admin, params=params).json()
    assert fc["type"] == "FeatureCollection" and fc["next_cursor"] == events["next_cursor"]
    assert len(fc["features"]) == len(events["events"]) == min(50, len(expected(truth, params)))
    for feat, ev in zip(fc["features"], events["events"], strict=True):
        assert set(feat) == {"type", "id", "geometry", "properties"} and feat["type"] == "Feature"
        assert feat["id"] == ev["id"] and feat["geometry"]["type"] == "Point"
        props = dict(feat["properties"])
        frame = props.pop("frame")
        assert props == {k: v for k, v in ev.items() if k != "position"}
        p = ev["position"]
        if frame == "wgs84":
            assert feat["geometry"]["coordinates"] == [p["lon"], p["lat"], p["alt"]]  # RFC 7946 order
        else:
            assert frame == "map_local" and ev["sensor_id"] == "s2"
            assert feat["geometry"]["coordinates"] == [p["x"], p["y"], p["z"]]
    frames = {f["properties"]["frame"] for f in fc["features"]}
    assert frames == {"wgs84", "map_local"}
    nxt = client.get("/api/events.geojson", headers=admin, params={**params, "cursor": fc["next_cursor"]}).json()
    assert not {f["id"] for f in nxt["features"]} & {f["id"] for f in fc["features"]}


# ------------------------------------------------------------------ live stream


def sse_messages(lines, want: int, deadline_s: float = 10.0) -> tuple[list[dict], list[str]]:
    """Parse Server-Sent Events from an iterator of lines until ``want`` messages (or the deadline)."""
    messages, comments, current = [], [], {}
    t_end = time.monotonic() + deadline_s
    for line in lines:
        if line == "":
            if "data" in current:
                current["_at"] = time.monotonic()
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


@pytest.fixture
def live(settings):
    """An app whose stream polls the database every 50 ms and sends keep-alives every 200 ms."""
    app = create_app(settings)
    app.state.events_hub = register_hub(EventHub(app.state.navtiles.db, poll_s=0.05, keepalive_s=0.2))
    with TestClient(app) as c:
        yield c


def later(fn, delay: float = 0.3) -> threading.Thread:
    t = threading.Thread(target=lambda: (time.sleep(delay), fn()))
    t.start()
    return t


def test_stream_delivers_new_events_and_resumes(live, admin, settings):
    c = live
    assert sensor(c, admin, "s1").status_code == 201
    assert post(c, admin, [rep("old")]).json()["accepted"] == 1  # before connecting: not sent
    batches = [[rep(f"b{k}-{i}", t=T0 + timedelta(seconds=10 * k + i)) for i in range(3)] for k in range(4)]

    def send():
        for b in batches:
            assert post(c, admin, b).json()["accepted"] == 3

    with c.stream("GET", "/api/events/stream", headers=admin) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        t = later(send)
        msgs, comments = sse_messages(r.iter_lines(), 12)
        t.join()
    assert "stream open after seq 1" in comments
    assert [m["event"] for m in msgs] == ["event"] * 12
    events = [json.loads(m["data"]) for m in msgs]
    assert [e["report_id"] for e in events] == [x["id"] for b in batches for x in b]
    assert [int(m["id"]) for m in msgs] == [e["seq"] for e in events] == list(range(2, 14))
    stored = {e["id"]: e for e in all_events(c, admin)}
    assert all(stored[e["id"]] == e for e in events)  # the stream shows exactly what the API stores

    # resume after the 5th message: the rest come from the database, in order, then live ones follow
    with c.stream("GET", "/api/events/stream", headers={**admin, "Last-Event-ID": msgs[4]["id"]}) as r:
        t = later(lambda: post(c, admin, [rep("live-1", t=T0)]))
        resumed, _ = sse_messages(r.iter_lines(), 8)
        t.join()
    assert [json.loads(m["data"])["report_id"] for m in resumed] == [e["report_id"] for e in events[5:]] + ["live-1"]
    with c.stream("GET", "/api/events/stream", headers=admin, params={"after": "0"}) as r:
        replay, _ = sse_messages(r.iter_lines(), 14)
    assert [int(m["id"]) for m in replay] == list(range(1, 15))
    assert_error(c.get("/api/events/stream", headers={**admin, "Last-Event-ID": "abc"}), 400, "invalid_last_event_id")
    # an id this database never issued (e.g. from before a reset) starts from now instead of waiting for it
    with c.stream("GET", "/api/events/stream", headers={**admin, "Last-Event-ID": "9999"}) as r:
        t = later(lambda: post(c, admin, [rep("live-2", t=T0)]))
        fresh, comments = sse_messages(r.iter_lines(), 1)
        t.join()
    assert "stream open after seq 14" in comments
    assert [json.loads(m["data"])["report_id"] for m in fresh] == ["live-2"]


def test_stream_filters_keepalive_and_events_of_other_processes(live, admin, settings):
    c = live
    assert sensor(c, admin, "s1").status_code == 201
    db = Database(settings.db_path)

    posted_at = []

    def other_process():
        # written without publishing, as `navtiles worker` would: only the poll brings it to the stream
        with durable_transaction(db) as conn:
            insert_events(conn, [NewEvent(sensor_id="s1", time=T0, type="acoustic_event", source="audio",
                                          label="siren", confidence=0.9, clip_id="c1", onset_s=0.5, offset_s=1.0)])
        time.sleep(0.4)
        posted_at.append(time.monotonic())
        post(c, admin, [rep("r1", label="dog_bark"), rep("r2", label="siren", confidence=0.4),
                        rep("r3", label="siren", confidence=0.8)])

    with c.stream("GET", "/api/events/stream", headers=admin,
                  params={"label": "siren", "min_confidence": 0.5}) as r:
        t = later(other_process, delay=0.5)
        msgs, comments = sse_messages(r.iter_lines(), 2)
        t.join()
    got = [json.loads(m["data"]) for m in msgs]
    assert [(e["source"], e["report_id"], e["clip_id"]) for e in got] == [("audio", None, "c1"), ("report", "r3", None)]
    assert msgs[0]["_at"] < posted_at[0] < msgs[1]["_at"]
    assert comments.count("keep-alive") >= 1  # 0.5 s idle with keep-alives every 0.2 s


def test_stream_hub_backlog_overflow_catches_up_from_the_database(settings, admin):
    app = create_app(settings)
    app.state.events_hub = register_hub(EventHub(app.state.navtiles.db, poll_s=5.0, keepalive_s=5.0, max_pending=4))
    with TestClient(app) as c:
        assert sensor(c, admin, "s1").status_code == 201
        with c.stream("GET", "/api/events/stream", headers=admin) as r:
            t = later(lambda: post(c, admin, [rep(f"r{i}", t=T0 + timedelta(seconds=i)) for i in range(25)]))
            msgs, _ = sse_messages(r.iter_lines(), 25, deadline_s=4.0)
            t.join()
    assert [json.loads(m["data"])["report_id"] for m in msgs] == [f"r{i}" for i in range(25)]


def test_published_event_models_match_the_database(settings, client, admin, sensors):
    db = Database(settings.db_path)
    with durable_transaction(db) as conn:
        mem = insert_events(conn, [
            NewEvent(sensor_id="s2", time=T0, type="acoustic_event", source="audio", label="x", confidence=0.25,
                     position=LocalPosition(x=1.0, y=2.0, z=3.0)),
            NewEvent(sensor_id="g1", time=T0 + timedelta(microseconds=1), type="radiation", source="report",
                     cpm=12.5, report_id="q1"),
        ])
    with db.connect() as conn:
        disk, _ = query_events(conn, EventFilter(), limit=10)
    assert [e.model_dump_json() for e in mem] == [e.model_dump_json() for e in disk]


def test_a_failed_commit_leaves_the_writer_usable(settings, client, admin, sensors):
    db = Database(settings.db_path)
    with pytest.raises(sqlite3.IntegrityError):
        with durable_transaction(db) as conn:
            conn.execute("PRAGMA defer_foreign_keys = ON")  # the violation surfaces only at COMMIT
            conn.execute("INSERT INTO events (id, sensor_id, time_us, type, source, received_at) "
                         "VALUES ('ev_x', 'no_such_sensor', 0, 'radiation', 'audio', 'now')")
    with durable_transaction(db) as conn:
        assert not conn.execute("SELECT COUNT(*) FROM events").fetchone()[0]
    assert post(client, admin, [rep("r1")]).json() == {"accepted": 1, "duplicates": 0}
